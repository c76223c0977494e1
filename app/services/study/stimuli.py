"""Stimulus bundles: load and verify the planner's JSON, store it keyed by content hash,
and give the participant-safe view of each robot (no ground truth).

The bundle's format and its types are :mod:`planner.stimuli`'s; this module reads the
stored JSON only through them. Ground truth (``grid``, every ``reachable``
flag) stays in the stored bundle for the researchers; :class:`StimuliView` is the only
thing the participant API serves, and it never holds a reachable flag except inside
the game objects the server itself plays with (:attr:`RobotView.game_objects`).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sqlalchemy import Connection, select
from sqlalchemy.orm import Session

from app.db import build_engine
from app.models import StimulusSet, Study
from app.runtime import runtime_of
from app.vocabulary import CONDITIONS, DRAWN, STUDY_ID
from planner.game import GameObject
from planner.stimuli import Bundle, BundleError, Demo, RobotStimuli


class StimulusError(ValueError):
    """A bundle that the study cannot run on; the message says where and why."""


def load_bundle(path: Path) -> Bundle:
    """Read and verify a bundle file; raises :class:`StimulusError`."""
    try:
        data = json.loads(Path(path).read_text())
    except OSError as exc:
        raise StimulusError(f"cannot read the stimulus bundle {path}: {exc}") from exc
    except json.JSONDecodeError as exc:
        raise StimulusError(f"{path} is not JSON: {exc}") from exc
    try:
        return Bundle.from_json(data)
    except BundleError as exc:
        raise StimulusError(f"{path}: {exc}") from exc


def store_bundle(session: Session, bundle: Bundle, source: str = "") -> StimulusSet:
    """Insert the bundle unless a set with its content hash is stored; return the stored set."""
    existing = session.scalars(
        select(StimulusSet).where(StimulusSet.content_hash == bundle.content_hash)
    ).first()
    if existing is not None:
        return existing
    stimulus_set = StimulusSet(
        content_hash=bundle.content_hash,
        config_hash=bundle.config_hash,
        planner_version=bundle.planner_version,
        schema=bundle.schema,
        bundle=bundle.to_json(),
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
    bundle: Bundle,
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


# -- stored bundles, parsed once -----------------------------------------------------------

# The parsed bundles, by content hash, for the whole process: a bundle's content is its
# hash's, the parsed bundle is never changed, and parsing one takes long (the same
# bundle stored in several databases, or served by several apps in a test, is parsed
# once). Which stored set has which hash is the database's: each app remembers it for
# its own database (app.runtime.Runtime.stimulus_hashes).
_bundles: dict[str, Bundle] = {}
_bundles_lock = threading.Lock()


def get_bundle(session: Session | Connection, stimulus_set_id: int) -> Bundle:
    """The stored set's bundle, parsed once per content hash per process (a stored set
    never changes, so the app remembers its id's content hash; a session of no app reads
    it each time)."""
    runtime = runtime_of(session)
    hashes = {} if runtime is None else runtime.stimulus_hashes
    content_hash = hashes.get(stimulus_set_id)
    if content_hash is None:
        content_hash = session.scalar(
            select(StimulusSet.content_hash).where(StimulusSet.id == stimulus_set_id)
        )
        if content_hash is None:
            raise StimulusError(f"stimulus set {stimulus_set_id} is not stored")
        hashes[stimulus_set_id] = content_hash
    bundle = _bundles.get(content_hash)
    if bundle is None:
        data = session.scalar(select(StimulusSet.bundle).where(StimulusSet.id == stimulus_set_id))
        try:
            bundle = Bundle.from_json(data)
        except BundleError as exc:
            raise StimulusError(f"stored stimulus set {stimulus_set_id}: {exc}") from exc
        with _bundles_lock:
            _bundles[content_hash] = bundle
    return bundle


# -- the participant-safe view -----------------------------------------------------------


@dataclass(frozen=True)
class RobotView:
    """What the participant API serves of one robot, built once per bundle: no ground
    truth but inside the game objects the server itself plays with."""

    name: str
    geometry: dict[str, Any]
    # condition -> demos as the participant API serves them (traversal: the first draw's)
    demos: dict[str, list[dict[str, Any]]]
    queries: list[dict[str, Any]]
    # Served without their reachable flags (see :meth:`public_objects`); the server's
    # game needs the flags to decide the robot's move.
    game_objects: tuple[GameObject, ...]
    stimuli: RobotStimuli
    # traversal: each draw of the pool as the participant API serves it
    draw_demos: tuple[list[dict[str, Any]], ...] = ()
    # The same, as JSON, serialised once: the demos are most of what a participant
    # downloads, and the page asks for them again at each of the robot's steps.
    geometry_json: bytes = b"null"
    demos_json: dict[str, bytes] = field(default_factory=dict)
    draw_demos_json: tuple[bytes, ...] = ()
    queries_json: bytes = b"[]"

    @property
    def n_queries(self) -> int:
        return len(self.queries)

    @property
    def n_draws(self) -> int:
        """The traversal pool's draws (1 for a schema-1 bundle)."""
        return len(self.draw_demos)

    def demo(self, condition: str, index: int, draw: int | None = None) -> Demo:
        return self.stimuli.demos(condition, draw)[index]

    def public_demos(self, condition: str, draw: int | None = None) -> list[dict[str, Any]]:
        """The demos a participant of ``condition`` is served (traversal: of ``draw``)."""
        if condition == DRAWN and draw is not None:
            return self.draw_demos[draw]
        return self.demos[condition]

    def public_demos_json(self, condition: str, draw: int | None = None) -> bytes:
        """:meth:`public_demos` as JSON, serialised once."""
        if condition == DRAWN and draw is not None:
            return self.draw_demos_json[draw]
        return self.demos_json[condition]

    def public_objects(self) -> list[dict[str, Any]]:
        return [{"id": o.id, "x": o.x, "y": o.y, "color": o.color} for o in self.game_objects]


@dataclass(frozen=True)
class StimuliView:
    content_hash: str
    demos_per_robot: int
    robots: dict[str, RobotView]

    def pool_sizes(self, traversal_draws: int | None = None) -> dict[str, int]:
        """The traversal draws given to participants per robot: the pool's first
        ``traversal_draws`` (the study config's setting; None: all of them)."""
        return {
            name: robot.n_draws if traversal_draws is None else min(traversal_draws, robot.n_draws)
            for name, robot in self.robots.items()
        }


def _robot_view(robot: RobotStimuli) -> RobotView:
    geometry = robot.geometry()
    demos: dict[str, list[dict[str, Any]]] = {
        condition: [demo.public(i) for i, demo in enumerate(robot.demos(condition))]
        for condition in CONDITIONS
    }
    draws = tuple([d.public(i) for i, d in enumerate(draw.demos)] for draw in robot.draws())
    queries = [p.public() for p in robot.query_points]
    return RobotView(
        name=robot.name,
        geometry=geometry,
        demos=demos,
        queries=queries,
        game_objects=robot.objects,
        stimuli=robot,
        draw_demos=draws,
        geometry_json=_json(geometry),
        demos_json={condition: _json(d) for condition, d in demos.items()},
        draw_demos_json=tuple(_json(d) for d in draws),
        queries_json=_json(queries),
    )


def _json(value: Any) -> bytes:
    # As the API's other answers are written: ASCII, no NaN (a bundle holds none).
    return json.dumps(value, separators=(",", ":"), allow_nan=False).encode()


def build_view(bundle: Bundle) -> StimuliView:
    return StimuliView(
        content_hash=bundle.content_hash,
        demos_per_robot=bundle.demos_per_robot,
        robots={name: _robot_view(robot) for name, robot in bundle.robots.items()},
    )


# Built from a parsed bundle alone, by its content hash: process-wide as the bundles are.
_views: dict[str, StimuliView] = {}
_views_lock = threading.Lock()


def get_view(session: Session | Connection, stimulus_set_id: int) -> StimuliView:
    """The participant-safe view of a stored set; built once per content hash per process."""
    bundle = get_bundle(session, stimulus_set_id)
    view = _views.get(bundle.content_hash)
    if view is None:
        view = build_view(bundle)
        with _views_lock:
            _views[bundle.content_hash] = view
    return view


# -- preparation at start ----------------------------------------------------------------


def generate_bundle(path: Path, cache_dir: Path | None = None) -> None:
    """Run ``python -m planner generate --out PATH`` in a process of its own.

    Its progress goes to the terminal. The bundle is written to a temporary name and
    moved into place, so an interrupted generation never leaves a half file behind.
    The planner's ground-truth cache goes to ``cache_dir`` (the server's
    ``Settings.resolved_cache_dir``), given to the command's environment alone: the
    planner's own default is relative to the working directory, which a server (say, the
    Docker image's non-root user) may not be allowed to write.
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_name(path.name + ".partial")
    command = [sys.executable, "-m", "planner", "generate", "--out", str(partial)]
    print(f"calib: {path} is missing; generating it: {' '.join(command)}", flush=True)
    env = dict(os.environ)
    if cache_dir is not None:
        env["CALIB_CACHE_DIR"] = str(cache_dir)
    result = subprocess.run(command, check=False, env=env)
    if result.returncode != 0 or not partial.exists():
        partial.unlink(missing_ok=True)
        raise StimulusError(
            f"`python -m planner generate` failed (exit status {result.returncode}); "
            f"set CALIB_STIMULI to an existing bundle or fix the planner"
        )
    os.replace(partial, path)


def check_pool(bundle: Bundle, traversal_draws: Any) -> None:
    """Refuse a study config whose ``traversal_draws`` asks for more draws than a robot's
    traversal pool holds (:class:`StimulusError` naming the setting)."""
    if traversal_draws is None:
        return
    for name, robot in bundle.robots.items():
        n = len(robot.draws())
        if traversal_draws > n:
            raise StimulusError(
                f"the study config's traversal_draws ({traversal_draws}) asks for more draws "
                f"than robot {name}'s traversal pool holds ({n}); generate the bundle with "
                f"traversal_draws >= {traversal_draws} in the planner config, or lower it"
            )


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
    check_pool(bundle, study_config.get("traversal_draws"))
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
