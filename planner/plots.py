"""The paper's simulation figures: IoU and reward against the number of demonstrations.

Input is the JSON of ``python -m planner simulate`` (docs/protocol.md, section 2); output is
one figure per measure, one panel per robot, the three methods as lines and
traversal's standard error over its seeds as a band, written as PNG and SVG.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402

__all__ = ["METHOD_STYLE", "plot_simulation"]

METHOD_STYLE: dict[str, dict[str, Any]] = {
    "belief": {"color": "#1f77b4", "marker": "o", "label": "belief"},
    "static": {"color": "#ff7f0e", "marker": "s", "label": "static"},
    "traversal": {"color": "#2ca02c", "marker": "^", "label": "traversal"},
    "static_own": {
        "color": "#ff7f0e",
        "marker": "x",
        "linestyle": "--",
        "label": "static (own selection)",
    },
}

_MEASURES = {
    "iou": ("IoU (workspace grid)", "iou_se"),
    "iou_queries": ("IoU (query points)", "iou_queries_se"),
    "reward": ("Mean collaboration reward", "reward_se"),
    "reward_layouts": ("Mean reward over object layouts", "reward_layouts_se"),
}

_ROBOT_TITLES = {"A": "Robot A", "B": "Robot B", "C": "Robot C (PR2)"}


def plot_simulation(
    results: Mapping[str, Any],
    out_dir: str | Path,
    measures: Sequence[str] = ("iou", "reward", "iou_queries"),
    stem: str = "simulation",
    title_suffix: str = "",
) -> list[Path]:
    """Write ``{stem}_{measure}.png`` and ``.svg`` into ``out_dir``; return the paths written."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    robots = results["robots"]
    written: list[Path] = []
    for measure in measures:
        ylabel, se_key = _MEASURES[measure]
        fig, axes = plt.subplots(
            1, len(robots), figsize=(4.2 * len(robots), 3.6), squeeze=False, sharey=True
        )
        for ax, (robot, methods) in zip(axes[0], robots.items(), strict=True):
            for method, series in methods.items():
                values = series.get(measure)
                if not values:
                    continue
                style = METHOD_STYLE.get(method, {"label": method})
                xs = list(range(1, len(values) + 1))
                ax.plot(xs, values, linewidth=1.8, markersize=4, **style)
                se = series.get(se_key)
                if se:
                    lo = [v - s for v, s in zip(values, se, strict=True)]
                    hi = [v + s for v, s in zip(values, se, strict=True)]
                    ax.fill_between(xs, lo, hi, color=style.get("color"), alpha=0.2, linewidth=0)
            ax.set_title(_ROBOT_TITLES.get(robot, f"Robot {robot}"), fontsize=12)
            ax.set_xlabel("Number of demonstrations", fontsize=11)
            ax.set_xticks(xs)
            ax.tick_params(labelsize=10)
            ax.grid(True, alpha=0.3)
            if measure.startswith("iou"):
                ax.set_ylim(0.0, 1.0)
        axes[0][0].set_ylabel(ylabel, fontsize=11)
        axes[0][-1].legend(loc="lower right", fontsize=10)
        if title_suffix:
            fig.suptitle(title_suffix, fontsize=11)
        fig.tight_layout()
        for ext in ("png", "svg"):
            path = out / f"{stem}_{measure}.{ext}"
            fig.savefig(path, dpi=150 if ext == "png" else None)
            written.append(path)
        plt.close(fig)
    return written
