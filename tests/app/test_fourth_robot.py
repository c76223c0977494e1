"""A robot that is none of A, B, C, through the study: the Franka Panda
(``planner/robots/panda.json``, imported from its URDF) in a bundle generated with
``generate --robot FILE``, served, taken by participants of every condition, and
analysed beside robot A."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from planner.bundle import generate_bundle
from planner.cli import with_robot_files
from planner.config import from_dict, load_config
from tests.support.participant import Bot, client_for, prepared_settings

PANDA_FILE = Path(__file__).parents[2] / "planner" / "robots" / "panda.json"
ADMIN = {"Authorization": "Bearer admin-token-0123456789-abcdefghijklmnop"}


@pytest.fixture(scope="module")
def panda_bundle(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A small bundle of robots A and the Panda (coarse grids, one demonstration each)."""
    raw = load_config().to_dict()
    raw.update(version="test-fourth-robot", robots=["A"], demos_per_robot=1, traversal_draws=2)
    raw["taskplan"].update(n_starts=2, n_targets=3)
    raw["traversal"].update(n_seeds=2)
    raw["remp"].update(n_waypoints=10)
    raw["ground_truth"]["resolution"] = {"A": 0.02, "panda": 0.15}
    config = with_robot_files(from_dict(raw), [PANDA_FILE])
    path = tmp_path_factory.mktemp("panda") / "stimuli.json"
    path.write_text(json.dumps(generate_bundle(config, workers=2)))
    return path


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
