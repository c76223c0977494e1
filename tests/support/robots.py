"""A small stimulus bundle with a robot imported from its URDF (the Franka Panda of
``planner/robots/panda.json``), for the tests that take it through the study."""

from __future__ import annotations

import json
from pathlib import Path

from planner.bundle import generate_bundle
from planner.cli import with_robot_files
from planner.config import from_dict, load_config

PANDA_FILE = Path(__file__).parents[2] / "planner" / "robots" / "panda.json"


def write_panda_bundle(path: Path, robots: list[str], demos_per_robot: int = 1) -> Path:
    """``robots`` (names of shipped robots) and the Panda, added by its file as
    ``generate --robot`` adds it, on coarse grids; written to ``path``."""
    raw = load_config().to_dict()
    raw.update(
        version="test-panda", robots=robots, demos_per_robot=demos_per_robot, traversal_draws=2
    )
    raw["taskplan"].update(n_starts=2, n_targets=3)
    raw["traversal"].update(n_seeds=2)
    raw["remp"].update(n_waypoints=10)
    raw["ground_truth"]["resolution"] = {"A": 0.02, "panda": 0.15}
    config = with_robot_files(from_dict(raw), [PANDA_FILE])
    path.write_text(json.dumps(generate_bundle(config, workers=2)))
    return path
