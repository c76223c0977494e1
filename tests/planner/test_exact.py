"""Algorithm 3 against greedy on a tiny S x G."""

from __future__ import annotations

import pytest
from helpers import small_config

from planner.bundle import build_planner
from planner.exact import compare, reduced
from planner.robot import load_robot
from planner.taskplan import remp_t


# -- Algorithm 3 against greedy ------------------------------------------------------------
def test_algorithm_3_finds_an_objective_at_least_as_good_as_greedy():
    cfg = reduced(small_config(), n_starts=1, n_targets=3)
    out = compare("A", cfg, max_demos=2)
    assert out["n_pairs"] == 3 and out["tree_nodes"] == 3 + 6
    for g, e in zip(out["greedy"], out["exact"], strict=True):
        assert e["sigma"] <= g["sigma"] + 1e-9
        assert 0.0 <= e["iou"] <= 1.0
    # T = 1: both take the single best pair
    assert out["exact"][0]["sigma"] == pytest.approx(out["greedy"][0]["sigma"])
    # the exact sequence's sigma is what REMP-T gives on its pairs
    p = build_planner(load_robot("A"), cfg.for_robot("A"))
    pairs = [tuple(x) for x in out["exact"][1]["pairs"]]
    demos = remp_t(p, pairs, "belief")
    assert p.sigma([d.path for d in demos]) == pytest.approx(out["exact"][1]["sigma"], rel=1e-6)


def test_the_search_says_each_stage_as_it_ends_and_finds_the_same(capsys):
    cfg = reduced(small_config(), n_starts=1, n_targets=3)
    told = compare("A", cfg, max_demos=2, quiet=False)
    lines = capsys.readouterr().err.splitlines()
    assert any("A: greedy, " in line and " solves" in line for line in lines), lines
    for t in (1, 2):
        assert any(f"A: Algorithm 3, T = {t}, sigma" in line for line in lines), lines
    quiet = compare("A", cfg, max_demos=2)
    assert [e["pairs"] for e in told["exact"]] == [e["pairs"] for e in quiet["exact"]]
    assert capsys.readouterr().err == ""
