"""The server starts on both databases with the migrations applied, and its settings guard
a real study."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import inspect

from app.config import Settings, SettingsError, ensure_development_secrets
from app.db import build_engine
from app.main import create_app
from app.migrate import alembic_config, is_up_to_date, upgrade
from app.models import Base

STRONG = {
    "admin_token": "t0k-" + "9f3a1c7e5b2d4f60a8c1e3b5d7f9a2c4",
    "admin_password": "Correct-Horse-Battery-9",
    "secret_key": "k3y-" + "1b2c3d4e5f60718293a4b5c6d7e8f901",
}


def test_healthz_with_migrations_applied(database_url: str, tmp_path: Path) -> None:
    upgrade(database_url)
    assert is_up_to_date(database_url)
    engine = build_engine(database_url)
    tables = set(inspect(engine).get_table_names())
    engine.dispose()
    assert set(Base.metadata.tables) <= tables

    settings = Settings(database_url=database_url, var_dir=tmp_path, **STRONG)
    with TestClient(create_app(settings)) as client:
        response = client.get("/healthz")
    assert response.status_code == 200
    assert response.json() == {"status": "ok"}


def test_migrations_match_the_models_and_reverse(database_url: str) -> None:
    from alembic import command
    from alembic.autogenerate import compare_metadata
    from alembic.runtime.migration import MigrationContext

    upgrade(database_url)
    engine = build_engine(database_url)
    with engine.connect() as connection:
        diff = compare_metadata(MigrationContext.configure(connection), Base.metadata)
    assert diff == [], f"models and migrations disagree: {diff}"

    command.downgrade(alembic_config(database_url), "base")
    remaining = set(inspect(engine).get_table_names()) - {"alembic_version"}
    engine.dispose()
    assert remaining == set()
    assert not is_up_to_date(database_url)


def test_healthz_reports_an_unreachable_database(tmp_path: Path) -> None:
    # A directory cannot be opened as an SQLite file: the probe must say 503, not crash.
    settings = Settings(database_url=f"sqlite:///{tmp_path.as_posix()}", var_dir=tmp_path)
    with TestClient(create_app(settings)) as client:
        response = client.get("/healthz")
    assert response.status_code == 503
    assert response.json()["status"] == "unavailable"


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({"admin_token": ""}, "CALIB_ADMIN_TOKEN is not set"),
        ({"admin_password": "password"}, "CALIB_ADMIN_PASSWORD is a well-known default"),
        ({"secret_key": "short"}, "CALIB_SECRET_KEY must be at least 32 characters"),
        ({"admin_token": "a" * 40}, "CALIB_ADMIN_TOKEN has too few distinct characters"),
    ],
)
def test_production_refuses_weak_secrets(overrides: dict[str, str], message: str) -> None:
    with pytest.raises(SettingsError, match=message):
        Settings(env="production", **{**STRONG, **overrides})


def test_production_refuses_one_value_for_two_secrets() -> None:
    # The token and the session-signing key guard different things: one leaked value
    # must not open both.
    same = {**STRONG, "secret_key": STRONG["admin_token"]}
    with pytest.raises(SettingsError, match="CALIB_ADMIN_TOKEN and CALIB_SECRET_KEY must differ"):
        Settings(env="production", **same)


def test_production_accepts_strong_secrets(tmp_path: Path) -> None:
    settings = Settings(env="production", var_dir=tmp_path, **STRONG)
    assert settings.is_production
    # Production never writes or reads generated secrets.
    assert ensure_development_secrets(settings) == {}
    assert not (tmp_path / "secrets.json").exists()


def test_production_start_refuses_with_a_clear_message(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    from app.__main__ import main

    monkeypatch.setenv("CALIB_ENV", "production")
    with pytest.raises(SystemExit) as exit_info:
        main(["migrate"])
    assert "refusing to start in production" in str(exit_info.value)
    assert "CALIB_SECRET_KEY is not set" in str(exit_info.value)


def test_development_secrets_are_generated_once_and_shared(tmp_path: Path) -> None:
    first = Settings(var_dir=tmp_path)
    generated = ensure_development_secrets(first)
    assert set(generated) == {"admin_token", "admin_password", "secret_key"}
    assert len(first.admin_token) >= 32 and len(first.secret_key) >= 32

    second = Settings(var_dir=tmp_path)
    ensure_development_secrets(second)
    assert (second.admin_token, second.admin_password, second.secret_key) == (
        first.admin_token,
        first.admin_password,
        first.secret_key,
    )
    stored = json.loads((tmp_path / "secrets.json").read_text())
    assert stored["admin_token"] == first.admin_token
    assert (tmp_path / "secrets.json").stat().st_mode & 0o077 == 0

    configured = Settings(var_dir=tmp_path, admin_password="my-own-password-1")
    ensure_development_secrets(configured)
    assert configured.admin_password == "my-own-password-1"


def test_api_docs_are_served_in_development_only(tmp_path: Path) -> None:
    url = f"sqlite:///{(tmp_path / 'db.sqlite3').as_posix()}"
    upgrade(url)
    paths = ("/docs", "/redoc", "/openapi.json", "/docs/oauth2-redirect")
    development = Settings(database_url=url, var_dir=tmp_path, **STRONG)
    with TestClient(create_app(development)) as client:
        assert [client.get(path).status_code for path in paths] == [200, 200, 200, 200]
        assert "/api/admin/overview" in client.get("/openapi.json").json()["paths"]
    production = Settings(env="production", database_url=url, var_dir=tmp_path, **STRONG)
    with TestClient(create_app(production)) as client:
        assert [client.get(path).status_code for path in paths] == [404, 404, 404, 404]
        assert client.get("/healthz").status_code == 200


def test_production_refuses_the_example_prolific_code(tmp_path: Path) -> None:
    from app.__main__ import _prepare_study
    from app.services.study.study_config import DEFAULT_STUDY_CONFIG
    from tests.support.bundle import write_synthetic_bundle

    bundle = write_synthetic_bundle(tmp_path / "stimuli.json")
    database = f"sqlite:///{(tmp_path / 'calib.sqlite3').as_posix()}"
    upgrade(database)
    settings = Settings(
        env="production", var_dir=tmp_path, database_url=database, stimuli=bundle, **STRONG
    )
    with pytest.raises(SystemExit) as refused:
        _prepare_study(settings)
    assert "Prolific completion code is the shipped example" in str(refused.value)
    # The researcher's own config, with the study's own code, starts.
    own = json.loads(DEFAULT_STUDY_CONFIG.read_text())
    own["prolific"]["completion_code"] = "C7Q2XK9M"
    path = tmp_path / "study.json"
    path.write_text(json.dumps(own))
    settings.study_config = path
    assert "content hash" in _prepare_study(settings)
