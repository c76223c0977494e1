"""The analysis against SciPy on seeded data, hand-computed Holm, and the undefined cases."""

from __future__ import annotations

import json
from typing import Any

import numpy as np
import pytest
from scipy import stats

from app.services.analysis.analysis import (
    CONDITIONS,
    LIKERT_ITEMS,
    MEASURES,
    ROBOTS,
    analyse,
    format_p,
    holm,
)


def synthetic(n_per_condition: int = 20, seed: int = 7) -> list[dict[str, Any]]:
    """Observations where belief is better than static and traversal by construction."""
    rng = np.random.default_rng(seed)
    shift = {"belief": 0.25, "static": 0.0, "traversal": 0.1}
    rows = []
    pid = 0
    for condition in CONDITIONS:
        for _ in range(n_per_condition):
            pid += 1
            for robot in ROBOTS:
                iou = float(np.clip(rng.normal(0.5 + shift[condition], 0.15), 0, 1))
                row = {
                    "participant_id": f"p{pid}",
                    "robot": robot,
                    "condition": condition,
                    "iou": iou,
                    "reward": float(
                        rng.choice([2.0, 0.0, -2.0], p=[iou, (1 - iou) * 0.8, (1 - iou) * 0.2])
                    ),
                }
                for item in LIKERT_ITEMS:
                    row[item] = int(np.clip(round(rng.normal(4 + 4 * shift[condition], 1.3)), 1, 7))
                rows.append(row)
    return rows


def strict_json(value: Any) -> str:
    return json.dumps(value, allow_nan=False)


def column(rows: list[dict[str, Any]], measure: str, condition: str, robot: str | None = None):
    return np.array(
        [
            r[measure]
            for r in rows
            if r["condition"] == condition
            and (robot is None or r["robot"] == robot)
            and r[measure] is not None
        ],
        dtype=float,
    )


def test_matches_scipy_on_seeded_data() -> None:
    rows = synthetic()
    demographics = [{"age": 20 + i % 30, "gender": ["female", "male"][i % 2]} for i in range(60)]
    result = analyse(rows, demographics)
    strict_json(result)
    assert result["n_participants"] == 60
    assert result["n_observations"] == 180

    for measure in MEASURES:
        groups = [column(rows, measure, c) for c in CONDITIONS]
        h, p = stats.kruskal(*groups)
        kw = result["tests"][measure]["kruskal"]
        assert kw["H"] == pytest.approx(h, rel=1e-12)
        assert kw["p"] == pytest.approx(p, rel=1e-9)
        assert kw["df"] == 2
        assert kw["epsilon_squared"] == pytest.approx(h / (180 - 1))
        assert kw["apa"].startswith("A Kruskal-Wallis H test showed")
        raw = []
        for a, b in [("belief", "static"), ("belief", "traversal"), ("static", "traversal")]:
            x, y = column(rows, measure, a), column(rows, measure, b)
            u, pu = stats.mannwhitneyu(x, y, alternative="two-sided")
            pair = result["tests"][measure]["pairwise"][f"{a}_vs_{b}"]
            assert pair["U"] == pytest.approx(u)
            assert pair["p"] == pytest.approx(pu, rel=1e-9)
            assert pair["rank_biserial"] == pytest.approx(2 * u / (x.size * y.size) - 1)
            raw.append(pu)
        # Holm by hand: sort, multiply by 3, 2, 1, keep monotone, cap at 1.
        order = np.argsort(raw)
        expected = [0.0] * 3
        running = 0.0
        for rank, index in enumerate(order):
            running = max(running, min(1.0, (3 - rank) * raw[index]))
            expected[index] = running
        got = [
            result["tests"][measure]["pairwise"][k]["p_holm"]
            for k in ("belief_vs_static", "belief_vs_traversal", "static_vs_traversal")
        ]
        assert got == pytest.approx(expected)

        for robot in ROBOTS:
            groups = [column(rows, measure, c, robot) for c in CONDITIONS]
            h, p = stats.kruskal(*groups)
            assert result["tests_by_robot"][robot][measure]["kruskal"]["H"] == pytest.approx(h)

    for key, (a, b) in {
        "iou_reward": ("iou", "reward"),
        "reachability_iou": ("reachability", "iou"),
        "reliability_reward": ("reliability", "reward"),
    }.items():
        r, p = stats.pearsonr([o[a] for o in rows], [o[b] for o in rows])
        got = result["correlations"][key]
        assert got["r"] == pytest.approx(r)
        assert got["p"] == pytest.approx(p, rel=1e-9)
        assert got["n"] == 180

    belief_iou = column(rows, "iou", "belief")
    summary = result["by_condition"]["belief"]["iou"]
    assert summary["mean"] == pytest.approx(belief_iou.mean())
    assert summary["se"] == pytest.approx(belief_iou.std(ddof=1) / np.sqrt(belief_iou.size))
    assert summary["n"] == 60
    cell = result["by_robot_condition"]["B"]["static"]["likert"]["trust"]
    trust = column(rows, "trust", "static", "B")
    assert cell["mean"] == pytest.approx(trust.mean())
    assert cell["n"] == 20
    # The construction makes belief's IoU clearly higher.
    assert result["tests"]["iou"]["kruskal"]["p"] < 0.001

    assert result["demographics"]["gender"] == {"female": 30, "male": 30}
    assert result["demographics"]["age"] == {"median": 34.5, "min": 20.0, "max": 49.0, "n": 60}


def test_holm_by_hand() -> None:
    assert holm([0.01, 0.04, 0.03]) == pytest.approx([0.03, 0.06, 0.06])
    assert holm([0.5, 0.9, 0.001]) == pytest.approx([1.0, 1.0, 0.003])
    assert holm([None, 0.02, 0.04]) == [None, pytest.approx(0.04), pytest.approx(0.04)]
    assert holm([None, None, None]) == [None, None, None]


def test_empty_data_is_all_nulls_with_notes() -> None:
    result = analyse([], [])
    strict_json(result)
    assert result["n_participants"] == 0
    kw = result["tests"]["iou"]["kruskal"]
    assert kw["H"] is None and kw["p"] is None and "note" in kw
    assert result["by_condition"]["belief"]["iou"] == {
        "mean": None,
        "se": None,
        "n": 0,
        "sd": None,
        "median": None,
        "note": "no observations",
    }
    assert result["correlations"]["iou_reward"]["r"] is None
    assert "n < 2" in result["correlations"]["iou_reward"]["note"]
    assert result["demographics"]["age"]["median"] is None


def test_undefined_statistics_are_null_never_nan() -> None:
    # Constant reward everywhere, one empty condition for the ratings, a single observation.
    rows = [
        {
            "participant_id": f"p{i}",
            "robot": "A",
            "condition": c,
            "iou": 0.1 * i,
            "reward": 2.0,
            **{item: (None if c == "traversal" else 4) for item in LIKERT_ITEMS},
        }
        for i, c in enumerate(["belief", "belief", "static", "static", "traversal", "traversal"])
    ]
    result = analyse(rows)
    strict_json(result)
    reward = result["tests"]["reward"]
    assert reward["kruskal"]["H"] is None and "identical" in reward["kruskal"]["note"]
    assert reward["pairwise"]["belief_vs_static"]["p"] is None
    assert reward["pairwise"]["belief_vs_static"]["p_holm"] is None
    trust = result["tests"]["trust"]
    assert "traversal" in trust["kruskal"]["note"]
    assert trust["pairwise"]["belief_vs_traversal"]["U"] is None
    assert result["correlations"]["iou_reward"]["r"] is None
    assert "constant" in result["correlations"]["iou_reward"]["note"]
    assert result["tests"]["iou"]["kruskal"]["H"] is not None
    # Robot B has no data at all: its tests exist and are null.
    assert result["tests_by_robot"]["B"]["iou"]["kruskal"]["H"] is None
    one = analyse([{**rows[0], "iou": 0.5}])
    strict_json(one)
    assert one["by_condition"]["belief"]["iou"]["se"] is None
    assert "n < 2" in one["by_condition"]["belief"]["iou"]["note"]


def test_missing_and_garbage_values_are_skipped() -> None:
    rows = synthetic(5)
    rows[0]["iou"] = float("nan")
    rows[1]["reward"] = None
    rows[2]["trust"] = "n/a"
    result = analyse(rows)
    strict_json(result)
    assert result["by_condition"]["belief"]["iou"]["n"] == 14


def test_apa_formats() -> None:
    assert format_p(0.0004) == "p < .001"
    assert format_p(0.0031) == "p = .003"
    assert format_p(0.5) == "p = .500"
    result = analyse(synthetic())
    sentence = result["tests"]["iou"]["kruskal"]["apa"]
    assert "\u03c7\u00b2(2, N = 180)" in sentence
    assert "Mann-Whitney U" in result["tests"]["iou"]["pairwise"]["belief_vs_static"]["apa"]
    assert result["correlations"]["iou_reward"]["apa"].startswith("Pearson correlation")


def test_ten_thousand_participants_are_analysed() -> None:
    # How long it takes is measured by benchmarks/analysis.py, not asserted here.
    rows = synthetic(3334, seed=1)
    result = analyse(rows)
    strict_json(result)
    assert result["n_observations"] == 3 * 3334 * 3
    assert all(result["by_condition"][c]["iou"]["n"] == 3334 * 3 for c in CONDITIONS)


# -- the unit of analysis: pooled (participant x robot) or per participant ---------------------


def clustered(n_per_condition: int = 6, seed: int = 3) -> list[dict[str, Any]]:
    """Observations whose participants differ a lot and whose robots vary little around
    them: pooling a participant's three robots as three samples then overstates the evidence,
    so the two units give different tests."""
    rng = np.random.default_rng(seed)
    shift = {"belief": 0.12, "static": 0.0, "traversal": 0.05}
    rows = []
    for c in CONDITIONS:
        for k in range(n_per_condition):
            person = rng.normal(0.5 + shift[c], 0.12)
            for robot in ROBOTS:
                value = float(np.clip(person + rng.normal(0, 0.02), 0, 1))
                row: dict[str, Any] = {
                    "participant_id": f"{c}-{k}",
                    "robot": robot,
                    "condition": c,
                    "iou": value,
                    "reward": round(4 * value) - 2.0,
                }
                for i, item in enumerate(LIKERT_ITEMS):
                    row[item] = int(np.clip(round(1 + 6 * value + 0.3 * i), 1, 7))
                rows.append(row)
    return rows


def participant_means(rows: list[dict[str, Any]], measure: str, condition: str) -> np.ndarray:
    """Each participant's mean over the robots with a value, computed independently."""
    values: dict[str, list[float]] = {}
    for r in rows:
        if r["condition"] == condition and r[measure] is not None:
            values.setdefault(r["participant_id"], []).append(float(r[measure]))
    return np.array([sum(v) / len(v) for v in values.values()], dtype=float)


def holm_by_hand(p: list[float]) -> list[float]:
    """Holm over three p-values, written out: the smallest times 3, the middle times 2 (but
    not below the first), the largest times 1 (but not below the second), capped at 1."""
    order = sorted(range(3), key=lambda i: p[i])
    first = min(1.0, 3 * p[order[0]])
    second = max(first, min(1.0, 2 * p[order[1]]))
    third = max(second, min(1.0, p[order[2]]))
    out = [0.0, 0.0, 0.0]
    out[order[0]], out[order[1]], out[order[2]] = first, second, third
    return out


def test_the_two_units_differ_and_each_matches_scipy_and_holm_by_hand() -> None:
    rows = clustered()
    pooled = analyse(rows)
    per_person = analyse(rows, unit="participant")
    strict_json(per_person)
    assert pooled["unit"] == "pooled" and per_person["unit"] == "participant"
    pairs = [("belief", "static"), ("belief", "traversal"), ("static", "traversal")]
    for result, sample in (
        (pooled, lambda m, c: column(rows, m, c)),
        (per_person, lambda m, c: participant_means(rows, m, c)),
    ):
        for measure in MEASURES:
            groups = [sample(measure, c) for c in CONDITIONS]
            h, p = stats.kruskal(*groups)
            kw = result["tests"][measure]["kruskal"]
            assert kw["H"] == pytest.approx(h, rel=1e-12), measure
            assert kw["p"] == pytest.approx(p, rel=1e-9), measure
            assert kw["n"] == sum(g.size for g in groups)
            raw = []
            for a, b in pairs:
                x, y = sample(measure, a), sample(measure, b)
                u, pu = stats.mannwhitneyu(x, y, alternative="two-sided")
                pair = result["tests"][measure]["pairwise"][f"{a}_vs_{b}"]
                assert pair["U"] == pytest.approx(u) and pair["p"] == pytest.approx(pu, rel=1e-9)
                assert (pair["n1"], pair["n2"]) == (x.size, y.size)
                raw.append(float(pu))
            got = [result["tests"][measure]["pairwise"][f"{a}_vs_{b}"]["p_holm"] for a, b in pairs]
            assert got == pytest.approx(holm_by_hand(raw), rel=1e-12), measure
            means = result["by_condition"]["belief"]
            cell = means["likert"][measure] if measure in LIKERT_ITEMS else means[measure]
            assert cell["mean"] == pytest.approx(sample(measure, "belief").mean())
            assert cell["n"] == sample(measure, "belief").size
    # Built to differ: 18 samples per condition pooled, 6 per participant.
    assert pooled["tests"]["iou"]["kruskal"]["n"] == 54
    assert per_person["tests"]["iou"]["kruskal"]["n"] == 18
    assert pooled["tests"]["iou"]["kruskal"]["p"] < per_person["tests"]["iou"]["kruskal"]["p"]
    assert pooled["tests"]["iou"]["kruskal"]["H"] != pytest.approx(
        per_person["tests"]["iou"]["kruskal"]["H"]
    )
    # The correlations follow the unit too.
    r, _p = stats.pearsonr(
        np.concatenate([participant_means(rows, "iou", c) for c in CONDITIONS]),
        np.concatenate([participant_means(rows, "reward", c) for c in CONDITIONS]),
    )
    assert per_person["correlations"]["iou_reward"]["r"] == pytest.approx(r)
    assert per_person["correlations"]["iou_reward"]["n"] == 18
    # Within a robot each participant is one sample either way.
    assert per_person["tests_by_robot"] == pooled["tests_by_robot"]
    assert per_person["by_robot_condition"] == pooled["by_robot_condition"]


def test_n_says_what_it_counts() -> None:
    rows = clustered(n_per_condition=10)
    pooled = analyse(rows)
    per_person = analyse(rows, unit="participant")
    # The existing keys are unchanged for current clients.
    for result in (pooled, per_person):
        assert result["n_participants"] == 30 and result["n_observations"] == 90
    assert pooled["n"] == {
        "unit": "pooled",
        "samples": 90,
        "participants": 30,
        "observations": 90,
        "label": "n = 90 participant-robot pairs (30 participants)",
    }
    assert per_person["n"]["samples"] == 30
    assert pooled["by_condition"]["belief"]["n"] == {
        "unit": "pooled",
        "samples": 30,
        "participants": 10,
        "observations": 30,
        "label": "n = 30 participant-robot pairs (10 participants)",
    }
    assert per_person["by_condition"]["belief"]["n"] == {
        "unit": "participant",
        "samples": 10,
        "participants": 10,
        "observations": 30,
        "label": (
            "n = 10 participants (each the mean over their robots; 30 participant-robot pairs)"
        ),
    }
    assert analyse(rows[:1], unit="participant")["n"]["label"] == (
        "n = 1 participant (each the mean over their robots; 1 participant-robot pair)"
    )
    with pytest.raises(ValueError):
        analyse(rows, unit="robot")  # type: ignore[arg-type]


def test_a_participants_mean_is_over_the_robots_with_a_value() -> None:
    rows = [
        {"participant_id": "p1", "robot": r, "condition": "belief", "iou": v, "reward": None}
        for r, v in zip(ROBOTS, (0.2, None, 0.6), strict=True)
    ] + [{"participant_id": "p2", "robot": "A", "condition": "belief", "iou": None}]
    result = analyse(rows, unit="participant")
    strict_json(result)
    iou = result["by_condition"]["belief"]["iou"]
    assert iou["n"] == 1 and iou["mean"] == pytest.approx(0.4)  # p2 has no IoU at all
    assert result["by_condition"]["belief"]["reward"]["n"] == 0
    assert result["by_condition"]["belief"]["n"]["samples"] == 2
    empty = analyse([], unit="participant")
    strict_json(empty)
    assert empty["n"]["samples"] == 0 and empty["tests"]["iou"]["kruskal"]["H"] is None
