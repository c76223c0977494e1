"""What the participant's page gets from the server rather than writing itself: the step
kinds with their labels and layout, the Likert statements, the game's reward rule. The
page's scripts (static/js/study/) read them from the #study-facts JSON of /study."""

from __future__ import annotations

import json
import re
from collections.abc import Iterator
from pathlib import Path
from typing import get_args

import pytest
from fastapi.testclient import TestClient

from app.vocabulary import (
    LIKERT_ITEMS,
    LIKERT_STATEMENTS,
    PROBE,
    ROBOT_STEP_KINDS,
    STEP_KINDS,
    STEP_LABELS,
    StepKind,
)
from planner.game import OBJECT_REWARD, ROUND_PENALTY
from tests.support.participant import client_for, prepared_settings


@pytest.fixture
def client(database_url: str, tmp_path: Path, stimulus_bundle: Path) -> Iterator[TestClient]:
    settings = prepared_settings(database_url, tmp_path / "var", stimulus_bundle)
    with client_for(settings) as client:
        yield client


def _facts(client: TestClient) -> dict:
    page = client.get("/study?debug=1")
    assert page.status_code == 200
    found = re.search(
        r'<script type="application/json" id="study-facts">(.*?)</script>', page.text, re.S
    )
    assert found, "the study page has no #study-facts"
    return json.loads(found.group(1))


def test_every_step_kind_is_named_once_with_its_label() -> None:
    assert sorted(STEP_KINDS) == sorted(get_args(StepKind))
    assert len(set(STEP_KINDS)) == len(STEP_KINDS)
    assert set(STEP_LABELS) == set(STEP_KINDS)
    assert all(label.strip() for label in STEP_LABELS.values())


def test_the_page_gets_the_steps_statements_and_reward_rule_from_the_server(
    client: TestClient,
) -> None:
    facts = _facts(client)
    steps = facts["steps"]
    assert set(steps) == set(STEP_KINDS)
    assert {kind: step["label"] for kind, step in steps.items()} == STEP_LABELS
    # the robot's steps and the probes are drawn on a board; the others are text
    board = {kind for kind, step in steps.items() if step["board"]}
    assert board == {*ROBOT_STEP_KINDS, PROBE}
    assert facts["likert"] == [[item, LIKERT_STATEMENTS[item]] for item in LIKERT_ITEMS]
    assert facts["game"] == {"object_reward": OBJECT_REWARD, "round_penalty": ROUND_PENALTY}
