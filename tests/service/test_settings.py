from __future__ import annotations

from pathlib import Path

import pytest

from roadload_service.settings import Settings, get_settings


def test_defaults_live_in_the_data_dir(tmp_path: Path) -> None:
    settings = Settings(data_dir=tmp_path / "data")
    root = (tmp_path / "data").resolve()
    assert settings.data_dir == root
    assert settings.database_url == f"sqlite:///{root / 'roadload.db'}"
    assert settings.broker_url == f"sqla+sqlite:///{root / 'broker.sqlite'}"
    assert settings.admin_password is None
    assert settings.max_upload_bytes > 0 and settings.pagination_max_limit > 0


def test_environment_prefix(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setenv("ROADLOAD_DATA_DIR", str(tmp_path))
    monkeypatch.setenv("ROADLOAD_DATABASE_URL", "postgresql+psycopg://u@h/db")
    monkeypatch.setenv("ROADLOAD_ADMIN_PASSWORD", "s3cret")
    monkeypatch.setenv("ROADLOAD_PAGINATION_MAX_LIMIT", "25")
    settings = Settings()
    assert settings.database_url == "postgresql+psycopg://u@h/db"
    assert settings.broker_url.endswith("broker.sqlite")
    assert settings.admin_password is not None
    assert settings.admin_password.get_secret_value() == "s3cret"
    assert "s3cret" not in repr(settings)
    assert settings.pagination_max_limit == 25


def test_invalid_limit_is_refused(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("ROADLOAD_MAX_UPLOAD_BYTES", "0")
    with pytest.raises(ValueError, match="max_upload_bytes"):
        Settings()


def test_get_settings_is_cached(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    get_settings.cache_clear()
    monkeypatch.setenv("ROADLOAD_DATA_DIR", str(tmp_path))
    try:
        assert get_settings() is get_settings()
        assert get_settings().data_dir == tmp_path.resolve()
    finally:
        get_settings.cache_clear()


def test_a_short_secret_key_is_refused(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("ROADLOAD_SECRET_KEY", "x" * 31)
    with pytest.raises(ValueError, match="at least 32 bytes"):
        Settings()
    monkeypatch.setenv("ROADLOAD_SECRET_KEY", "x" * 32)
    assert Settings().secret_key is not None
