"""The paper's user-study figures (means and standard errors, * for significant pairs) drawn
with matplotlib from the analysis JSON, as PNG or SVG bytes: a bar per condition the
analysis compared (the study's own: the paper's three, or four with adaptive).

Sized to be read at the dashboard's width (8 x 5 in, 12 pt text); the legend sits below
the axes, outside the data, so it never covers a bar or a significance bracket."""

from __future__ import annotations

import io
import threading
from collections.abc import Mapping, Sequence
from itertools import combinations
from typing import TYPE_CHECKING, Any

from app.services.analysis.analysis import CONDITIONS, LIKERT_ITEMS

if TYPE_CHECKING:
    from matplotlib.figure import Figure

FIGURES = ("iou", "reward", "likert")
FORMATS = ("png", "svg")
COLORS = {"belief": "#1b6ca8", "static": "#e07b39", "traversal": "#6a9f58", "adaptive": "#8e5ba8"}
OTHER_COLOR = "#7f7f7f"  # a condition outside the vocabulary (never in a study's config)
TITLES = {
    "iou": "Reachability estimation (IoU)",
    "reward": "Collaboration reward",
    "likert": "Likert ratings (1 = strongly disagree, 7 = strongly agree)",
}
Y_LABELS = {"iou": "IoU", "reward": "reward", "likert": "rating"}
FIGURE_SIZE = (8.0, 5.0)  # inches
PNG_DPI = 150  # 1200 x 750 px
FONT = {"title": 14, "label": 12, "tick": 12, "legend": 12, "note": 10, "star": 15}
BAR_WIDTH = 0.26  # the paper's three bars; more share GROUP_WIDTH between them
GROUP_WIDTH = 0.8  # at most, of the 1.0 between two groups' centres: a gap stays between them
ALL = "all"  # the all-robot group of the per-participant IoU and reward figures
BRACKET_GID = "significance-bracket"
_lock = threading.Lock()  # matplotlib's font and text caches are shared


def _cell(summary: Mapping[str, Any], measure: str) -> Mapping[str, Any]:
    if measure in LIKERT_ITEMS:
        return summary["likert"][measure]
    return summary[measure]


def _significant_pairs(
    tests: Mapping[str, Any], measure: str, conditions: Sequence[str]
) -> list[tuple[str, str]]:
    pairs = tests.get(measure, {}).get("pairwise", {})
    return [
        (a, b)
        for a, b in combinations(conditions, 2)
        if (p := pairs.get(f"{a}_vs_{b}", {}).get("p_holm")) is not None and p < 0.05
    ]


def bar_layout(conditions: Sequence[str]) -> tuple[float, dict[str, float]]:
    """The bars' width and each condition's offset from its group's centre: side by side,
    centred, within GROUP_WIDTH (the paper's three: BAR_WIDTH, at -1, 0, +1 widths)."""
    n = len(conditions)
    width = min(BAR_WIDTH, GROUP_WIDTH / max(n, 1))
    return width, {c: (k - (n - 1) / 2) * width for k, c in enumerate(conditions)}


def _groups(
    analysis: Mapping[str, Any], name: str
) -> list[tuple[str, str, Mapping[str, Any], Mapping[str, Any]]]:
    """(key, tick label, summaries by condition, tests) of each group of bars."""
    if name == "likert":
        return [(item, item, analysis["by_condition"], analysis["tests"]) for item in LIKERT_ITEMS]
    robots = sorted(analysis["by_robot_condition"])
    groups = [
        (
            robot,
            f"Robot {robot}",
            analysis["by_robot_condition"][robot],
            analysis["tests_by_robot"].get(robot, {}),
        )
        for robot in robots
    ]
    if analysis.get("unit") == "participant":
        groups.append(
            (ALL, "All robots\n(participant means)", analysis["by_condition"], analysis["tests"])
        )
    return groups


def _note(analysis: Mapping[str, Any]) -> str:
    what = (
        "participants (each the mean over robots)"
        if analysis.get("unit") == "participant"
        else "participant-robot pairs"
    )
    return f"Means and standard errors over {what}; * Holm-adjusted p < .05"


def build(analysis: Mapping[str, Any], name: str) -> Figure:
    """Figure ``name`` (iou, reward, likert) of the analysis, laid out and ready to save."""
    if name not in FIGURES:
        raise KeyError(name)
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    groups = _groups(analysis, name)
    conditions = list(analysis.get("conditions") or CONDITIONS)
    width, offset = bar_layout(conditions)
    fig = Figure(figsize=FIGURE_SIZE, layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    tops = [0.0] * len(groups)
    bottom = 0.0
    for condition in conditions:
        means, errors = [], []
        for i, (key, _label, summaries, _tests) in enumerate(groups):
            measure = key if name == "likert" else name
            cell = _cell(summaries[condition], measure)
            mean = cell["mean"] if cell["mean"] is not None else 0.0
            error = cell["se"] if cell["se"] is not None else 0.0
            means.append(mean)
            errors.append(error)
            tops[i] = max(tops[i], mean + error)
            bottom = min(bottom, mean - error)
        xs = [i + offset[condition] for i in range(len(groups))]
        ax.bar(
            xs,
            means,
            width,
            yerr=errors,
            capsize=4,
            label=condition,
            color=COLORS.get(condition, OTHER_COLOR),
            error_kw={"lw": 1.2},
        )
    floor = 1.0 if name == "likert" else min(0.0, bottom)
    ceiling = {"likert": 7.0, "iou": 1.0}.get(name, max(tops + [0.0]))
    # The reward has no natural scale: at least one unit of it, so that all-zero rewards
    # (a pilot whose games are not over) draw an axis from 0 to 1, not one of 1e-11.
    ceiling = max(ceiling, floor + MIN_SPAN)
    step = 0.09 * (ceiling - floor)
    # Room above the highest whisker when the scale has no natural top (the reward).
    highest = ceiling if name in ("likert", "iou") else ceiling + 0.5 * step
    # A bracket with a star over each significant (Holm-adjusted) pair of each group.
    levels = 0
    for i, (key, _label, _summaries, tests) in enumerate(groups):
        measure = key if name == "likert" else name
        significant = _significant_pairs(tests, measure, conditions)
        levels = max(levels, len(significant))
        for level, (a, b) in enumerate(significant):
            xa = i + offset[a]
            xb = i + offset[b]
            y = max(tops[i], floor) + step * (1.2 * level + 0.6)
            ax.plot(
                [xa, xa, xb, xb],
                [y - 0.3 * step, y, y, y - 0.3 * step],
                color="black",
                lw=1.0,
                gid=BRACKET_GID,
            )
            ax.text(
                (xa + xb) / 2,
                y - 0.1 * step,
                "*",
                ha="center",
                va="bottom",
                fontsize=FONT["star"],
                gid=BRACKET_GID,
            )
            highest = max(highest, y + 0.8 * step)
    ax.set_ylim(floor if name == "likert" else floor - (0.5 * step if floor < 0 else 0), highest)
    ax.set_xticks(range(len(groups)))
    ax.set_xticklabels([label for _key, label, _s, _t in groups])
    ax.tick_params(labelsize=FONT["tick"])
    ax.set_ylabel(Y_LABELS[name], fontsize=FONT["label"])
    ax.set_xlabel(_note(analysis), fontsize=FONT["note"], color="#555")
    ax.set_title(TITLES[name], fontsize=FONT["title"])
    ax.axhline(0, color="black", lw=0.6)
    ax.spines[["top", "right"]].set_visible(False)
    # Below the axes, outside the data area: it never covers a bar or a bracket.
    fig.legend(
        loc="outside lower center", ncol=len(conditions), frameon=False, fontsize=FONT["legend"]
    )
    if levels > PAPER_LEVELS:
        _raise_top_over_stars(fig, ax)
    return fig


MIN_SPAN = 1.0  # the reward axis's smallest span, in reward units

# The bracket levels the headroom above (0.8 step over the last one) holds a star in: the
# paper's three pairs (tests/app/test_figures.py). More levels stretch the axis, and a
# star's height, fixed in points, takes a larger share of it.
PAPER_LEVELS = 3


def _raise_top_over_stars(fig: Figure, ax: Any) -> None:
    """Raise the top of the y axis until every star is inside the axes, as laid out."""
    stars = [t for t in ax.texts if t.get_gid() == BRACKET_GID]
    for _ in range(4):
        fig.draw_without_rendering()
        over = max(t.get_window_extent().y1 for t in stars) - ax.bbox.y1
        if over <= 0:
            return
        low, high = ax.get_ylim()
        ax.set_ylim(low, high + (over + 2.0) / ax.bbox.height * (high - low))


def render(analysis: Mapping[str, Any], name: str, fmt: str) -> bytes:
    """Figure ``name`` (iou, reward, likert) as ``fmt`` (png, svg)."""
    if name not in FIGURES or fmt not in FORMATS:
        raise KeyError(f"{name}.{fmt}")
    with _lock:
        fig = build(analysis, name)
        buffer = io.BytesIO()
        fig.savefig(buffer, format=fmt, dpi=PNG_DPI)
    return buffer.getvalue()
