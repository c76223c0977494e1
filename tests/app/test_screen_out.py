"""The comprehension check failed as often as it is offered: the participant is screened
out, and a live Prolific participant gets the study config's ``prolific.screen_out_code``
and its completion URL (``GET`` and ``POST /api/instructions``, ``"screened_out"``)."""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient

from app.services.participant.answers import MAX_INSTRUCTION_ATTEMPTS, SCREENED_OUT
from app.services.study.study_config import (
    DEFAULT_STUDY_CONFIG,
    StudyConfigError,
    load_study_config,
)
from tests.support.participant import (
    CORRECT_ANSWERS,
    Bot,
    client_for,
    events_of,
    participants_by_worker,
    prepared_settings,
)

SCREEN_OUT = "SCREENED1"
URL = f"https://app.prolific.com/submissions/complete?cc={SCREEN_OUT}"


def config_with(tmp_path: Path, **prolific: Any) -> Path:
    data = json.loads(DEFAULT_STUDY_CONFIG.read_text())
    data["prolific"].update(prolific)
    path = tmp_path / "study_config.json"
    path.write_text(json.dumps(data))
    return path


@pytest.fixture
def client(database_url: str, tmp_path: Path, stimulus_bundle: Path) -> Iterator[TestClient]:
    config = config_with(tmp_path, screen_out_code=SCREEN_OUT)
    settings = prepared_settings(
        database_url, tmp_path / "var", stimulus_bundle, study_config=config
    )
    with client_for(settings) as client:
        yield client


def wrong_answers() -> dict[str, str]:
    config = load_study_config(None)
    return {
        q["id"]: next(c for c in q["choices"] if c != q["answer"])
        for q in config.data["comprehension"]
    }


def fail_quiz(bot: Bot, times: int) -> list[dict[str, Any]]:
    return [
        bot.call("POST", "/api/instructions", json={"answers": wrong_answers()})
        for _ in range(times)
    ]


def test_a_prolific_participant_failing_the_check_at_the_cap_gets_the_screen_out_code(
    client: TestClient,
) -> None:
    bot = Bot(client, "5f0c1e2d3b4c", source="prolific")
    bot.start()
    answers = fail_quiz(bot, MAX_INSTRUCTION_ATTEMPTS)
    assert all(a["passed"] is False and a["screened_out"] is None for a in answers[:-1])
    assert answers[-1]["screened_out"] == {"code": SCREEN_OUT, "url": URL}
    assert answers[-1]["step"]["kind"] == "instructions"
    # A reload asks the server again: still screened out, and no further attempt counts.
    assert bot.call("GET", "/api/instructions")["screened_out"] == {"code": SCREEN_OUT, "url": URL}
    again = client.post(
        "/api/instructions", json={"answers": dict(CORRECT_ANSWERS)}, headers=bot.headers
    )
    assert again.status_code == 429, again.text
    assert bot.call("GET", "/api/session")["step"]["kind"] == "instructions"


def test_a_participant_below_the_cap_or_who_passed_is_not_screened_out(
    client: TestClient,
) -> None:
    bot = Bot(client, "5f0c1e2d3b4d", source="prolific")
    bot.start()
    fail_quiz(bot, MAX_INSTRUCTION_ATTEMPTS - 1)
    assert bot.call("GET", "/api/instructions")["screened_out"] is None
    passed = bot.call("POST", "/api/instructions", json={"answers": dict(CORRECT_ANSWERS)})
    assert passed["passed"] is True and passed["screened_out"] is None
    assert bot.call("GET", "/api/instructions")["screened_out"] is None


def test_a_screened_out_participant_gives_their_condition_slot_to_the_next_arrival(
    client: TestClient, database_url: str
) -> None:
    bots = {f"SLOT{k}": Bot(client, f"SLOT{k}", source="prolific") for k in range(4)}
    for bot in bots.values():
        bot.start()
    by_worker = participants_by_worker(database_url)
    conditions = [p.condition for p in by_worker.values()]
    full = next(c for c in conditions if conditions.count(c) == 2)  # two, one and one
    out = sorted(w for w, p in by_worker.items() if p.condition == full)
    for worker in out:
        fail_quiz(bots[worker], MAX_INSTRUCTION_ATTEMPTS - 1)
        assert participants_by_worker(database_url)[worker].slot_freed is None  # not yet at the cap
        fail_quiz(bots[worker], 1)
        # And the page keeps asking (a reload): still screened out, still no slot.
        assert bots[worker].call("GET", "/api/instructions")["screened_out"] is not None
    after = participants_by_worker(database_url)
    assert {w: after[w].slot_freed for w in out} == dict.fromkeys(out, SCREENED_OUT)
    assert sorted(e.participant_id for e in events_of(database_url, "screened_out")) == sorted(
        after[w].id for w in out
    )
    # Their condition now counts no one: the next arrival goes there (while they held
    # their slots it would go to one of the other two).
    Bot(client, "SLOTNEXT", source="prolific").start()
    assert participants_by_worker(database_url)["SLOTNEXT"].condition == full


@pytest.mark.parametrize(
    ("worker", "mode", "source"), [("SOMT", "live", "mturk"), ("5f0c1e2d3b4e", "debug", "prolific")]
)
def test_only_live_prolific_participants_get_the_screen_out_code(
    client: TestClient, worker: str, mode: str, source: str
) -> None:
    bot = Bot(client, worker, mode=mode, source=source)
    bot.start()
    answers = fail_quiz(bot, MAX_INSTRUCTION_ATTEMPTS)
    assert answers[-1]["screened_out"] == {"code": None, "url": None}


def test_without_a_screen_out_code_a_prolific_participant_gets_none(
    database_url: str, tmp_path: Path, stimulus_bundle: Path
) -> None:
    settings = prepared_settings(database_url, tmp_path / "var", stimulus_bundle)
    with client_for(settings) as client:
        bot = Bot(client, "5f0c1e2d3b4f", source="prolific")
        bot.start()
        answers = fail_quiz(bot, MAX_INSTRUCTION_ATTEMPTS)
    assert answers[-1]["screened_out"] == {"code": None, "url": None}


def test_the_study_config_reads_the_screen_out_code(tmp_path: Path) -> None:
    assert load_study_config(None).prolific_screen_out_code is None
    config = load_study_config(config_with(tmp_path, screen_out_code="NOPASS_1"))
    assert config.prolific_screen_out_code == "NOPASS_1"


@pytest.mark.parametrize(
    ("value", "message"),
    [
        ("", "prolific.screen_out_code must be 1 to 64"),
        ("has space", "prolific.screen_out_code must be 1 to 64"),
        ("a&cc=C1CALIB0", "prolific.screen_out_code must be 1 to 64"),
        ("X" * 65, "prolific.screen_out_code must be 1 to 64"),
        (12345, "prolific.screen_out_code must be 1 to 64"),
        (True, "prolific.screen_out_code must be 1 to 64"),
        ("C1CALIB0", "must differ from prolific.completion_code"),
    ],
)
def test_a_bad_screen_out_code_is_refused_naming_it(
    tmp_path: Path, value: Any, message: str
) -> None:
    with pytest.raises(StudyConfigError, match=message):
        load_study_config(config_with(tmp_path, screen_out_code=value))
