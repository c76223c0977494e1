"""The analysis figures: the legend outside the data and clear of every significance
bracket, the size they are drawn at, both formats."""

from __future__ import annotations

import re
import struct
from typing import Any

import numpy as np
import pytest

from app.services.analysis import figures
from app.services.analysis.analysis import CONDITIONS, LIKERT_ITEMS, ROBOTS, analyse
from tests.support.observations import observation_rows


def significant(n_per_condition: int = 40, seed: int = 11) -> list[dict[str, Any]]:
    """Every measure differs between every pair of conditions on every robot (brackets over
    every group), and robot A's rewards are the highest (brackets in the upper left, where
    the legend used to be)."""
    rng = np.random.default_rng(seed)
    level = {"belief": 2, "static": 0, "traversal": 1}
    rows = []
    for c in CONDITIONS:
        for k in range(n_per_condition):
            for robot in ROBOTS:
                bonus = 0.5 if robot == "A" else 0.0
                row: dict[str, Any] = {
                    "participant_id": f"{c}-{k}",
                    "robot": robot,
                    "condition": c,
                    "iou": float(np.clip(rng.normal(0.3 + 0.25 * level[c], 0.08), 0, 1)),
                    "reward": float(rng.normal(-1.5 + 1.4 * level[c] + bonus, 0.5)),
                }
                for item in LIKERT_ITEMS:
                    row[item] = int(np.clip(round(rng.normal(2.5 + 1.8 * level[c], 0.7)), 1, 7))
                rows.append(row)
    return rows


@pytest.mark.parametrize("unit", ["pooled", "participant"])
@pytest.mark.parametrize("name", figures.FIGURES)
def test_the_legend_covers_no_bracket_and_sits_outside_the_axes(name: str, unit: str) -> None:
    result = analyse(significant(), unit=unit)  # type: ignore[arg-type]
    fig = figures.build(result, name)
    fig.draw_without_rendering()
    renderer = fig.canvas.get_renderer()  # type: ignore[attr-defined]
    (legend,) = fig.legends
    box = legend.get_window_extent(renderer)
    (ax,) = fig.axes
    brackets = [a for a in (*ax.lines, *ax.texts) if a.get_gid() == figures.BRACKET_GID]
    # Three pairs over each of the groups (3 robots, +1 per participant; 4 Likert items).
    groups = len(ax.get_xticks())
    assert len(brackets) == 2 * 3 * groups, "the data were built to have significant pairs"
    for artist in brackets:
        extent = artist.get_window_extent(renderer)
        assert not box.overlaps(extent), (name, artist)
        # Every bracket and star is inside the axes, not clipped by the figure's top.
        assert ax.bbox.y0 <= extent.y0 and extent.y1 <= ax.bbox.y1 + 1, (name, artist)
    # Below the axes and their tick labels, inside the figure.
    assert box.y1 <= ax.get_tightbbox(renderer).y0 + 1
    assert not box.overlaps(ax.bbox)
    assert box.y0 >= 0 and box.x0 >= 0 and box.x1 <= fig.bbox.x1
    assert [t.get_text() for t in legend.get_texts()] == ["belief", "static", "traversal"]


def png_size(data: bytes) -> tuple[int, int]:
    assert data.startswith(b"\x89PNG\r\n\x1a\n")
    width, height = struct.unpack(">II", data[16:24])
    return width, height


@pytest.mark.parametrize("name", figures.FIGURES)
def test_figures_are_large_enough_to_read_at_the_dashboards_width(name: str) -> None:
    result = analyse(significant())
    assert figures.FIGURE_SIZE == (8.0, 5.0)
    assert png_size(figures.render(result, name, "png")) == (1200, 750)
    svg = figures.render(result, name, "svg").decode()
    assert re.search(r'<svg[^>]*width="576pt"[^>]*height="360pt"', svg)
    fig = figures.build(result, name)
    (ax,) = fig.axes
    assert ax.title.get_fontsize() >= 14
    assert min(t.get_fontsize() for t in ax.get_xticklabels()) >= 12
    assert min(t.get_fontsize() for t in fig.legends[0].get_texts()) >= 12


def test_the_per_participant_figures_add_the_all_robot_group() -> None:
    rows = significant()
    pooled = figures.build(analyse(rows), "iou")
    per_person = figures.build(analyse(rows, unit="participant"), "iou")
    assert [t.get_text() for t in pooled.axes[0].get_xticklabels()] == [
        "Robot A",
        "Robot B",
        "Robot C",
    ]
    labels = [t.get_text() for t in per_person.axes[0].get_xticklabels()]
    assert labels[:3] == ["Robot A", "Robot B", "Robot C"] and labels[3].startswith("All robots")
    assert "participants" in per_person.axes[0].get_xlabel()
    assert "participant-robot pairs" in pooled.axes[0].get_xlabel()


def _reward_rows(reward: Any, n: int = 12, seed: int = 3) -> list[dict[str, Any]]:
    return observation_rows(
        CONDITIONS, n, iou=lambda rng, c: 0.5, reward=reward, likert=lambda rng, c: 4, seed=seed
    )


@pytest.mark.parametrize("unit", ["pooled", "participant"])
@pytest.mark.parametrize(
    "case",
    [
        lambda rng, c: 0.0,  # no game over yet: every reward 0
        lambda rng, c: -2.0,  # every game lost its rounds
        lambda rng, c: rng.choice([0.0, 3.0, 4.5]) + (1.5 if c == "belief" else 0.0),
        lambda rng, c: rng.normal(2.0, 2.5),
    ],
)
def test_the_reward_axis_has_a_readable_scale_and_holds_every_whisker(unit: str, case) -> None:
    from matplotlib.collections import LineCollection

    fig = figures.build(analyse(_reward_rows(case), unit=unit), "reward")  # type: ignore[arg-type]
    fig.draw_without_rendering()
    (ax,) = fig.axes
    low, high = ax.get_ylim()
    assert high - low >= figures.MIN_SPAN
    assert ax.yaxis.get_offset_text().get_text() == ""  # no "1e-11" above the axis
    whiskers = [
        seg for c in ax.collections if isinstance(c, LineCollection) for seg in c.get_segments()
    ]
    assert whiskers
    for seg in whiskers:
        assert low - 1e-9 <= seg[:, 1].min() and seg[:, 1].max() <= high + 1e-9
