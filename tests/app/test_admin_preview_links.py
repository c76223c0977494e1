"""Preview links per condition: ``POST /api/admin/preview-links`` gives one signed debug
link per condition of the stored study config; on a production server each starts a
debug participant (never counted among live data, a ``TEST-`` code) in its condition."""

from __future__ import annotations

import json
from collections.abc import Iterator
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any
from urllib.parse import parse_qs, urlsplit

import pytest
from fastapi.testclient import TestClient

from app.services.participant.debug_links import (
    debug_token_condition,
    debug_token_expiry,
    make_debug_token,
)
from app.services.study.study_config import DEFAULT_STUDY_CONFIG
from tests.support.participant import SECRET, Bot, client_for, prepared_settings, snapshot

ADMIN = {"Authorization": "Bearer admin-token-0123456789-abcdefghijklmnop"}


def config_with(tmp_path: Path, conditions: list[str]) -> Path:
    data = json.loads(DEFAULT_STUDY_CONFIG.read_text())
    data["conditions"] = conditions
    path = tmp_path / "study_config.json"
    path.write_text(json.dumps(data))
    return path


@pytest.fixture
def production(database_url: str, tmp_path: Path, stimulus_bundle: Path) -> Iterator[TestClient]:
    config = config_with(tmp_path, ["static", "belief"])
    settings = prepared_settings(
        database_url, tmp_path / "var", stimulus_bundle, env="production", study_config=config
    )
    with client_for(settings) as client:
        client.database_url = database_url  # type: ignore[attr-defined]
        yield client


def token_of(url: str) -> str:
    parts = urlsplit(url)
    assert parts.path == "/study" and not parts.netloc, url
    (token,) = parse_qs(parts.query)["debug"]
    return token


def preview_links(client: TestClient, hours: float = 24) -> dict[str, Any]:
    made = client.post("/api/admin/preview-links", json={"hours": hours}, headers=ADMIN)
    assert made.status_code == 200, made.text
    return dict(made.json())


def body(worker: str, link: str | None, **extra: Any) -> dict[str, Any]:
    return {
        "worker_id": worker,
        "assignment_id": worker,
        "source": "direct",
        "mode": "debug",
        "consent": True,
        "debug_link": link,
        **extra,
    }


def test_one_link_per_condition_of_the_stored_config(production: TestClient) -> None:
    before = datetime.now(UTC)
    made = preview_links(production)
    assert set(made) == {"links", "expires_at"}
    # The stored config's conditions, in the study's order (not the config file's).
    assert [link["condition"] for link in made["links"]] == ["belief", "static"]
    expires_at = datetime.fromisoformat(made["expires_at"])
    assert before + timedelta(hours=24, seconds=-2) <= expires_at
    assert expires_at <= datetime.now(UTC) + timedelta(hours=24, seconds=1)
    for link in made["links"]:
        token = token_of(link["url"])
        assert debug_token_condition(SECRET, token) == link["condition"]
        assert debug_token_expiry(SECRET, token) == int(expires_at.timestamp())
        # The page names the condition it previews.
        page = production.get(link["url"])
        assert page.status_code == 200
        assert f'data-condition="{link["condition"]}"' in page.text
        assert f"Preview of the {link['condition']} condition" in page.text
    # No credentials, no links; hours as the debug link's.
    assert production.post("/api/admin/preview-links", json={"hours": 1}).status_code == 401
    for hours in (0, 169, "24", None):
        refused = production.post("/api/admin/preview-links", json={"hours": hours}, headers=ADMIN)
        assert refused.status_code == 422, refused.text
        assert refused.json()["detail"][0]["loc"] == ["body", "hours"]


def test_a_preview_link_starts_a_debug_participant_in_its_condition(
    production: TestClient,
) -> None:
    for link in preview_links(production)["links"]:
        for attempt in range(3):  # whatever the balance, always the link's condition
            bot = Bot(production, f"PV-{link['condition']}-{attempt}", mode="debug")
            answer = bot.call(
                "POST", "/api/sessions", expect=201, json=body(bot.worker_id, token_of(link["url"]))
            )
            assert answer["condition"] == link["condition"]
    bot = Bot(production, "PV-DONE", mode="debug", source="direct")
    link = preview_links(production)["links"][1]
    bot.extra["debug_link"] = token_of(link["url"])
    done = bot.run()
    assert done["completion_code"].startswith("TEST-")
    assert bot.call("GET", "/api/session")["condition"] == link["condition"]
    # Never among the live participants.
    listed = production.get("/api/admin/participants", params={"mode": "live"}, headers=ADMIN)
    assert listed.status_code == 200, listed.text
    assert listed.json()["items"] == []


def test_a_preview_link_refuses_another_condition_or_one_the_study_does_not_run(
    production: TestClient,
) -> None:
    belief = token_of(preview_links(production)["links"][0]["url"])
    cases = [
        (body("PV-X1", belief, condition="static"), ["body", "condition"], "'belief'"),
        (
            body("PV-X2", make_debug_token(SECRET, 1, condition="traversal")),
            ["body", "debug_link"],
            "'traversal' is not one of this study's conditions",
        ),
    ]
    for sent, loc, message in cases:
        before = snapshot(production.database_url)  # type: ignore[attr-defined]
        refused = production.post("/api/sessions", json=sent)
        assert refused.status_code == 422, refused.text
        (error,) = refused.json()["detail"]
        assert error["loc"] == loc and message in error["msg"], error
        assert snapshot(production.database_url) == before  # type: ignore[attr-defined]
    # A forged or expired preview link is no debug link at all.
    forged = make_debug_token("another-secret-key-of-enough-length-000", 1, condition="belief")
    expired = make_debug_token(
        SECRET, 1, now=datetime.now(UTC).timestamp() - 7200, condition="belief"
    )
    for link in (forged, expired):
        refused = production.post("/api/sessions", json=body("PV-X3", link))
        assert refused.status_code == 403 and refused.json()["detail"] == "mode_not_allowed"
        assert debug_token_condition(SECRET, link) is None
    # A plain debug link has no condition: its participant is assigned one.
    assert debug_token_condition(SECRET, make_debug_token(SECRET, 1)) is None
