"""REMP over compiled NLP functions (planner.compiled): the same solves as CasADi's own
evaluation, to the last bit; the cache found again; a library that computes anything else
refused."""

from __future__ import annotations

import dataclasses
import logging
import shutil
from pathlib import Path

import numpy as np
import pytest

from planner import compiled
from planner.config import load_config
from planner.remp import Remp, RempParams, build_remp
from planner.robot import load_robot
from tests.support.requirements import unavailable


@pytest.fixture(autouse=True)
def _compiler() -> None:
    if compiled.compiler() is None:
        unavailable("no C compiler (cc): scripts/test-deps.sh installs gcc")


@pytest.fixture(scope="module")
def cache(planner_cache_dir: Path) -> Path:
    return planner_cache_dir


def _solves(remp: Remp) -> list[tuple[np.ndarray, int, float, str]]:
    """A static solve, a belief-cost solve from it (near start) and a warm re-solve."""
    robot = remp.robot  # a 2-link arm
    start = np.array([0.3, 0.9])
    target = np.array(robot.ee_np(np.array([[1.1, 0.6]]))[0])
    b0 = np.full(remp.belief_shape, 0.5)
    static = remp.solve(start, target, b0)
    xs, ys = np.meshgrid(remp.belief_xs, remp.belief_ys, indexing="ij")
    belief = 0.5 + 0.4 * np.tanh(3.0 * (xs - ys))
    near = remp.solve(start, target, belief, init=static.q)
    moved = target + np.array([0.005, 0.0])
    warm = remp.solve(start, moved, belief, warm_start=near)
    return [(r.q, r.iterations, r.objective, r.status) for r in (static, near, warm)]


def test_a_compiled_solve_is_the_interpreted_solve_to_the_bit(cache: Path) -> None:
    params = load_config().for_robot("A").remp
    interpreted = build_remp(load_robot("A"), params)
    fast = build_remp(load_robot("A"), params)
    assert fast.compiled == ()
    spent = fast.compile(cache)
    assert fast.compiled == ("base",)
    assert set(spent) == {"base"}
    assert fast.library(cache).exists()
    for (q1, it1, f1, s1), (q2, it2, f2, s2) in zip(
        _solves(interpreted), _solves(fast), strict=True
    ):
        assert s1 == s2 and it1 == it2 and it1 > 0
        assert f1 == f2  # the same floating-point operations in the same order
        np.testing.assert_array_equal(q1, q2)

    # Found in the cache by a planner built later: loaded, not compiled again.
    again = build_remp(load_robot("A"), params)
    assert again.load_compiled(cache) == ["base"]
    assert again.compiled == ("base",)
    assert again.compile(cache) == {}  # nothing left to do
    other = build_remp(load_robot("A"), params)
    assert other.compile(cache) == {"base": 0.0}  # the cached library, no compiler run


def test_a_library_that_computes_another_nlp_is_refused(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    # Two small NLPs of the same shape that differ in one weight of the objective.
    params = dataclasses.replace(load_config().for_robot("A").remp, n_waypoints=4)
    mine = build_remp(load_robot("A"), params)
    theirs = build_remp(load_robot("A"), dataclasses.replace(params, alpha=2.0))
    assert compiled.key(mine._nlps["base"]) != compiled.key(theirs._nlps["base"])
    theirs.compile(tmp_path / "theirs")
    wrong = theirs.library(tmp_path / "theirs")
    # ... put where mine's library would be: the check at load time finds out.
    target = mine.library(tmp_path / "mine")
    target.parent.mkdir(parents=True)
    shutil.copy(wrong, target)
    shutil.copy(wrong.with_suffix(".sha256"), target.with_suffix(".sha256"))  # intact file
    assert compiled.intact(target)
    with pytest.raises(compiled.CompileError, match="nlp_f differs"):
        compiled.verify(target, mine._interpreted("base", "cold"))
    with caplog.at_level(logging.WARNING, logger="planner.remp"):
        assert mine.load_compiled(tmp_path / "mine") == []
    assert mine.compiled == ()
    assert "not using" in caplog.text and "differs" in caplog.text

    # A damaged file under the right name (a copy cut short, which dlopen would map past its
    # end: a bus error), in a cache of its own: refused by its checksum before any loading.
    damaged = mine.library(tmp_path / "damaged")
    damaged.parent.mkdir(parents=True)
    damaged.write_bytes(wrong.read_bytes()[:4096])
    shutil.copy(wrong.with_suffix(".sha256"), damaged.with_suffix(".sha256"))
    assert not compiled.intact(damaged)
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="planner.remp"):
        assert mine.load_compiled(tmp_path / "damaged") == []
    assert mine.compiled == () and "damaged" in caplog.text
    # ... and compiled again over it, into a new file.
    assert mine.compile(tmp_path / "damaged")["base"] > 0
    assert compiled.intact(damaged) and mine.compiled == ("base",)


def test_no_compiler_is_a_clear_error(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    params = dataclasses.replace(load_config().for_robot("A").remp, n_waypoints=4)
    remp = build_remp(load_robot("A"), params)
    monkeypatch.setenv("CC", "no-such-compiler")
    with pytest.raises(compiled.CompileError, match="no C compiler"):
        remp.compile(tmp_path)
    assert remp.compiled == ()
    assert not (tmp_path / "nlp").exists()  # nothing written


def test_the_compile_command(
    cache: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    from planner.cli import main

    assert main(["compile", "--robots", "A,Z"]) == 2
    assert "unknown robot(s) ['Z']" in capsys.readouterr().err
    # Into the cache the planners read (CALIB_CACHE_DIR): A's library, compiled by the
    # first test of this file or now.
    assert main(["compile", "--robots", "A"]) == 0
    out = capsys.readouterr().out
    path = build_remp(load_robot("A"), _params("A")).library(cache)
    assert path.exists() and str(path) in out
    assert "compiled already" in out or "compiled in" in out
    monkeypatch.setenv("CC", "no-such-compiler")
    assert main(["compile", "--robots", "B"]) == 1
    assert "no C compiler" in capsys.readouterr().err


def _params(robot: str) -> RempParams:
    return load_config().for_robot(robot).remp
