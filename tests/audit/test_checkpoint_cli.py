"""`assistlab audit checkpoint` and `audit verify --against`, run as an operator would."""

from __future__ import annotations

from sqlalchemy import text

from tests.test_cli import env, run_cli  # noqa: F401  (env is a fixture)


def test_checkpoint_then_verify_finds_cut_and_rewritten_events(env, database, tmp_path):  # noqa: F811
    for name in ("frank", "grace", "heidi"):
        assert run_cli(["create-user", name, "--password-stdin"], env, stdin="long enough pw\n").returncode == 0
    r = run_cli(["audit", "checkpoint"], env)
    assert r.returncode == 0, r.stderr
    token = r.stdout.strip()
    assert token.startswith("assistlab-audit-checkpoint-v1:3:") and "verify --against" in r.stderr
    saved = tmp_path / "checkpoint.txt"
    saved.write_text(token + "\n")

    run_cli(["create-user", "ivan", "--password-stdin"], env, stdin="long enough pw\n")
    r = run_cli(["audit", "verify", "--against", str(saved)], env)
    assert r.returncode == 0 and "the checkpoint's head (event 3) is intact" in r.stdout, r.stderr

    r = run_cli(["audit", "checkpoint"], env)  # seals ivan's event too (PostgreSQL: no server running)
    with database.engine.begin() as conn:
        conn.execute(text("DELETE FROM audit_events WHERE seq >= 3"))
    assert run_cli(["audit", "verify"], env).returncode == 0  # a cut chain is whole on its own
    r = run_cli(["audit", "verify", "--against", token], env)
    assert r.returncode == 1 and "truncated: the chain ends at event 2" in r.stderr

    forged = token.rsplit(":", 1)[0] + ":" + "0" * 64
    r = run_cli(["audit", "verify", "--against", forged], env)
    assert r.returncode == 2 and "signature does not match" in r.stderr
