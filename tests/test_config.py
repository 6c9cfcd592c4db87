"""Settings: the generated secret key and the guard against known defaults."""

from __future__ import annotations

import pytest

from app.config import InsecureSettings, Settings


def test_secret_generated_once_into_data_dir(tmp_path):
    s = Settings(data_dir=tmp_path, environment="development")
    first = s.resolved_secret_key()
    assert len(first) >= 32 and (tmp_path / "secret_key").exists()
    assert (tmp_path / "secret_key").stat().st_mode & 0o777 == 0o600
    assert Settings(data_dir=tmp_path).resolved_secret_key() == first


@pytest.mark.parametrize("value", ["changeme", "secret", "change-me", "short"])
def test_known_or_weak_secret_refused_outside_development(tmp_path, value):
    with pytest.raises(InsecureSettings):
        Settings(data_dir=tmp_path, environment="production", secret_key=value).resolved_secret_key()
    # development tolerates it (a laptop demo)
    assert Settings(data_dir=tmp_path, environment="development", secret_key=value).resolved_secret_key() == value


def test_env_prefix(monkeypatch, tmp_path):
    monkeypatch.setenv("ASSISTLAB_DATABASE_URL", "sqlite:///elsewhere.db")
    monkeypatch.setenv("ASSISTLAB_DATA_DIR", str(tmp_path))
    s = Settings()
    assert s.database_url == "sqlite:///elsewhere.db" and s.data_dir == tmp_path
