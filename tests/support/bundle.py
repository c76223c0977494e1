"""A small stimulus bundle in the format of docs/protocol.md, sections 4 and 10, for the
server's tests.

The server only reads the bundle's shape, so its tests do not wait for the planner:
this builds the same structure from plain two-link kinematics (for the PR2 a planar
stand-in with the PR2's number of display points). ``real_bundle`` uses
``python -m planner generate`` when the planner offers it.
"""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path
from typing import Any

from planner.stimuli import CONDITIONS, MEASURES, SCHEMA

FPS = 30.0
DEMO_FRAMES = 46  # 1.5 s per demonstration
DRAWS = 5  # the traversal pool's draws per robot


def _planar_points(links: list[float], q: list[float]) -> list[list[float]]:
    points = [[0.0, 0.0]]
    angle = 0.0
    x = y = 0.0
    for length, qi in zip(links, q, strict=True):
        angle += qi
        x += length * math.cos(angle)
        y += length * math.sin(angle)
        points.append([round(x, 6), round(y, 6)])
    return points


def _robot(name: str, kind: str, links: list[float], n_query: int, display: int) -> dict[str, Any]:
    reach = sum(links)
    workspace = {"x": [-reach, reach], "y": [-0.05, reach]}
    lo, hi = 0.35, reach * 0.8

    def reachable(x: float, y: float) -> int:
        r = math.hypot(x, y)
        return int(lo * reach <= r <= hi and y > 0.0 and x > -0.6 * reach)

    def axis(bounds: list[float], n: int) -> list[float]:
        a, b = bounds
        return [round(a + (b - a) * (i + 0.5) / n, 6) for i in range(n)]

    gx, gy = axis(workspace["x"], 20), axis(workspace["y"], 16)
    qx, qy = axis(workspace["x"], n_query), axis(workspace["y"], n_query)
    queries = [
        {"index": i * n_query + j, "x": x, "y": y, "reachable": bool(reachable(x, y))}
        for i, x in enumerate(qx)
        for j, y in enumerate(qy)
    ]
    objects = [
        {"id": "o1", "x": round(0.55 * reach, 4), "y": round(0.3 * reach, 4), "color": "#d62728"},
        {"id": "o2", "x": round(-0.2 * reach, 4), "y": round(0.5 * reach, 4), "color": "#2ca02c"},
        {"id": "o3", "x": round(0.9 * reach, 4), "y": round(0.9 * reach, 4), "color": "#1f77b4"},
        {"id": "o4", "x": round(-0.9 * reach, 4), "y": round(0.1 * reach, 4), "color": "#ff7f0e"},
    ]
    for obj in objects:
        obj["reachable"] = obj["id"] in ("o1", "o2")

    def demo(c: int, t: int, draw: int = 0) -> dict[str, Any]:
        start = [1.4, -1.2] + [0.0] * (len(links) - 2)
        goal = [0.6 + 0.5 * t + 0.1 * c + 0.03 * draw, -0.5 - 0.3 * t] + [0.2] * (len(links) - 2)
        q = [
            [s + (g - s) * k / (DEMO_FRAMES - 1) for s, g in zip(start, goal, strict=True)]
            for k in range(DEMO_FRAMES)
        ]
        frames = []
        for qk in q:
            points = _planar_points(links, qk)
            while len(points) < display:
                points.insert(1, points[0])
            frames.append(points)
        ee = [f[-1] for f in frames]
        return {
            "start_q": start,
            "target": ee[-1],
            "q": q,
            "ee": ee,
            "frames": frames,
            "fps": FPS,
            "duration_s": (DEMO_FRAMES - 1) / FPS,
            "solver": {"status": "synthetic", "iterations": 0, "seconds": 0.0},
            "simulated_iou_after": 0.5,
        }

    def simulated(iou: float) -> dict[str, float]:
        return {"iou": iou, "iou_queries": round(iou - 0.02, 6), "reward": round(2 * iou, 6)}

    conditions: dict[str, Any] = {
        cond: {"simulated": simulated(0.6 - 0.1 * c), "demos": [demo(c, t) for t in range(4)]}
        for c, cond in enumerate(CONDITIONS)
        if cond != "traversal"
    }
    reference = {"mean": 0.4, "sd": 0.1, "se": 0.01, "n": 100}
    conditions["traversal"] = {
        "seed": 7,
        "simulated_iou_mean": [0.4] * 4,
        "simulated_iou_se": [0.01] * 4,
        "reference": {"seeds": [0, 99], **dict.fromkeys(MEASURES, reference)},
        "pool": {
            "n_draws": DRAWS,
            **{m: {"mean": 0.4, "sd": 0.1, "se": 0.04, "n": DRAWS} for m in MEASURES},
            "check": {
                "within_se": 2.0,
                "warned_measure": "iou",
                **{m: {"deviation_se": 0.0, "within": True} for m in MEASURES},
            },
        },
        "draws": [
            {
                "seed": 7 + k,
                "simulated": simulated(round(0.3 + 0.05 * k, 6)),
                "percentile": {"iou": 10.0 + 20 * k, "iou_queries": 12.5 + 20 * k}
                | {"reward": 15.0 + 20 * k},
                "demos": [demo(2, t, k) for t in range(4)],
            }
            for k in range(DRAWS)
        ],
    }
    return {
        "kind": kind,
        "joint_names": [f"joint{i + 1}" for i in range(len(links))],
        "joint_limits": [[-2.6, 2.6]] * len(links),
        "links": [{"name": f"link{i + 1}", "length": length} for i, length in enumerate(links)],
        "workspace": workspace,
        "grid": {"x": gx, "y": gy, "reachable": [[reachable(x, y) for y in gy] for x in gx]},
        "query_points": queries,
        "objects": objects,
        "conditions": conditions,
    }


def synthetic_bundle() -> dict[str, Any]:
    bundle: dict[str, Any] = {
        "schema": SCHEMA,
        "config_hash": hashlib.sha256(b"synthetic test bundle").hexdigest(),
        "planner_version": "test",
        "hyperparameters": {},
        "demos_per_robot": 4,
        "robots": {
            "A": _robot("A", "planar", [0.10, 0.10], 6, 3),
            "B": _robot("B", "planar", [0.13, 0.07], 6, 3),
            "C": _robot("C", "pr2", [0.4, 0.32, 0.18], 5, 8),
        },
        "warnings": [],
    }
    text = json.dumps(bundle, sort_keys=True, separators=(",", ":"))
    bundle["content_hash"] = hashlib.sha256(text.encode()).hexdigest()
    return bundle


def write_synthetic_bundle(path: Path) -> Path:
    path.write_text(json.dumps(synthetic_bundle()))
    return path


def planner_fingerprint(root: Path) -> str:
    """A hash of everything ``planner generate`` reads: its code, robots and configs."""
    digest = hashlib.sha256()
    planner = root / "planner"
    for path in sorted(
        [*planner.rglob("*.py"), *planner.glob("robots/*.json"), *planner.glob("configs/*.json")]
    ):
        digest.update(str(path.relative_to(root)).encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()


class PlannerFailed(RuntimeError):
    pass


def real_bundle(root: Path, cache_dir: Path, timeout_s: float = 2400.0) -> Path:
    """The bundle of ``python -m planner generate`` with the default config, generated once
    per planner version into ``cache_dir``; raises :class:`PlannerFailed` saying why when
    the planner cannot make one."""
    import subprocess
    import sys

    cache_dir.mkdir(parents=True, exist_ok=True)
    path = cache_dir / f"stimuli-{planner_fingerprint(root)[:16]}.json"
    if path.exists():
        return path
    partial = path.with_suffix(".partial.json")
    try:
        result = subprocess.run(
            [sys.executable, "-m", "planner", "generate", "--out", str(partial), "--quiet"],
            cwd=root,
            capture_output=True,
            text=True,
            timeout=timeout_s,
        )
    except subprocess.TimeoutExpired as exc:
        raise PlannerFailed(f"planner generate took longer than {timeout_s:.0f} s") from exc
    if result.returncode != 0 or not partial.exists():
        raise PlannerFailed(
            f"planner generate exited with {result.returncode}:\n{result.stderr[-3000:]}"
        )
    partial.replace(path)
    for old in cache_dir.glob("stimuli-*.json"):
        if old != path:
            old.unlink(missing_ok=True)  # bundles of earlier planner versions
    return path
