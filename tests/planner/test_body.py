"""The PR2 as a body: the tucked left arm, head and torso block the right arm, along
paths as well as at waypoints, and the ground truth and REMP use the same model."""

from __future__ import annotations

import json

import numpy as np
import pytest

from planner.body import body_shapes, collision_model, configuration_gap, path_violation
from planner.constraints import constraint_violation
from planner.reachability import classify_points
from planner.robot import load_robot

# A configuration whose forearm is in the tucked left arm's shoulder, one whose arm is in
# the head (found by a seeded search over the joint limits; every other check clears)
IN_LEFT_SHOULDER = [0.259, -0.004, -1.362, -1.79, 0.73, -0.286, 2.404]
IN_HEAD = [0.227, -0.34, -0.509, -1.972, -1.9, -0.569, -0.753]
# two configurations that both clear everything, the upper arm rolling between them
# through the head
# Two configurations that differ only in the upper arm's roll: both keep the clearance,
# the roll between them takes the forearm through the head.
ROLL_A = [-0.253, -0.354, -0.888, -2.099, -1.919, -0.548, -0.529]
ROLL_B = [-0.253, -0.354, 0.65, -2.099, -1.919, -0.548, -0.529]


def without_body(tmp_path, keep: tuple[str, ...] = ()):
    """Robot C with no body (only the table), keeping the body boxes named in ``keep``."""
    robot = load_robot("C")
    data = json.loads(robot.path.read_text())
    col = data["collision"]
    col["body"] = [b for b in col["body"] if b["name"] in keep]
    col.pop("tucked_left_arm")
    path = tmp_path / "C-no-body.json"
    path.write_text(json.dumps(data))
    return load_robot(path)


def thin_arm(tmp_path):
    """Robot C with the thinner arm of planner 0.4 (capsules 5 / 4 / 4 cm, tool plane at
    0.755): a geometry in which a played curve and its joint-space line part ways around
    the head (THIN_A, CURVE_MID, THIN_B below)."""
    robot = load_robot("C")
    data = json.loads(robot.path.read_text())
    for link, radius in zip(data["collision"]["arm_links"], (0.05, 0.04, 0.04), strict=True):
        link["radius"] = radius
    data["tool_plane"]["z"] = 0.755
    data["neutral_q"] = [-0.505010936, 0.263800119, -1.646660383, -1.475137133, -0.065905316,
                         -0.478077705, 0.0]  # fmt: skip
    path = tmp_path / "C-thin-arm.json"
    path.write_text(json.dumps(data))
    return load_robot(path)


def test_the_body_is_the_robot_files_shapes():
    robot = load_robot("C")
    names = [s.name for s in body_shapes(robot)]
    for part in ("base", "torso_lower", "torso_upper", "head", "l_shoulder_pan_link"):
        assert part in names
    # the tucked left arm is placed by forward kinematics at its tucked pose: the upper
    # arm hangs from the left shoulder down to the elbow, the forearm crosses in front
    arm = {s.name: s for s in body_shapes(robot) if s.kind == "capsule"}
    np.testing.assert_allclose(arm["l_upper_arm"].a, [0.05, 0.194, 0.8907], atol=2e-3)
    assert arm["l_upper_arm"].b[2] < 0.6 and arm["l_forearm"].b[1] < 0  # across the body
    assert (
        load_robot("A").data.get("collision") is None and collision_model(load_robot("A")) is None
    )


@pytest.mark.parametrize("q", [IN_LEFT_SHOULDER, IN_HEAD], ids=["left arm", "head"])
def test_the_tucked_arm_and_head_block_a_path_that_went_through_them(q, tmp_path):
    robot, bare = load_robot("C"), without_body(tmp_path)
    q = np.array(q)
    start = robot.neutral_q
    path = np.linspace(start, q, 8)
    # without the body (the table only) nothing is in the way ...
    assert configuration_gap(bare, q)[0] > 0.01
    assert path_violation(bare, np.array([q, q])) == 0.0
    # ... with it the configuration, and any path through it, is in collision
    assert configuration_gap(robot, q)[0] < -0.02
    assert constraint_violation(robot, q[None])[0] > 0
    assert path_violation(robot, path) > 0.02


def test_the_base_blocks_an_arm_below_the_table_edge(tmp_path):
    # the base's box alone (no table, which would hide it) stops a hand lowered onto it
    robot = without_body(tmp_path, keep=("base",))
    model = collision_model(robot)
    assert model is not None
    from planner.body import NP, Shape, squared_clearance

    base = next(s for s in model.shapes if s.name == "base")
    assert isinstance(base, Shape)
    inside = [np.array([0.2]), np.array([0.0]), np.array([0.2])]
    above = [np.array([0.2]), np.array([0.0]), np.array([0.4])]
    assert squared_clearance(NP, inside, base)[0] == 0.0
    assert squared_clearance(NP, above, base)[0] == pytest.approx((0.4 - 0.281) ** 2)


def test_a_segment_free_at_both_ends_but_through_the_head_between_is_caught():
    robot = load_robot("C")
    a, b = np.array(ROLL_A), np.array(ROLL_B)
    # both waypoints keep the clearance: a check at the waypoints alone passes
    gaps = configuration_gap(robot, np.stack([a, b]))
    assert np.all(gaps > collision_model(robot).clearance)
    # the middle of the segment is in the head
    assert configuration_gap(robot, (a + b) / 2)[0] < -0.02
    # the subdivided check catches it, and a short hop that stays clear passes
    assert path_violation(robot, np.stack([a, b])) > 0.02
    assert path_violation(robot, np.stack([a, a + 0.01 * (b - a)])) == 0.0


def test_the_dense_check_subdivides_by_the_lipschitz_bound():
    from planner.body import checked_configurations, dense_check_count, substeps

    robot = load_robot("C")
    model = collision_model(robot)
    a, b = np.array(ROLL_A), np.array(ROLL_B)
    k = substeps(model, (b - a)[None])[0]
    rho = np.stack([p.rho for p in model.points])
    assert (rho @ np.abs(b - a)).max() / k <= model.clearance + 1e-12
    # two waypoints: the curve is the line; consecutive checked configurations are at
    # most one clearance of displacement bound apart, and each demands half the
    # clearance plus half that bound
    qq, demand = checked_configurations(model, np.stack([a, b]))
    assert dense_check_count(robot, np.stack([a, b])) == len(qq)
    np.testing.assert_allclose(qq[0], a)
    np.testing.assert_allclose(qq[-1], b)
    apart = (np.abs(np.diff(qq, axis=0)) @ rho.T).max(axis=1)
    assert apart.max() <= model.clearance + 1e-12
    assert len(qq) <= k + 2
    assert np.all(demand <= model.clearance + 1e-12) and np.all(demand >= model.clearance / 2)
    # the bound holds: sampled motion of every checked point over the segment is below it
    t = np.linspace(0, 1, 200)[:, None]
    pts = robot.points_np(a + t * (b - a))
    for p, r in zip(model.points, rho, strict=True):
        pos = pts[:, p.i0] + p.fraction * (pts[:, p.i1] - pts[:, p.i0])
        moved = np.linalg.norm(pos - pos[0], axis=1).max()
        assert moved <= r @ np.abs(b - a) + 1e-9


# A third waypoint between ROLL_A and ROLL_B (found by a seeded search) with which the
# joint-space polyline keeps more than the clearance from the head everywhere but the
# PCHIP curve the animation plays through the same waypoints goes into the head
THIN_A = [0.227, -0.34, -1.034, -1.972, -1.9, -0.569, -0.753]
THIN_B = [0.227, -0.34, 0.316, -1.972, -1.9, -0.569, -0.753]
CURVE_MID = [0.269, 0.289, -0.491, -2.027, -1.401, -0.712, -0.91]


def _line(q: np.ndarray, n: int = 2000) -> np.ndarray:
    t = np.linspace(0.0, 1.0, n)[:, None]
    return np.concatenate([q[i] + t * (q[i + 1] - q[i]) for i in range(len(q) - 1)])


def test_the_dense_check_follows_the_curve_the_animation_plays(tmp_path):
    from planner.animation import animate, minimum_jerk
    from planner.config import AnimationParams
    from planner.curve import joint_curve

    robot = thin_arm(tmp_path)
    c = collision_model(robot).clearance
    q = np.array([THIN_A, CURVE_MID, THIN_B])
    # every waypoint, and the joint-space line between them, keeps the whole clearance:
    # a check along the line passes
    assert configuration_gap(robot, q).min() > c
    assert configuration_gap(robot, _line(q)).min() > c
    # the motion shown goes into the head ...
    anim = animate(robot, q, AnimationParams())
    assert configuration_gap(robot, anim.q).min() < -0.01
    # ... along the curve the dense check follows, and the check rejects it
    curve = joint_curve(q)
    tau = np.arange(len(anim.q)) / (len(anim.q) - 1)
    np.testing.assert_allclose(anim.q, curve(minimum_jerk(tau) * curve.length), atol=1e-12)
    assert path_violation(robot, q) > 0.02


def test_a_path_that_passes_keeps_half_the_clearance_along_the_played_curve():
    import dataclasses

    from planner.animation import animate
    from planner.config import AnimationParams
    from planner.curve import joint_curve

    robot = load_robot("C")
    c = collision_model(robot).clearance
    lo, hi = robot.limit_arrays()
    lo, hi = np.where(np.isfinite(lo), lo, -np.pi), np.where(np.isfinite(hi), hi, np.pi)
    rng = np.random.default_rng(3)
    params = dataclasses.replace(AnimationParams(), fps=500)
    passed = 0
    for _ in range(60):
        # a random walk of 6 waypoints from a configuration near the body
        q = [np.array(ROLL_A) + rng.normal(size=robot.n_q) * 0.3]
        for _ in range(5):
            q.append(np.clip(q[-1] + rng.normal(size=robot.n_q) * 0.15, lo, hi))
        path = np.stack(q)
        curve = joint_curve(path)
        s = np.linspace(0.0, curve.length, 3000)
        dense = curve(s)
        # every joint is monotone between two waypoints (what the check's bound rests on)
        seg = np.searchsorted(curve.knots, s, side="right").clip(1, len(curve.knots) - 1) - 1
        for i in range(len(curve.knots) - 1):
            on = dense[seg == i]
            steps = np.diff(on, axis=0) * np.sign(path[i + 1] - path[i])
            assert np.all(steps >= -1e-12)
        if path_violation(robot, path) > 0.0:
            continue
        passed += 1
        shown = animate(robot, path, params).q
        assert configuration_gap(robot, dense).min() >= c / 2 - 1e-9
        assert configuration_gap(robot, shown).min() >= c / 2 - 1e-9
    assert passed >= 5  # the property is tested on real passing paths


def test_ground_truth_excludes_points_only_reachable_through_the_body(tmp_path):
    # a pillar added to the body over two reachable table points: the ground truth
    # (the same IK, now with the pillar) calls them unreachable, and the points beside
    # the pillar stay reachable
    robot = load_robot("C")
    points = np.array([[0.2, 0.5], [0.2, 0.6], [-0.3, 0.65]])
    before = classify_points(robot, points)
    assert before.all()
    data = json.loads(robot.path.read_text())
    x_bf = [0.45, 0.65]  # workspace y 0.5-0.6 is base x 0.5-0.6
    y_bf = [-0.25, -0.15]  # workspace x 0.2 is base y -0.2
    data["collision"]["body"].append(
        {
            "name": "pillar",
            "type": "box",
            "min": [x_bf[0], y_bf[0], 0.70],
            "max": [x_bf[1], y_bf[1], 1.5],
        }
    )
    path = tmp_path / "C-pillar.json"
    path.write_text(json.dumps(data))
    after = classify_points(load_robot(path), points)
    assert after.tolist() == [False, False, True]


def test_the_drawing_gets_the_models_body_one_piece_at_the_table_edge():
    from planner.body import body_footprint

    robot = load_robot("C")
    shapes = body_footprint(robot)
    boxes = {s["name"]: s for s in shapes if s["type"] == "box"}
    base = boxes["base"]
    # the base stands at the table: its front edge within 5 cm of the table's near edge
    assert abs(base["y"][1] - robot.workspace["y"][0]) < 0.05
    # every other part overlaps the base seen from above: one connected body
    for s in shapes:
        lo = s["x"][0] if s["type"] == "box" else min(s["a"][0], s["b"][0]) - s["radius"]
        hi = s["x"][1] if s["type"] == "box" else max(s["a"][0], s["b"][0]) + s["radius"]
        assert lo < base["x"][1] and hi > base["x"][0], s["name"]
    # only what rises above the table top (and the base) is drawn: not the tucked forearm
    assert "l_forearm" not in {s["name"] for s in shapes}
    assert body_footprint(load_robot("A")) == []


def test_every_pair_at_once_gives_each_pairs_own_value_to_the_bit():
    """The checks' vectorised pairs (pair_squared_clearances, the violations of
    constraint_violation) against the one-pair function the NLP's rows are built from."""
    from planner.body import NP, pair_squared_clearances, sample_positions, squared_clearance

    robot = load_robot("C")
    model = collision_model(robot)
    lo, hi = robot.limit_arrays()
    lo, hi = np.where(np.isfinite(lo), lo, -np.pi), np.where(np.isfinite(hi), hi, np.pi)
    q = np.random.default_rng(3).uniform(lo, hi, size=(200, robot.n_q))
    pts = robot.points_np(q)
    per = [[pts[:, e, k] for k in range(3)] for e in range(pts.shape[1])]
    got = pair_squared_clearances(model, sample_positions(model, per))
    shapes = {model.shapes[j].kind for _, j in model.all_pairs}
    assert shapes == {"box", "capsule"}  # both branches
    for row, (i, j) in enumerate(model.all_pairs):
        one = squared_clearance(NP, model.samples[i].position(per), model.shapes[j])
        np.testing.assert_array_equal(got[row], one)
    # constraint_violation: the largest of the rows one by one, as before.
    from planner.constraints import _raw_constraints

    frames, rot = robot.frames_np(q)
    arrays = [np.stack([np.broadcast_to(np.asarray(c, float), len(q)) for c in p]) for p in frames]
    lo_q, hi_q = robot.limit_arrays()
    worst = np.maximum(np.max(lo_q - q, axis=1), np.max(q - hi_q, axis=1)).clip(min=0.0)
    for expr, lo_b, hi_b, _ in _raw_constraints(robot, arrays, rot, NP, pairs="all"):
        e = np.broadcast_to(np.asarray(expr, dtype=float), len(q))
        worst = np.maximum(worst, np.maximum(lo_b - e, e - hi_b).clip(min=0.0))
    assert (worst > 0).sum() > 50  # most random configurations collide somewhere
    np.testing.assert_array_equal(constraint_violation(robot, q), worst)
