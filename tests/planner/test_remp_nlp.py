"""REMP's NLP composed of its pieces (planner.remp_nlp) is the NLP it was before: the same
expressions, rows, bounds and solutions, to the last bit.

The reference values in ``data/remp_reference.npz`` were recorded from the implementation
before the composition (``Remp.__init__`` building the whole NLP itself), with CasADi 3.8.2
(constraints.txt) on x86_64 Linux: for robots A, B and C, each NLP's (base, and C's body)
SHA-256 of its serialised function (x, p) -> (f, g), its row bounds (bound and with the
path rows lifted), its variable bounds and f, g at a random point; four solves of A (cold,
from ``init``, warm) and two of C (the base NLP, then its body NLP from there). Ipopt's
iterates depend on the order of the rows and of the operations, so a composition that
reorders or rebuilds any of them fails here. A CasADi upgrade changes the serialisation
(and may change the solves): record the values again, on the code before a change of
the NLP, with ``PYTHONPATH=. python tests/planner/test_remp_nlp.py record``.
"""

from __future__ import annotations

import hashlib
import sys
from functools import cache
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np
import pytest

from planner.config import Config
from planner.remp import Remp, RempResult, build_remp
from planner.robot import load_robot

REFERENCE = Path(__file__).parent / "data" / "remp_reference.npz"
CFG = Config()


@cache
def _remp(name: str) -> Remp:
    return build_remp(load_robot(name), CFG.remp)


@cache
def _reference() -> dict[str, np.ndarray]:
    with np.load(REFERENCE) as data:
        return {k: data[k] for k in data.files}


def _sha256(nlp: dict[str, Any]) -> str:
    function = ca.Function("nlp", [nlp["x"], nlp["p"]], [nlp["f"], nlp["g"]])
    return hashlib.sha256(function.serialize().encode()).hexdigest()


def _nlp_values(name: str) -> dict[str, np.ndarray]:
    """The NLPs' bounds, hashes and values at a seeded random point."""
    remp = _remp(name)
    robot = remp.robot
    rng = np.random.default_rng(23)
    lo, hi = robot.limit_arrays()
    lo, hi = np.where(np.isfinite(lo), lo, -np.pi), np.where(np.isfinite(hi), hi, np.pi)
    n = remp.params.n_waypoints - 1
    x = rng.uniform(np.tile(lo, n), np.tile(hi, n))
    start = rng.uniform(lo, hi)
    target = robot.ee_np(start[None])[0] + 0.01
    p = np.concatenate([start, target, rng.uniform(0, 1, np.prod(remp.belief_shape))])
    out = {f"{name}-lbx": remp._lbx, f"{name}-ubx": remp._ubx, f"{name}-point": np.r_[x, p]}
    for kind, nlp in remp._nlps.items():
        out[f"{name}-{kind}-bounds"] = np.stack(remp._bounds[kind])
        out[f"{name}-{kind}-sha256"] = np.array(_sha256(nlp))
        f, g = ca.Function("fg", [nlp["x"], nlp["p"]], [nlp["f"], nlp["g"]])(x, p)
        out[f"{name}-{kind}-f"] = np.asarray(f).ravel()
        out[f"{name}-{kind}-g"] = np.asarray(g).ravel()
    return out


def _solves_a(ref: dict[str, np.ndarray]) -> dict[str, RempResult]:
    """A from its neutral configuration: two static solves (cold), one under a belief
    from the second's solution (``init``), one warm-started from it under another."""
    remp = _remp("A")
    start, b0 = ref["A-solve-start"], np.full(remp.belief_shape, 0.5)
    t1, t2 = ref["A-solve-target1"], ref["A-solve-target2"]
    first = remp.solve(start, t1, b0, goals=[ref["A-solve-goal1"]])
    static = remp.solve(start, t2, b0, goals=[ref["A-solve-goal2"]])
    expressive = remp.solve(start, t2, ref["A-solve-belief"], init=static.q)
    warm = remp.solve(start, t2, ref["A-solve-belief2"], warm_start=expressive)
    return {"first": first, "static": static, "expressive": expressive, "warm": warm}


def _solves_c(ref: dict[str, np.ndarray]) -> dict[str, RempResult]:
    """C's static solve, then its body NLP from that solution (as a solve whose solution
    fails the dense check does)."""
    remp = _remp("C")
    start, target = ref["C-solve-start"], ref["C-solve-target"]
    b0 = np.full(remp.belief_shape, 0.5)
    static = remp.solve(start, target, b0, goals=list(ref["C-solve-goals"]), check=False)
    p = np.concatenate([start, target, b0.ravel(order="F")])
    body = remp._run("body", p, static._x, start, target, False, mode="near")
    return {"static": static, "body": body}


def _solve_values(robot: str, results: dict[str, RempResult]) -> dict[str, np.ndarray]:
    out = {}
    for key, res in results.items():
        out[f"{robot}-solve-{key}-q"] = res.q
        out[f"{robot}-solve-{key}-objective"] = np.array(res.objective)
        out[f"{robot}-solve-{key}-iterations"] = np.array(res.iterations)
    return out


def _assert_equal(got: dict[str, np.ndarray], ref: dict[str, np.ndarray]) -> None:
    for key, value in got.items():
        assert key in ref, key
        assert value.shape == ref[key].shape, key
        assert np.array_equal(value, ref[key]), key


def test_reference_was_recorded_with_this_casadi():
    assert str(_reference()["casadi"]) == ca.__version__, (
        "the reference values are CasADi's: record them again (this module's docstring)"
    )


@pytest.mark.parametrize("name", ["A", "B", "C"])
def test_composed_nlp_is_the_recorded_one(name):
    ref = _reference()
    got = _nlp_values(name)
    kinds = {k.split("-")[1] for k in ref if k.startswith(f"{name}-") and k.endswith("-bounds")}
    assert set(_remp(name)._nlps) == kinds
    _assert_equal(got, ref)


def test_solves_of_a_are_the_recorded_ones():
    ref = _reference()
    results = _solves_a(ref)
    assert all(r.success and r._nlp == "base" for r in results.values())
    _assert_equal(_solve_values("A", results), ref)


def test_solves_of_c_with_and_without_the_body_rows_are_the_recorded_ones():
    ref = _reference()
    results = _solves_c(ref)
    assert results["static"]._nlp == "base" and results["body"]._nlp == "body"
    assert all(r.success for r in results.values())
    _assert_equal(_solve_values("C", results), ref)


def _record(path: Path) -> None:
    """Record the reference values from the code on the path into ``path``."""
    from planner import belief as bm

    ref = {"casadi": np.array(ca.__version__)}
    for name in ("A", "B", "C"):
        ref.update(_nlp_values(name))
    remp = _remp("A")
    robot, b0 = remp.robot, np.full(remp.belief_shape, 0.5)
    start = robot.neutral_q.copy()
    goal1, goal2 = start + np.array([0.9, -0.6]), start + np.array([-0.7, 0.8])
    t1, t2 = robot.ee_np(goal1[None])[0], robot.ee_np(goal2[None])[0]
    first = remp.solve(start, t1, b0, goals=[goal1])
    points, scale = remp.belief_points, robot.workspace_scale
    belief = bm.belief_after(CFG.belief, points, [first.ee], scale).reshape(remp.belief_shape)
    static = remp.solve(start, t2, b0, goals=[goal2])
    expressive = remp.solve(start, t2, belief, init=static.q)
    belief2 = bm.belief_after(CFG.belief, points, [first.ee, expressive.ee], scale)
    ref.update(
        {
            "A-solve-start": start,
            "A-solve-goal1": goal1,
            "A-solve-goal2": goal2,
            "A-solve-target1": t1,
            "A-solve-target2": t2,
            "A-solve-belief": belief,
            "A-solve-belief2": belief2.reshape(remp.belief_shape),
        }
    )
    ref.update(_solve_values("A", _solves_a(ref)))
    remp = _remp("C")
    start = remp.robot.neutral_q.copy()
    ws = remp.robot.workspace
    target = np.array([np.mean(ws["x"]) + 0.05, np.mean(ws["y"]) - 0.05])
    goals = np.array(remp.goal_configurations(start, target))
    ref.update({"C-solve-start": start, "C-solve-target": target, "C-solve-goals": goals})
    ref.update(_solve_values("C", _solves_c(ref)))
    np.savez_compressed(path, **ref)


if __name__ == "__main__" and sys.argv[1:2] == ["record"]:
    _record(Path(sys.argv[2]) if len(sys.argv) > 2 else REFERENCE)
