"""Stimulus bundles: load and verify the planner's JSON, store it keyed by content hash,
and give the participant-safe view of each robot (no ground truth).

The bundle format is STUDY.md section 4. Ground truth (``grid``, every ``reachable``
flag) stays in the stored bundle for the researchers; :class:`StimuliView` is the only
thing the participant API serves, and it never holds a reachable flag except inside
the game objects the server itself plays with (:attr:`RobotView.game_objects`).
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import threading
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from app.db import build_engine
from app.models import StimulusSet, Study
from planner.game import GameObject, objects_from_dicts

SCHEMA = "calib.stimuli/1"
CONDITIONS = ("belief", "static", "traversal")
STUDY_ID = 1


class StimulusError(ValueError):
    """A bundle that the study cannot run on; the message says where and why."""


def load_bundle(path: Path) -> dict[str, Any]:
    """Read and verify a bundle file; raises :class:`StimulusError`."""
    try:
        bundle = json.loads(Path(path).read_text())
    except OSError as exc:
        raise StimulusError(f"cannot read the stimulus bundle {path}: {exc}") from exc
    except json.JSONDecodeError as exc:
        raise StimulusError(f"{path} is not JSON: {exc}") from exc
    verify_bundle(bundle)
    return dict(bundle)


def _require(condition: bool, where: str, message: str) -> None:
    if not condition:
        raise StimulusError(f"stimulus bundle, {where}: {message}")


def verify_bundle(bundle: Any) -> None:
    """Check the parts of the bundle the server relies on (shape, not the planner's maths)."""
    _require(isinstance(bundle, dict), "top level", "expected an object")
    _require(bundle.get("schema") == SCHEMA, "schema", f"expected {SCHEMA!r}")
    for key in ("content_hash", "config_hash", "planner_version"):
        _require(isinstance(bundle.get(key), str) and bundle[key] != "", key, "missing")
    demos_per_robot = bundle.get("demos_per_robot")
    _require(
        isinstance(demos_per_robot, int) and demos_per_robot > 0,
        "demos_per_robot",
        "expected a positive integer",
    )
    robots = bundle.get("robots")
    _require(isinstance(robots, dict) and len(robots) > 0, "robots", "expected robots")
    for name, robot in robots.items():
        where = f"robot {name}"
        _require(isinstance(robot, dict), where, "expected an object")
        for key in ("workspace", "links", "query_points", "objects", "conditions"):
            _require(key in robot, where, f"missing {key!r}")
        _require(len(robot["query_points"]) > 0, where, "no query points")
        indices = [p["index"] for p in robot["query_points"]]
        _require(indices == list(range(len(indices))), where, "query point indices must be 0..n-1")
        ids = [str(o["id"]) for o in robot["objects"]]
        _require(len(ids) > 0 and len(set(ids)) == len(ids), where, "object ids must be unique")
        for condition in CONDITIONS:
            demos = robot["conditions"].get(condition, {}).get("demos")
            _require(
                isinstance(demos, list) and len(demos) == demos_per_robot,
                f"{where}, condition {condition}",
                f"expected {demos_per_robot} demos",
            )
            for i, demo in enumerate(demos):
                dwhere = f"{where}, condition {condition}, demo {i}"
                frames = demo.get("frames")
                _require(isinstance(frames, list) and len(frames) >= 2, dwhere, "too few frames")
                fps = demo.get("fps")
                _require(isinstance(fps, int | float) and fps > 0, dwhere, "fps must be > 0")
                _require(
                    math.isclose(float(demo["duration_s"]), (len(frames) - 1) / fps, rel_tol=1e-6),
                    dwhere,
                    "duration_s must be (len(frames) - 1) / fps",
                )


def store_bundle(session: Session, bundle: Mapping[str, Any], source: str = "") -> StimulusSet:
    """Insert the bundle unless a set with its content hash is stored; return the stored set."""
    existing = session.scalars(
        select(StimulusSet).where(StimulusSet.content_hash == bundle["content_hash"])
    ).first()
    if existing is not None:
        return existing
    stimulus_set = StimulusSet(
        content_hash=bundle["content_hash"],
        config_hash=bundle["config_hash"],
        planner_version=bundle["planner_version"],
        schema=bundle["schema"],
        bundle=dict(bundle),
        source=source[:500],
    )
    session.add(stimulus_set)
    session.flush()
    return stimulus_set


def ensure_study(session: Session) -> Study:
    study = session.get(Study, STUDY_ID)
    if study is None:
        study = Study(id=STUDY_ID, recruitment_open=True, config={}, config_hash="")
        session.add(study)
        session.flush()
    return study


def activate(
    session: Session,
    bundle: Mapping[str, Any],
    *,
    source: str,
    study_config: Mapping[str, Any],
    study_config_hash: str,
) -> StimulusSet:
    """Store the bundle and make it (and the study config) what new participants get."""
    stimulus_set = store_bundle(session, bundle, source)
    study = ensure_study(session)
    study.stimulus_set_id = stimulus_set.id
    study.config = dict(study_config)
    study.config_hash = study_config_hash
    session.commit()
    return stimulus_set


# -- the participant-safe view -----------------------------------------------------------


@dataclass(frozen=True)
class RobotView:
    name: str
    geometry: dict[str, Any]
    # condition -> demos as the participant API serves them
    demos: dict[str, list[dict[str, Any]]]
    queries: list[dict[str, Any]]
    # Served without their reachable flags (see :meth:`public_objects`); the server's
    # game needs the flags to decide the robot's move.
    game_objects: tuple[GameObject, ...]

    @property
    def n_queries(self) -> int:
        return len(self.queries)

    def public_objects(self) -> list[dict[str, Any]]:
        return [{"id": o.id, "x": o.x, "y": o.y, "color": o.color} for o in self.game_objects]


@dataclass(frozen=True)
class StimuliView:
    content_hash: str
    demos_per_robot: int
    robots: dict[str, RobotView]


def _robot_view(name: str, robot: Mapping[str, Any]) -> RobotView:
    geometry = {
        "name": name,
        "kind": robot.get("kind", "planar"),
        "joint_names": list(robot.get("joint_names", [])),
        "links": [{"name": link["name"], "length": link["length"]} for link in robot["links"]],
        "workspace": {"x": list(robot["workspace"]["x"]), "y": list(robot["workspace"]["y"])},
    }
    demos = {
        condition: [
            {
                "index": i,
                "frames": demo["frames"],
                "ee": demo["ee"],
                "fps": demo["fps"],
                "duration_s": demo["duration_s"],
            }
            for i, demo in enumerate(robot["conditions"][condition]["demos"])
        ]
        for condition in CONDITIONS
    }
    queries = [
        {"index": int(p["index"]), "x": float(p["x"]), "y": float(p["y"])}
        for p in robot["query_points"]
    ]
    return RobotView(
        name=name,
        geometry=geometry,
        demos=demos,
        queries=queries,
        game_objects=objects_from_dicts(robot["objects"]),
    )


def build_view(bundle: Mapping[str, Any]) -> StimuliView:
    return StimuliView(
        content_hash=bundle["content_hash"],
        demos_per_robot=int(bundle["demos_per_robot"]),
        robots={name: _robot_view(name, robot) for name, robot in bundle["robots"].items()},
    )


_views: dict[str, StimuliView] = {}
_hashes: dict[tuple[str, int], str] = {}
_views_lock = threading.Lock()


def get_view(session: Session, stimulus_set_id: int) -> StimuliView:
    """The participant-safe view of a stored set; parsed once per content hash per process.

    A stored set never changes, so its id's content hash is remembered per database too.
    """
    key = (str(session.get_bind().engine.url), stimulus_set_id)
    content_hash = _hashes.get(key)
    if content_hash is None:
        content_hash = session.scalar(
            select(StimulusSet.content_hash).where(StimulusSet.id == stimulus_set_id)
        )
        if content_hash is None:
            raise StimulusError(f"stimulus set {stimulus_set_id} is not stored")
        _hashes[key] = content_hash
    view = _views.get(content_hash)
    if view is None:
        stimulus_set = session.get(StimulusSet, stimulus_set_id)
        assert stimulus_set is not None
        view = build_view(stimulus_set.bundle)
        with _views_lock:
            _views[content_hash] = view
    return view


# -- preparation at start ----------------------------------------------------------------


def generate_bundle(path: Path, cache_dir: Path | None = None) -> None:
    """Run ``python -m planner generate --out PATH`` in a process of its own.

    Its progress goes to the terminal. The bundle is written to a temporary name and
    moved into place, so an interrupted generation never leaves a half file behind.
    The planner's ground-truth cache goes to ``cache_dir`` unless ``CALIB_CACHE_DIR``
    names one: the planner's own default is relative to the working directory, which a
    server (say, the Docker image's non-root user) may not be allowed to write.
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_name(path.name + ".partial")
    command = [sys.executable, "-m", "planner", "generate", "--out", str(partial)]
    print(f"calib: {path} is missing; generating it: {' '.join(command)}", flush=True)
    env = dict(os.environ)
    if cache_dir is not None:
        env.setdefault("CALIB_CACHE_DIR", str(cache_dir))
    result = subprocess.run(command, check=False, env=env)
    if result.returncode != 0 or not partial.exists():
        partial.unlink(missing_ok=True)
        raise StimulusError(
            f"`python -m planner generate` failed (exit status {result.returncode}); "
            f"set CALIB_STIMULI to an existing bundle or fix the planner"
        )
    os.replace(partial, path)


def prepare(
    database_url: str,
    bundle_path: Path,
    study_config: Mapping[str, Any],
    study_config_hash: str,
    cache_dir: Path | None = None,
) -> StimulusSet:
    """Load (generating it first if missing) and store the bundle; make it the active set."""
    if not bundle_path.exists():
        generate_bundle(bundle_path, cache_dir)
    bundle = load_bundle(bundle_path)
    engine = build_engine(database_url)
    try:
        with Session(engine, expire_on_commit=False) as session:
            return activate(
                session,
                bundle,
                source=str(bundle_path),
                study_config=study_config,
                study_config_hash=study_config_hash,
            )
    finally:
        engine.dispose()
