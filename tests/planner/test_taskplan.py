"""Task planning: S, G, greedy, Algorithm 3 (with its budget), Algorithm 2, traversal."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from helpers import assert_valid_trajectory

from planner import PlannerError
from planner.bundle import build_planner
from planner.config import Config, TaskPlanParams, TraversalParams
from planner.reachability import classify_points
from planner.robot import load_robot
from planner.taskplan import (
    enumeration_size,
    fixed_t,
    greedy,
    incremental,
    remp_t,
)
from planner.traversal import iou_curve, traversal_demos

CFG = Config()


@pytest.fixture(scope="module")
def planner_a():
    return build_planner(load_robot("A"), CFG)


@pytest.fixture(scope="module")
def small_a():
    cfg = Config(taskplan=TaskPlanParams(n_starts=1, n_targets=3))
    return build_planner(load_robot("A"), cfg)


def test_start_set_is_near_neutral_and_target_set_is_far_and_reachable(planner_a):
    p = planner_a
    robot = p.robot
    assert len(p.starts) == CFG.taskplan.n_starts
    np.testing.assert_allclose(p.starts[0], robot.neutral_q)
    assert np.all(np.linalg.norm(p.starts - robot.neutral_q, axis=1) < CFG.taskplan.a1)
    assert len(np.unique(p.starts.round(6), axis=0)) == len(p.starts)
    assert classify_points(robot, p.targets).all()
    ee_s = robot.ee_np(p.starts)
    d = np.linalg.norm(p.targets[:, None] - ee_s[None], axis=2).min(axis=1)
    assert np.all(d > CFG.taskplan.a2 * robot.workspace_scale)


def test_greedy_picks_the_lowest_sigma_pair_at_each_step(planner_a):
    p = planner_a
    demos = greedy(p, 2, "belief")
    # step 2, recomputed by brute force over every other pair
    paths = [demos[0].path]
    sigmas = {}
    for pair in p.pairs:
        if pair == demos[0].pair:
            continue
        res = p.trajectory(pair, paths, "belief")
        if res.success:
            sigmas[pair] = p.sigma(paths + [res.ee])
    assert demos[1].pair == min(sigmas, key=lambda k: sigmas[k])
    for d in demos:
        assert_valid_trajectory(p.robot, d.result.q, d.target, d.result.ee)


def test_belief_and_static_share_the_first_demo_then_differ(planner_a):
    p = planner_a
    belief = greedy(p, 4, "belief")
    static = greedy(p, 4, "static")
    np.testing.assert_allclose(belief[0].result.q, static[0].result.q, atol=1e-6)
    for b, s in zip(belief[1:], static[1:], strict=True):
        assert b.pair != s.pair or np.abs(b.result.ee - s.result.ee).max() > 1e-3
    # the expressive demos leave a better simulated estimate than the functional ones
    assert iou_curve(p, belief)[-1] > iou_curve(p, static)[-1]


def test_algorithm_3_is_the_best_ordered_sequence(small_a):
    p = small_a
    demos, sigma = fixed_t(p, 2, "belief", budget=100)
    brute = {}
    for seq in itertools.permutations(p.pairs, 2):
        brute[seq] = p.sigma([d.path for d in remp_t(p, seq, "belief")])
    best = min(brute, key=lambda k: brute[k])
    assert tuple(d.pair for d in demos) == best
    assert sigma == pytest.approx(brute[best])
    # order matters: the two orders of the best pair set give different sigmas
    assert brute[best] != pytest.approx(brute[best[::-1]], abs=1e-9)


def test_algorithm_3_refuses_beyond_its_budget(planner_a):
    n = len(planner_a.pairs)
    size = enumeration_size(n, 4)
    assert size == sum(math.factorial(n) // math.factorial(n - t) for t in range(1, 5))
    with pytest.raises(PlannerError, match=r"needs \d+ REMP solves, over the budget of 1000"):
        fixed_t(planner_a, 4, "belief", budget=1000)


def test_algorithm_2_stops_when_sigma_stops_falling(small_a):
    p = small_a
    params = TaskPlanParams(n_starts=1, n_targets=3, epsilon=1e9, max_demos=3, budget=100)
    assert len(incremental(p, "belief", params)) == 1  # any decrease is below epsilon
    params = TaskPlanParams(n_starts=1, n_targets=3, epsilon=-1e9, max_demos=3, budget=100)
    assert len(incremental(p, "belief", params)) == 3  # never stops early: runs to max_demos


def test_traversal_is_seeded_continuous_and_reaches_new_waypoints(planner_a):
    p = planner_a
    params = TraversalParams()
    a = traversal_demos(p, 4, 5, params, CFG.taskplan.target_margin)
    b = traversal_demos(p, 4, 5, params, CFG.taskplan.target_margin)
    c = traversal_demos(p, 4, 6, params, CFG.taskplan.target_margin)
    np.testing.assert_array_equal([d.target for d in a], [d.target for d in b])
    assert not np.allclose([d.target for d in a], [d.target for d in c])
    np.testing.assert_allclose(a[0].start_q, p.robot.neutral_q)
    for prev, nxt in zip(a[:-1], a[1:], strict=True):
        np.testing.assert_allclose(nxt.start_q, prev.result.q[-1])
    for d in a:
        assert_valid_trajectory(p.robot, d.result.q, d.target, d.result.ee)
    curve = iou_curve(p, a)
    assert len(curve) == 4 and all(0 <= v <= 1 for v in curve)
