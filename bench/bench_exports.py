"""Benchmark of the analysis service and the exports on a temporary SQLite database.

Run with ``.venv/bin/python -m bench bench_exports``. Studies are inserted row by row
(Experiment 1's protocol: 36 trials a subject, maneuverability, a descending series and
the ten metrics per trial), not simulated. Each figure stands beside a baseline measured
in the same run:

- full analysis of 10 subjects (360 trials): ``reports.service.analyze`` (load + every
  summary and ANOVA), target <= 150 ms; baseline: pandas groupby mean/SD plus
  ``pingouin.rm_anova`` on the same observations (fewer results).
- ``long`` export of 100 subjects: target <= 1 s with flat memory (peak traced memory
  for 100 subjects about that of 10); baseline: ``pandas.DataFrame.to_csv`` of the same
  rows, built in memory.
- ``signals`` of 10 subjects (360 trials × 5001 samples): target >= 50 MB/s of zip
  output; baseline: ``numpy.savetxt`` of the same samples into memory, no zip.
- import of the 100-subject ``long`` file into a new database (``--create``, batches of
  ``BATCH_ROWS``): rows per second and peak traced memory, flat (100 subjects about as
  10); baseline: ``pandas.read_csv`` + ``DataFrame.to_sql`` of the same file into one
  SQLite table (no checks, the whole file in memory).
"""

from __future__ import annotations

import io
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np

TARGET_ANALYSIS_S = 0.150
TARGET_LONG_S = 1.0
TARGET_SIGNALS_MBS = 50.0


def _insert_study(database, name: str, n_subjects: int, *, signals: bool = False, seed: int = 0) -> int:
    """An Experiment 1 study with every trial complete; returns the experiment id."""
    import zlib

    from app.experiments import service as experiments
    from app.experiments.schemas import ExperimentCreate
    from app.protocols import Protocol
    from app.responses.models import Response
    from app.sessions import repository as srepo
    from app.sessions import service as sessions
    from app.sessions.models import METRIC_COLUMNS
    from app.sessions.rig import SIGNALS_ENCODING
    from app.sessions.schemas import SessionCreate
    from app.subjects import service as subjects
    from app.subjects.schemas import Consent, SubjectCreate

    rng = np.random.default_rng(seed)
    refs = [round(0.01 * k, 2) for k in range(10, 0, -1)]
    n = 5001
    t = np.arange(n) * 0.001
    with database.unit_of_work() as db:
        exp = experiments.create_experiment(
            db, ExperimentCreate(name=name, preset="rahman2011-exp1", seed=seed), actor="bench"
        )
        Protocol.model_validate(exp.protocol)
        for i in range(n_subjects):
            code = f"{name[:3]}{i:03d}"
            subj = subjects.create_subject(db, SubjectCreate(code=code, consent=Consent(by="test")), actor="bench")
            sess = sessions.create_session(db, exp.id, SessionCreate(subject_id=subj.id), actor="bench")
            for trial in srepo.trials_of(db, sess.id):
                trial.state = "complete"
                for metric in METRIC_COLUMNS:
                    setattr(trial, metric, float(rng.uniform(0.1, 3.0)))
                if signals:
                    rows = [t] + [np.sin(t * (k + 1)) + 0.01 * rng.normal(size=n) for k in range(8)]
                    trial.signals = zlib.compress(np.vstack(rows).astype(np.float32).tobytes(), 6)
                    trial.signals_encoding, trial.n_samples = SIGNALS_ENCODING, n
                stop = int(rng.integers(3, 9))
                answers = [("maneuverability", None, float(rng.integers(-2, 3)), None, None)]
                answers += [("weight_judgement", None, None, r, "lighter") for r in refs[:stop]]
                answers.append(("weight_judgement", None, None, refs[stop], "same"))
                for j, (kind, crit, value, ref, judgement) in enumerate(answers):
                    db.add(
                        Response(
                            session_id=sess.id,
                            trial_id=trial.id,
                            idempotency_key=f"b-{trial.id}-{j}",
                            payload_sha256="0" * 64,
                            kind=kind,
                            criterion=crit,
                            value=value,
                            reference_kg=ref,
                            judgement=judgement,
                            actor="bench",
                        )
                    )
            sess.status = "complete"
            sess.current_slot = 36
            db.flush()
        return exp.id


def _best_of(fn, repeat: int):
    best, out = np.inf, None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def _drain(chunks) -> int:
    return sum(len(c) for c in chunks)


def _peak(fn) -> int:
    tracemalloc.start()
    try:
        fn()
        return tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


def main() -> None:
    """Print the benchmark table (markdown)."""
    import pandas as pd
    import pingouin as pg

    from app.db import Database
    from app.exports import formats
    from app.exports import records as rec
    from app.migrate import upgrade
    from app.reports.service import analyze

    tmp = Path(tempfile.mkdtemp(prefix="bench-exports-"))
    url = f"sqlite:///{tmp / 'bench.db'}"
    upgrade(url)
    database = Database(url)
    t0 = time.perf_counter()
    ten = _insert_study(database, "Ten", 10, signals=True)
    hundred = _insert_study(database, "Hundred", 100, seed=1)
    build_s = time.perf_counter() - t0

    def run_analysis():
        with database.unit_of_work(write=False) as db:
            return analyze(db, rec.resolve_experiment(db, ten))

    analysis_s, result = _best_of(run_analysis, 7)
    with database.unit_of_work(write=False) as db:
        obs = rec.observations(db, rec.resolve_experiment(db, ten))

    def baseline_analysis():
        df = pd.DataFrame([o for o in obs if o["measure"] != "weight_judgement"])
        df.groupby(["measure", "m1_kg", "m2_kg", "size"], dropna=False)["value"].agg(["count", "mean", "std"])
        pw = df[df.measure == "perceived_weight_kg"].groupby(["subject", "size"], as_index=False)["value"].mean()
        pg.rm_anova(pw, dv="value", within="size", subject="subject")
        for m in ("peak_load_force", "peak_velocity", "peak_acceleration"):
            pg.rm_anova(df[df.measure == m], dv="value", within=["m1_kg", "size"], subject="subject")

    baseline_analysis_s, _ = _best_of(baseline_analysis, 3)

    long_s, long_bytes = _best_of(lambda: _drain(formats.stream(database, hundred, "long")), 5)
    peak_100 = _peak(lambda: _drain(formats.stream(database, hundred, "long")))
    small = _insert_study(database, "Small", 10, seed=2)
    peak_10 = _peak(lambda: _drain(formats.stream(database, small, "long")))
    with database.unit_of_work(write=False) as db:
        long_rows = [rec.long_cells(o) for o in rec.observations(db, rec.resolve_experiment(db, hundred))]

    def baseline_long():
        return len(pd.DataFrame(long_rows, columns=rec.LONG_COLUMNS).to_csv(index=False))

    baseline_long_s, _ = _best_of(baseline_long, 3)
    peak_baseline = _peak(baseline_long)

    signals_s, zip_bytes = _best_of(lambda: _drain(formats.stream(database, ten, "signals")), 2)
    from app.exports import repository as repo
    from app.sessions.rig import SIGNAL_NAMES, decode_signals

    with database.unit_of_work(write=False) as db:
        ids = [t[0] for t in repo.trial_ids_with_signals(db, [s.id for s, _ in repo.sessions_with_subjects(db, ten)])]
        blobs = [repo.signal_blob(db, i) for i in ids]

    def baseline_signals():
        total = 0
        for blob, enc in blobs:
            sig = decode_signals(blob, enc)
            buf = io.BytesIO()
            np.savetxt(buf, np.column_stack([sig[n] for n in SIGNAL_NAMES]), fmt="%.9g", delimiter=",")
            total += buf.tell()
        return total

    baseline_signals_s, csv_bytes = _best_of(baseline_signals, 1)
    samples = len(blobs) * 5001 * len(SIGNAL_NAMES)
    mbs = zip_bytes / signals_s / 1e6
    base_mbs = csv_bytes / baseline_signals_s / 1e6

    def ok(flag: bool) -> str:
        return "yes" if flag else "**no**"

    print(
        f"Studies inserted in {build_s:.1f} s (SQLite, {tmp}); {result.n_observations} observations in the "
        f"10-subject study, {long_bytes / 1e6:.1f} MB of `long` CSV for 100 subjects.\n"
    )
    print("| benchmark | ours | baseline (same run) | target | met |")
    print("|---|---|---|---|---|")
    print(
        f"| full analysis, 10 subjects × 36 trials (load + {len(result.summaries)} summaries + "
        f"{len(result.anovas)} ANOVAs + tables) | {analysis_s * 1e3:.0f} ms | pandas groupby + pingouin rm_anova "
        f"×4: {baseline_analysis_s * 1e3:.0f} ms | ≤ {TARGET_ANALYSIS_S * 1e3:.0f} ms | "
        f"{ok(analysis_s <= TARGET_ANALYSIS_S)} |"
    )
    print(
        f"| `long` export, 100 subjects (3,600 trials, {len(long_rows):,} rows) | {long_s:.2f} s | "
        f"DataFrame.to_csv in memory: {baseline_long_s:.2f} s (rows prebuilt) | ≤ {TARGET_LONG_S:.0f} s | "
        f"{ok(long_s <= TARGET_LONG_S)} |"
    )
    print(
        f"| `long` export peak traced memory, 100 vs 10 subjects | {peak_100 / 1e6:.1f} MB vs "
        f"{peak_10 / 1e6:.1f} MB | DataFrame.to_csv, 100 subjects: {peak_baseline / 1e6:.1f} MB | flat | "
        f"{ok(peak_100 < 2.0 * peak_10 + 2e6)} |"
    )
    print(
        f"| `signals` zip, {len(blobs)} trials × 5001 samples × 9 signals ({zip_bytes / 1e6:.0f} MB) | "
        f"{mbs:.0f} MB/s ({samples / signals_s / 1e6:.1f} M values/s) | np.savetxt %.9g, no zip: {base_mbs:.0f} MB/s "
        f"({samples / baseline_signals_s / 1e6:.1f} M values/s) | ≥ {TARGET_SIGNALS_MBS:.0f} MB/s | "
        f"{ok(mbs >= TARGET_SIGNALS_MBS)} |"
    )
    import_rows, import_s, import_peak, import_peak_10, base_import_s, base_import_peak = _bench_import(
        database, hundred, small, tmp
    )
    print(
        f"| import of the 100-subject `long` file ({import_rows:,} rows), rows/s | {import_rows / import_s:,.0f} rows/s "
        f"| read_csv + to_sql, one table, no checks: {import_rows / base_import_s:,.0f} rows/s | — | — |"
    )
    print(
        f"| import peak traced memory, 100 vs 10 subjects | {import_peak / 1e6:.1f} MB vs {import_peak_10 / 1e6:.1f} MB "
        f"| read_csv + to_sql, 100 subjects: {base_import_peak / 1e6:.1f} MB | flat | "
        f"{ok(import_peak < 2.0 * import_peak_10 + 2e6)} |"
    )
    database.dispose()


def _bench_import(database, hundred: int, ten: int, tmp: Path):
    """Import the exported ``long`` files into fresh databases; the same file through pandas."""
    import sqlite3

    import pandas as pd

    from app.db import Database
    from app.exports import formats
    from app.exports.importer import import_long
    from app.migrate import upgrade

    def export(experiment_id: int, name: str) -> Path:
        path = tmp / name
        with open(path, "wb") as out:
            for chunk in formats.stream(database, experiment_id, "long"):
                out.write(chunk)
        return path

    urls = []
    for n in range(3):  # migrated before the clock starts
        urls.append(f"sqlite:///{tmp / f'import-{n}.db'}")
        upgrade(urls[-1])

    def run(path: Path, n: int):
        target = Database(urls[n])
        try:

            def lines():
                with open(path, encoding="utf-8", newline="") as f:
                    yield from f

            return import_long(target, "Imported", lines, create=True, actor="bench")
        finally:
            target.dispose()

    big, small = export(hundred, "hundred.csv"), export(ten, "ten.csv")
    rows = sum(1 for _ in open(big, encoding="utf-8")) - 1
    t0 = time.perf_counter()
    run(big, 0)
    seconds = time.perf_counter() - t0
    peak = _peak(lambda: run(big, 1))
    peak_10 = _peak(lambda: run(small, 2))

    def baseline():
        con = sqlite3.connect(tmp / "baseline-import.db")
        try:
            pd.read_csv(big).to_sql("observations", con, if_exists="replace", index=False)
        finally:
            con.close()

    base_s, _ = _best_of(baseline, 1)
    return rows, seconds, peak, peak_10, base_s, _peak(baseline)


if __name__ == "__main__":
    main()
