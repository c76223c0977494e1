"""The Franka Panda (``planner/robots/panda.json``), a robot imported from its URDF, on a
table plane: the documented import, its plane and approach, its ground truth, a REMP
solve, and a bundle with it by file (``generate --robot``, a config naming a path)."""

from __future__ import annotations

import json
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
from helpers import assert_valid_trajectory

from planner.config import Config, from_dict, load_config
from planner.constraints import configuration_constraints, constraint_violation
from planner.ik import IkSolver
from planner.meshes import description_dir
from planner.reachability import classify_points, ground_truth, turn_seeds
from planner.robot import load_robot
from tests.support.requirements import require_module

PANDA_FILE = Path(__file__).parents[2] / "planner" / "robots" / "panda.json"
COARSE = 0.15  # m: the tests' ground-truth grid (the robot file's is 0.05)

# the command of docs/planner.md, "The Panda on a table"
IMPORT_ARGS = dict(
    base="panda_link0",
    tip="panda_hand_tcp",
    fixed={"panda_finger_joint1": 0.02, "panda_finger_joint2": 0.02},
    name="panda",
    plane=0.15,
    approach="down",
    table=0.0,
    workspace=(-0.85, 0.85, 0.0, 0.85),
    objects=[(0.2, 0.4), (-0.4, 0.3), (0.55, 0.75), (-0.7, 0.7)],
)


def _tool_axis(robot, q: np.ndarray) -> np.ndarray:
    """The tool frame's z-axis in the base frame, (M, 3) for q (M, n_q)."""
    _, rot = robot.frames_np(np.atleast_2d(q))
    return np.stack(
        [np.broadcast_to(np.asarray(rot[i][2], float), (len(np.atleast_2d(q)),)) for i in range(3)],
        axis=-1,
    )


def test_the_shipped_file_is_the_documented_import():
    require_module("yourdfpy")
    from planner.robot_import import import_robot

    urdf = description_dir("panda_description") / "urdf" / "panda.urdf"
    data = import_robot(urdf, **IMPORT_ARGS)
    shipped = json.loads(PANDA_FILE.read_text())
    np.testing.assert_allclose(data.pop("neutral_q"), shipped.pop("neutral_q"), atol=1e-6)
    assert json.loads(json.dumps(data)) == shipped


def test_the_panda_holds_its_tool_on_the_plane_pointing_down():
    robot = load_robot("panda")
    assert robot.on_plane and robot.approach == ("down", 2)
    labels = configuration_constraints(robot, ca.SX.sym("q", 7)).labels
    assert labels[:4] == ["tool_plane", "approach_down_x", "approach_down_y", "approach_down"]
    q = robot.neutral_q
    assert constraint_violation(robot, q)[0] < 1e-6
    assert abs(robot.points_np(q)[robot.tool_index, 2] - robot.tool_plane_z) < 1e-6
    np.testing.assert_allclose(_tool_axis(robot, q)[0], [0, 0, -1], atol=1e-6)
    # the PR2 keeps its one approach row
    c = load_robot("C")
    assert c.approach == ("horizontal", 0)
    labels = configuration_constraints(c, ca.SX.sym("q", c.n_q)).labels
    assert labels[:2] == ["tool_plane", "approach_horizontal"] and "approach_down" not in labels


def test_turn_seeds_face_the_point():
    robot = load_robot("panda")
    for point in ([0.5, 0.3], [-0.5, 0.3], [0.0, 0.6]):
        (seed, *_) = turn_seeds(robot, np.array(point))
        tool = robot.ee_np(seed)
        bearing = np.arctan2(tool[1], tool[0]) - np.arctan2(point[1], point[0])
        assert abs(np.angle(np.exp(1j * bearing))) < 1e-9


@pytest.fixture(scope="module")
def gt():
    return ground_truth(load_robot("panda"), COARSE, workers=2)


def test_ground_truth_is_ik_reachable_and_far_points_are_not(gt):
    robot = load_robot("panda")
    assert 0.3 <= gt.reachable.mean() <= 0.8
    flat_q = gt.q_ik.reshape(-1, robot.n_q)
    idx = np.flatnonzero(gt.reachable.ravel())
    for k in idx[::5]:
        q = flat_q[k]
        assert constraint_violation(robot, q)[0] < 1e-6
        np.testing.assert_allclose(robot.ee_np(q), gt.points[k], atol=1e-4)
        assert abs(robot.points_np(q)[robot.tool_index, 2] - robot.tool_plane_z) < 1e-6
        np.testing.assert_allclose(_tool_axis(robot, q)[0], [0, 0, -1], atol=1e-6)
    ik = IkSolver(robot)
    # beyond the arm's reach (about 0.8 m on the plane), and on the base itself
    for far in ([0.85, 0.85], [-0.85, 0.85], [0.0, 0.0]):
        p = np.array(far)
        assert not ik.solve_multi(p, turn_seeds(robot, p) + [robot.neutral_q]).reached
        assert not classify_points(robot, p[None])[0]
    # the base's neighbourhood is a hole in the reachable region; the front is reachable
    assert not gt.nearest(np.array([[0.0, 0.0]]))[0]
    assert gt.nearest(np.array([[0.0, 0.45]]))[0]


def test_objects_two_of_four_reachable_away_from_the_boundary():
    robot = load_robot("panda")
    objs = np.array([[o["x"], o["y"]] for o in robot.objects])
    flags = classify_points(robot, objs)
    assert list(flags) == [True, True, False, False]
    r = 0.01 * robot.workspace_scale
    for p, f in zip(objs, flags, strict=True):
        ring = p + r * np.array([[1, 0], [-1, 0], [0, 1], [0, -1]])
        assert (classify_points(robot, ring) == f).all()


def test_a_remp_solve_keeps_the_tool_on_the_plane(gt):
    from planner.remp import build_remp
    from planner.taskplan import start_set, target_set

    robot = load_robot("panda")
    cfg = Config()
    remp = build_remp(robot, cfg.remp)
    starts = start_set(robot, cfg.taskplan, cfg.seed)
    targets, target_q = target_set(robot, gt, starts, cfg.taskplan)
    b0 = np.full(remp.belief_shape, 0.5)
    res = remp.solve(starts[0], targets[0], b0)
    assert res.success
    assert_valid_trajectory(robot, res.q, targets[0], res.ee)
    np.testing.assert_allclose(res.q[0], starts[0])
    pts = robot.points_np(res.q)
    np.testing.assert_allclose(pts[:, robot.tool_index, 2], robot.tool_plane_z, atol=1e-6)
    np.testing.assert_allclose(
        _tool_axis(robot, res.q), np.tile([0, 0, -1], (len(res.q), 1)), atol=1e-5
    )
    assert np.linalg.norm(res.ee[-1] - res.ee[0]) > 0.05  # it moved


def _tiny_raw(robots: list[str]) -> dict:
    raw = load_config().to_dict()
    raw["version"] = "test-panda"
    raw["robots"] = robots
    raw["demos_per_robot"] = 1
    raw["traversal_draws"] = 1
    raw["taskplan"].update(n_starts=2, n_targets=3)
    raw["traversal"].update(n_seeds=2)
    raw["remp"].update(n_waypoints=10)
    raw["ground_truth"]["resolution"] = {"A": 0.02, "panda": COARSE}
    return raw


def test_a_config_may_name_a_robot_file_and_generate_adds_robot_files(tmp_path):
    from planner.bundle import generate_bundle
    from planner.cli import main, with_robot_files
    from planner.stimuli import Bundle

    # a config's robots may name a file: the bundle names the robot
    config = from_dict(_tiny_raw(["A", str(PANDA_FILE)]))
    assert config.for_robot(str(PANDA_FILE)).ground_truth.for_robot(load_robot("panda")) == COARSE
    bundle = generate_bundle(config, workers=2)
    assert set(bundle["robots"]) == {"A", "panda"}
    Bundle.from_json(bundle)  # the study's contract reads it
    entry = bundle["robots"]["panda"]
    assert entry["kind"] == "urdf" and len(entry["objects"]) == 4
    for kind in ("belief", "static"):
        assert len(entry["conditions"][kind]["demos"]) == 1
    robot = load_robot("panda")
    for demo in entry["conditions"]["belief"]["demos"]:
        pts = robot.points_np(np.asarray(demo["q"]))
        np.testing.assert_allclose(pts[:, robot.tool_index, 2], robot.tool_plane_z, atol=1e-5)

    # generate --robot FILE adds the file to the config's robots (the same bundle)
    cfg = tmp_path / "tiny.json"
    cfg.write_text(json.dumps(_tiny_raw(["A"])))
    assert with_robot_files(load_config(cfg), [PANDA_FILE]).robots == ("A", str(PANDA_FILE))
    out = tmp_path / "stimuli.json"
    code = main(
        ["generate", "--config", str(cfg), "--robot", str(PANDA_FILE), "--out", str(out), "--quiet"]
    )
    assert code == 0
    written = json.loads(out.read_text())
    assert written["content_hash"] == bundle["content_hash"]  # all but the solver's seconds
    # a robot planned twice is refused
    with pytest.raises(Exception, match="already planned"):
        with_robot_files(load_config(cfg), [PANDA_FILE, PANDA_FILE])
