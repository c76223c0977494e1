"""A robot that is none of A, B, C, through the study: the Franka Panda
(``planner/robots/panda.json``, imported from its URDF) in a bundle generated with
``generate --robot FILE``, served, taken by participants of every condition, and
analysed beside robot A."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from app.services.analysis.pilot import run_http_pilot
from tests.support.participant import Bot, client_for, prepared_settings
from tests.support.robots import write_panda_bundle

ADMIN = {"Authorization": "Bearer admin-token-0123456789-abcdefghijklmnop"}


@pytest.fixture(scope="module")
def panda_bundle(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A small bundle of robots A and the Panda (coarse grids, one demonstration each)."""
    return write_panda_bundle(tmp_path_factory.mktemp("panda") / "stimuli.json", ["A"])


def test_participants_of_every_condition_take_the_study_with_the_panda_and_it_is_analysed(
    panda_bundle: Path, tmp_path: Path
) -> None:
    url = f"sqlite:///{(tmp_path / 'study.sqlite3').as_posix()}"
    settings = prepared_settings(url, tmp_path / "var", panda_bundle)
    with client_for(settings) as client:
        seen: dict[str, Any] = {}
        for k in range(3):
            bot = Bot(client, f"WPANDA{k}")
            completion = bot.run()
            assert completion["completion_code"]
            seen[bot.session["condition"]] = bot
        assert set(seen) == {"belief", "static", "traversal"}  # balanced over the three

        # each participant met both robots, the Panda drawn from its own geometry
        for bot in seen.values():
            assert sorted(bot.session["robot_order"]) == ["A", "panda"]
            demos = bot.call("GET", "/api/robots/panda/demonstrations")
            assert demos["robot"]["kind"] == "urdf"
            assert demos["demos"], bot.session["condition"]
            queries = bot.call("GET", "/api/robots/panda/queries")
            assert queries["points"]
            assert all("reachable" not in p for p in queries["points"])  # no ground truth

        analysis = client.get("/api/admin/analysis", headers=ADMIN)
        assert analysis.status_code == 200, analysis.text
        result = analysis.json()
        assert result["n_participants"] == 3 and result["n_observations"] == 6
        panda = result["by_robot_condition"]["panda"]
        for condition in ("belief", "static", "traversal"):
            assert panda[condition]["iou"]["n"] == 1
            assert 0.0 <= panda[condition]["iou"]["mean"] <= 1.0
        stimuli = client.get("/api/admin/stimuli", headers=ADMIN)
        assert stimuli.status_code == 200 and "panda" in json.dumps(stimuli.json())


def test_a_pilot_of_simulated_participants_takes_the_panda_and_is_analysed(
    panda_bundle: Path, tmp_path: Path
) -> None:
    url = f"sqlite:///{(tmp_path / 'pilot.sqlite3').as_posix()}"
    settings = prepared_settings(url, tmp_path / "var", panda_bundle)
    with client_for(settings) as client:
        result = run_http_pilot("", 6, seed=2, client=client)
        assert result["completed"] == 6, result
        pilot = client.get("/api/admin/analysis?mode=debug", headers=ADMIN).json()
        assert pilot["n_participants"] == 6 and pilot["n_observations"] == 12
        by_condition = pilot["by_robot_condition"]["panda"]
        assert sum(by_condition[c]["iou"]["n"] for c in by_condition) == 6
        fit = client.get("/api/admin/human-model?mode=debug", headers=ADMIN)
        assert fit.status_code == 200, fit.text
