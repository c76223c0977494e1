"""The paper's user-study figures (means and standard errors, * for significant pairs) drawn
with matplotlib from the analysis JSON, as PNG or SVG bytes."""

from __future__ import annotations

import io
import threading
from collections.abc import Mapping
from typing import Any

from app.services.analysis import CONDITIONS, LIKERT_ITEMS, PAIRS

FIGURES = ("iou", "reward", "likert")
FORMATS = ("png", "svg")
COLORS = {"belief": "#1b6ca8", "static": "#e07b39", "traversal": "#6a9f58"}
TITLES = {
    "iou": "Reachability estimation (IoU)",
    "reward": "Collaboration reward",
    "likert": "Likert ratings (1 = strongly disagree, 7 = strongly agree)",
}
_lock = threading.Lock()  # pyplot's state is global


def _cell(summary: Mapping[str, Any], measure: str) -> Mapping[str, Any]:
    if measure in LIKERT_ITEMS:
        return summary["likert"][measure]
    return summary[measure]


def _significant_pairs(tests: Mapping[str, Any], measure: str) -> list[tuple[str, str]]:
    pairs = tests.get(measure, {}).get("pairwise", {})
    return [
        (a, b)
        for a, b in PAIRS
        if (p := pairs.get(f"{a}_vs_{b}", {}).get("p_holm")) is not None and p < 0.05
    ]


def render(analysis: Mapping[str, Any], name: str, fmt: str) -> bytes:
    """Figure ``name`` (iou, reward, likert) as ``fmt`` (png, svg)."""
    if name not in FIGURES or fmt not in FORMATS:
        raise KeyError(f"{name}.{fmt}")
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import pyplot as plt

    if name == "likert":
        groups = list(LIKERT_ITEMS)
        source = {item: analysis["by_condition"] for item in groups}
        tests = analysis["tests"]
    else:
        groups = sorted(analysis["by_robot_condition"])
        source = {robot: analysis["by_robot_condition"][robot] for robot in groups}
    width = 0.26
    with _lock:
        fig, ax = plt.subplots(figsize=(6.4, 3.8), dpi=120)
        try:
            top = 0.0
            for k, condition in enumerate(CONDITIONS):
                means, errors = [], []
                for group in groups:
                    measure = group if name == "likert" else name
                    cell = _cell(source[group][condition], measure)
                    means.append(cell["mean"] if cell["mean"] is not None else 0.0)
                    errors.append(cell["se"] if cell["se"] is not None else 0.0)
                xs = [i + (k - 1) * width for i in range(len(groups))]
                ax.bar(
                    xs,
                    means,
                    width,
                    yerr=errors,
                    capsize=3,
                    label=condition,
                    color=COLORS[condition],
                )
                top = max([top, *[m + e for m, e in zip(means, errors, strict=True)]])
            # Stars for the significant (Holm-adjusted) pairs of each group.
            for i, group in enumerate(groups):
                if name == "likert":
                    significant = _significant_pairs(tests, group)
                else:
                    significant = _significant_pairs(
                        analysis["tests_by_robot"].get(group, {}), name
                    )
                for level, (a, b) in enumerate(significant):
                    xa = i + (CONDITIONS.index(a) - 1) * width
                    xb = i + (CONDITIONS.index(b) - 1) * width
                    y = top * (1.06 + 0.08 * level) if top > 0 else 0.1 * (level + 1)
                    ax.plot([xa, xa, xb, xb], [y * 0.98, y, y, y * 0.98], color="black", lw=0.8)
                    ax.text((xa + xb) / 2, y, "*", ha="center", va="bottom")
            ax.set_xticks(range(len(groups)))
            ax.set_xticklabels([g if name == "likert" else f"Robot {g}" for g in groups])
            ax.set_title(TITLES[name], fontsize=10)
            if name == "likert":
                ax.set_ylim(1, 7.9)
            elif name == "iou":
                ax.set_ylim(0, max(1.0, top * 1.35))
            ax.axhline(0, color="black", lw=0.6)
            ax.legend(fontsize=8, frameon=False, ncol=3, loc="upper left")
            ax.spines[["top", "right"]].set_visible(False)
            fig.text(
                0.99,
                0.01,
                "means and standard errors; * p_Holm < .05",
                ha="right",
                fontsize=7,
                color="#555",
            )
            fig.tight_layout()
            buffer = io.BytesIO()
            fig.savefig(buffer, format=fmt)
        finally:
            plt.close(fig)
    return buffer.getvalue()
