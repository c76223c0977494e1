"""The stimulus bundle as typed values: the contract between the planner, which writes it
(:func:`planner.bundle.generate_bundle`), and the study server, which stores its JSON and
reads it only through these types.

``Bundle.from_json`` checks everything the server relies on while it parses (and says
where and why a bundle is refused); ``Bundle.to_json`` gives back the same JSON, so the
stored bundle is the file the planner wrote. The schema name and the conditions are
defined here and nowhere else. The values are frozen; the lists inside them are the
parsed JSON and are not to be changed either.

Schema 2 gives the traversal condition a pool of draws (``draws``, each with its seed and
its demos) instead of one, and every demo set a participant can see its simulated figures
(``simulated``). Bundles of schema 1, stored with the participants who saw them, are still
read: their traversal condition is a pool of its one draw, without simulated figures.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Literal, cast, get_args

import numpy as np

from planner import PlannerError
from planner.game import GameObject, objects_from_dicts

SCHEMA = "calib.stimuli/2"
LEGACY_SCHEMA = "calib.stimuli/1"  # one traversal draw; read, never written
SCHEMAS = (LEGACY_SCHEMA, SCHEMA)
Condition = Literal["belief", "static", "traversal"]
CONDITIONS: tuple[Condition, ...] = get_args(Condition)
#: the condition whose stimuli are a pool of random draws
DRAWN: Condition = "traversal"
#: a demo set's simulated figures after its T demos (a draw has a percentile of each)
MEASURES = ("iou", "iou_queries", "reward")


class BundleError(PlannerError, ValueError):
    """A bundle that the study cannot run on; the message says where and why."""


def _require(condition: bool, where: str, message: str) -> None:
    if not condition:
        raise BundleError(f"stimulus bundle, {where}: {message}")


def _get(data: Mapping[str, Any], key: str, where: str) -> Any:
    _require(isinstance(data, Mapping), where, "expected an object")
    _require(key in data, where, f"missing {key!r}")
    return data[key]


def _number(value: Any, where: str) -> float:
    ok = isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)
    _require(ok, where, f"expected a finite number, got {value!r}")
    return float(value)


@dataclass(frozen=True)
class QueryPoint:
    """A point of the reachability estimate; ``reachable`` is ground truth."""

    index: int
    x: float
    y: float
    reachable: bool

    def public(self) -> dict[str, Any]:
        """What a participant may see of it."""
        return {"index": self.index, "x": self.x, "y": self.y}

    def to_json(self) -> dict[str, Any]:
        return {"index": self.index, "x": self.x, "y": self.y, "reachable": self.reachable}


@dataclass(frozen=True)
class Demo:
    """One demonstration: the planned joint path and its animation.

    ``frames`` is of shape (n_frames, n_points, 2) (the drawn points of the arm in the
    table plane), ``ee`` of shape (n_waypoints, 2) (the hand's path), ``q`` of shape
    (n_waypoints, n_q).
    """

    start_q: list[float]
    target: list[float]
    q: list[list[float]]
    ee: list[list[float]]
    frames: list[list[list[float]]]
    fps: float
    duration_s: float
    solver: dict[str, Any]
    simulated_iou_after: float | None

    @classmethod
    def from_json(cls, data: Mapping[str, Any], where: str) -> Demo:
        frames = _get(data, "frames", where)
        _require(isinstance(frames, list) and len(frames) >= 2, where, "too few frames")
        fps = _number(_get(data, "fps", where), f"{where}, fps")
        _require(fps > 0, where, "fps must be > 0")
        duration_s = _number(_get(data, "duration_s", where), f"{where}, duration_s")
        _require(
            math.isclose(duration_s, (len(frames) - 1) / fps, rel_tol=1e-6),
            where,
            "duration_s must be (len(frames) - 1) / fps",
        )
        ee = _get(data, "ee", where)
        _require(isinstance(ee, list) and len(ee) >= 1, where, "expected the hand's path 'ee'")
        iou_after = data.get("simulated_iou_after")
        return cls(
            start_q=list(_get(data, "start_q", where)),
            target=list(_get(data, "target", where)),
            q=list(_get(data, "q", where)),
            ee=ee,
            frames=frames,
            fps=data["fps"],
            duration_s=duration_s,
            solver=dict(data.get("solver") or {}),
            simulated_iou_after=None if iou_after is None else float(iou_after),
        )

    @property
    def path(self) -> np.ndarray:
        """The hand's path, of shape (n_waypoints, 2)."""
        return np.asarray(self.ee, dtype=float)

    @property
    def least_view_s(self) -> float:
        """The shortest real time in which it can have been watched: its duration less one
        frame, the slack for the player's clock."""
        return max(0.0, self.duration_s - 1.0 / self.fps)

    def counts_as_viewed(self, duration_ms: float) -> bool:
        """Whether a view the player reports as ``duration_ms`` long saw the whole demo."""
        return duration_ms >= 1000.0 * self.least_view_s

    def public(self, index: int) -> dict[str, Any]:
        """What a participant's player gets."""
        return {
            "index": index,
            "frames": self.frames,
            "ee": self.ee,
            "fps": self.fps,
            "duration_s": self.duration_s,
        }

    def to_json(self) -> dict[str, Any]:
        return {
            "start_q": self.start_q,
            "target": self.target,
            "q": self.q,
            "ee": self.ee,
            "frames": self.frames,
            "fps": self.fps,
            "duration_s": self.duration_s,
            "solver": self.solver,
            "simulated_iou_after": self.simulated_iou_after,
        }


@dataclass(frozen=True)
class Simulated:
    """A demo set's figures for the simulated participant after all of its demos: the IoU of
    {b > 0.5} over the workspace grid (``iou``) and the query points (``iou_queries``), and
    the expected reward of the game (``reward``)."""

    iou: float
    iou_queries: float
    reward: float

    @classmethod
    def from_json(cls, data: Any, where: str) -> Simulated:
        where = f"{where}, simulated"
        values = {k: _number(_get(data, k, where), f"{where}, {k}") for k in MEASURES}
        for key in ("iou", "iou_queries"):
            _require(0.0 <= values[key] <= 1.0, where, f"{key} must be in [0, 1]")
        return cls(**values)

    def to_json(self) -> dict[str, float]:
        return {"iou": self.iou, "iou_queries": self.iou_queries, "reward": self.reward}


@dataclass(frozen=True)
class Draw:
    """One draw of the traversal pool: its seed, its demos and (schema 2) its simulated
    figures with its percentile among the reference seeds' (``percentile[measure]``, 0 to
    100, for each of :data:`MEASURES`)."""

    seed: int | None
    demos: tuple[Demo, ...]
    simulated: Simulated | None = None
    percentile: dict[str, float] | None = None

    @classmethod
    def from_json(cls, data: Any, where: str, demos_per_robot: int) -> Draw:
        seed = _get(data, "seed", where)
        _require(isinstance(seed, int) and not isinstance(seed, bool), where, "seed must be an int")
        demos = _demos(data, where, demos_per_robot)
        raw = _get(data, "percentile", where)
        percentile = {
            k: _number(_get(raw, k, f"{where}, percentile"), f"{where}, percentile {k}")
            for k in MEASURES
        }
        for key, value in percentile.items():
            _require(0.0 <= value <= 100.0, f"{where}, percentile", f"{key} must be in [0, 100]")
        simulated = Simulated.from_json(_get(data, "simulated", where), where)
        return cls(seed=seed, demos=demos, simulated=simulated, percentile=percentile)

    def to_json(self) -> dict[str, Any]:
        assert self.simulated is not None and self.percentile is not None
        return {
            "seed": self.seed,
            "simulated": self.simulated.to_json(),
            "percentile": dict(self.percentile),
            "demos": [d.to_json() for d in self.demos],
        }


def _demos(data: Mapping[str, Any], where: str, demos_per_robot: int) -> tuple[Demo, ...]:
    demos = data.get("demos") if isinstance(data, Mapping) else None
    _require(
        isinstance(demos, list) and len(demos) == demos_per_robot,
        where,
        f"expected {demos_per_robot} demos",
    )
    assert isinstance(demos, list)
    return tuple(Demo.from_json(d, f"{where}, demo {i}") for i, d in enumerate(demos))


@dataclass(frozen=True)
class ConditionStimuli:
    """A condition's demos for one robot. Traversal's are a pool of ``draws`` (a schema-1
    bundle's: its one draw), and ``demos`` is the first draw's; the rest of what the planner
    wrote for the condition (traversal: the base seed, the reference seeds' figures, the
    pool's) is in ``statistics``."""

    demos: tuple[Demo, ...]
    statistics: dict[str, Any]
    simulated: Simulated | None = None
    draws: tuple[Draw, ...] = ()
    # whether the JSON holds the draws (schema 2) or the demos themselves (schema 1)
    pooled: bool = False

    @classmethod
    def from_json(
        cls, condition: str, data: Any, where: str, demos_per_robot: int, schema: str
    ) -> ConditionStimuli:
        _require(isinstance(data, Mapping), where, "expected an object")
        assert isinstance(data, Mapping)
        if schema == LEGACY_SCHEMA:
            demos = _demos(data, where, demos_per_robot)
            statistics = {k: v for k, v in data.items() if k != "demos"}
            draws: tuple[Draw, ...] = ()
            if condition == DRAWN:
                seed = statistics.get("seed")
                draws = (Draw(seed if isinstance(seed, int) else None, demos),)
            return cls(demos=demos, statistics=statistics, draws=draws)
        if condition != DRAWN:
            return cls(
                demos=_demos(data, where, demos_per_robot),
                statistics={k: v for k, v in data.items() if k not in ("demos", "simulated")},
                simulated=Simulated.from_json(_get(data, "simulated", where), where),
            )
        raw = _get(data, "draws", where)
        _require(isinstance(raw, list) and len(raw) > 0, where, "expected a list of draws")
        pool = tuple(
            Draw.from_json(d, f"{where}, draw {i}", demos_per_robot) for i, d in enumerate(raw)
        )
        seeds = [d.seed for d in pool]
        _require(len(set(seeds)) == len(seeds), where, "the draws' seeds must be distinct")
        return cls(
            demos=pool[0].demos,
            statistics={k: v for k, v in data.items() if k != "draws"},
            draws=pool,
            pooled=True,
        )

    def to_json(self) -> dict[str, Any]:
        if self.pooled:
            return {**self.statistics, "draws": [d.to_json() for d in self.draws]}
        out = dict(self.statistics)
        if self.simulated is not None:
            out["simulated"] = self.simulated.to_json()
        return {**out, "demos": [d.to_json() for d in self.demos]}


@dataclass(frozen=True)
class Grid:
    """The ground truth on a grid: ``reachable[i][j]`` at ``(x[i], y[j])``."""

    x: list[float]
    y: list[float]
    reachable: list[list[int]]

    def to_json(self) -> dict[str, Any]:
        return {"x": self.x, "y": self.y, "reachable": self.reachable}


@dataclass(frozen=True)
class RobotStimuli:
    name: str
    kind: str
    joint_names: list[str]
    joint_limits: list[list[float]]
    links: list[dict[str, Any]]
    workspace: dict[str, list[float]]
    grid: Grid | None
    query_points: tuple[QueryPoint, ...]
    objects: tuple[GameObject, ...]
    conditions: dict[Condition, ConditionStimuli]
    #: the robot's fixed body seen from above (workspace frame), for the drawing; None
    #: for a robot that is only an arm
    body: list[dict[str, Any]] | None = None

    @classmethod
    def from_json(
        cls, name: str, data: Mapping[str, Any], demos_per_robot: int, schema: str = SCHEMA
    ) -> RobotStimuli:
        where = f"robot {name}"
        _require(isinstance(data, Mapping), where, "expected an object")
        workspace = _get(data, "workspace", where)
        for axis in ("x", "y"):
            bounds = _get(workspace, axis, f"{where}, workspace")
            _require(
                isinstance(bounds, list) and len(bounds) == 2 and bounds[0] < bounds[1],
                f"{where}, workspace",
                f"{axis} must be [low, high]",
            )
        links = _get(data, "links", where)
        _require(isinstance(links, list) and len(links) > 0, where, "expected links")
        raw_points = _get(data, "query_points", where)
        _require(isinstance(raw_points, list) and len(raw_points) > 0, where, "no query points")
        points = tuple(
            QueryPoint(
                index=int(_get(p, "index", f"{where}, query point")),
                x=_number(_get(p, "x", f"{where}, query point"), f"{where}, query point x"),
                y=_number(_get(p, "y", f"{where}, query point"), f"{where}, query point y"),
                reachable=bool(p.get("reachable", False)),
            )
            for p in raw_points
        )
        _require(
            [p.index for p in points] == list(range(len(points))),
            where,
            "query point indices must be 0..n-1",
        )
        try:
            objects = objects_from_dicts(_get(data, "objects", where))
        except PlannerError as exc:
            raise BundleError(f"stimulus bundle, {where}: {exc}") from exc
        ids = [o.id for o in objects]
        _require(len(ids) > 0 and len(set(ids)) == len(ids), where, "object ids must be unique")
        raw_conditions = _get(data, "conditions", where)
        conditions: dict[Condition, ConditionStimuli] = {}
        for condition in CONDITIONS:
            cwhere = f"{where}, condition {condition}"
            raw = raw_conditions.get(condition) if isinstance(raw_conditions, Mapping) else None
            conditions[condition] = ConditionStimuli.from_json(
                condition, raw, cwhere, demos_per_robot, schema
            )
        grid = data.get("grid")
        body = data.get("body")
        _require(body is None or isinstance(body, list), where, "body must be a list")
        return cls(
            name=name,
            kind=str(data.get("kind", "planar")),
            joint_names=list(data.get("joint_names", [])),
            joint_limits=list(data.get("joint_limits", [])),
            links=links,
            workspace=dict(workspace),
            grid=None if grid is None else Grid(grid["x"], grid["y"], grid["reachable"]),
            body=None if body is None else [dict(b) for b in body],
            query_points=points,
            objects=objects,
            conditions=conditions,
        )

    @property
    def reachable_queries(self) -> frozenset[int]:
        """Ground truth: the indices of the query points the hand can reach."""
        return frozenset(p.index for p in self.query_points if p.reachable)

    @property
    def workspace_width(self) -> float:
        """The width of the workspace rectangle (m), the belief model's length scale."""
        x = self.workspace["x"]
        return float(x[1] - x[0])

    def query_array(self) -> np.ndarray:
        """The query points, of shape (n_queries, 2)."""
        return np.array([[p.x, p.y] for p in self.query_points], dtype=float)

    def demos(self, condition: str, draw: int | None = None) -> tuple[Demo, ...]:
        """The demos a participant of ``condition`` sees; for traversal, those of ``draw``
        (an index into :meth:`draws`; None: the first draw's). Raises ``IndexError`` for a
        draw the pool does not have."""
        stimuli = self.conditions[cast(Condition, condition)]
        if draw is None or not stimuli.draws:
            return stimuli.demos
        if not 0 <= draw < len(stimuli.draws):
            raise IndexError(f"robot {self.name} has traversal draws 0..{len(stimuli.draws) - 1}")
        return stimuli.draws[draw].demos

    def draws(self) -> tuple[Draw, ...]:
        """The traversal condition's pool of draws (at least one)."""
        return self.conditions[DRAWN].draws

    def geometry(self) -> dict[str, Any]:
        """What a participant's drawing needs of the robot (no ground truth)."""
        return {
            "name": self.name,
            "kind": self.kind,
            "joint_names": self.joint_names,
            "links": [{"name": link["name"], "length": link["length"]} for link in self.links],
            "workspace": {"x": list(self.workspace["x"]), "y": list(self.workspace["y"])},
            **({} if self.body is None else {"body": self.body}),
        }

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "kind": self.kind,
            "joint_names": self.joint_names,
            "joint_limits": self.joint_limits,
            "links": self.links,
            "workspace": self.workspace,
            "query_points": [p.to_json() for p in self.query_points],
            "objects": [o.to_dict() for o in self.objects],
            "conditions": {c: s.to_json() for c, s in self.conditions.items()},
        }
        if self.grid is not None:
            out["grid"] = self.grid.to_json()
        if self.body is not None:
            out["body"] = self.body
        return out


@dataclass(frozen=True)
class Bundle:
    schema: str
    config_hash: str
    content_hash: str
    planner_version: str
    hyperparameters: dict[str, Any]
    demos_per_robot: int
    robots: dict[str, RobotStimuli]
    #: what ``planner generate`` warned about (None in schema 1, which had no such entry)
    warnings: tuple[str, ...] | None = None

    @classmethod
    def from_json(cls, data: Any) -> Bundle:
        """Parse and check a bundle's JSON; raises :class:`BundleError` saying where."""
        _require(isinstance(data, Mapping), "top level", "expected an object")
        schema = data.get("schema")
        _require(schema in SCHEMAS, "schema", f"expected {SCHEMA!r} (or {LEGACY_SCHEMA!r})")
        assert isinstance(schema, str)
        for key in ("content_hash", "config_hash", "planner_version"):
            _require(isinstance(data.get(key), str) and data[key] != "", key, "missing")
        demos_per_robot = data.get("demos_per_robot")
        _require(
            isinstance(demos_per_robot, int) and demos_per_robot > 0,
            "demos_per_robot",
            "expected a positive integer",
        )
        assert isinstance(demos_per_robot, int)
        robots = data.get("robots")
        _require(isinstance(robots, Mapping) and len(robots) > 0, "robots", "expected robots")
        assert isinstance(robots, Mapping)
        warnings = data.get("warnings")
        if schema != LEGACY_SCHEMA:
            _require(
                isinstance(warnings, list) and all(isinstance(w, str) for w in warnings),
                "warnings",
                "expected a list of texts",
            )
        return cls(
            schema=schema,
            config_hash=data["config_hash"],
            content_hash=data["content_hash"],
            planner_version=data["planner_version"],
            hyperparameters=dict(data.get("hyperparameters") or {}),
            demos_per_robot=demos_per_robot,
            robots={
                str(name): RobotStimuli.from_json(str(name), robot, demos_per_robot, schema)
                for name, robot in robots.items()
            },
            warnings=None if schema == LEGACY_SCHEMA else tuple(warnings or ()),
        )

    def to_json(self) -> dict[str, Any]:
        return {
            "schema": self.schema,
            "config_hash": self.config_hash,
            "content_hash": self.content_hash,
            "planner_version": self.planner_version,
            "hyperparameters": self.hyperparameters,
            "demos_per_robot": self.demos_per_robot,
            "robots": {name: robot.to_json() for name, robot in self.robots.items()},
            **({} if self.warnings is None else {"warnings": list(self.warnings)}),
        }

    def verify(self) -> None:
        """Check the bundle again (``from_json`` already did when it was read)."""
        Bundle.from_json(self.to_json())

    def hyperparameter(self, section: str) -> dict[str, Any]:
        """One section of the planner config the bundle was planned with (``{}`` if none)."""
        value = self.hyperparameters.get(section)
        return dict(value) if isinstance(value, Mapping) else {}
