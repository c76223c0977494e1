"""Planner configuration: one dataclass tree, loaded from a versioned JSON file.

``planner/configs/tuned-v1.json`` (written by ``python -m planner tune`` from the
untuned base ``default.json``) is the default; ``generate --config FILE``
replaces it. ``overrides`` holds per-robot replacements of any section, e.g.
``{"C": {"remp": {"alpha": 2.0}}}``; :meth:`Config.for_robot` applies them. A config
whose belief was fitted to a study's answers (``python -m app fit-human --write-config``)
records where it came from in ``fitted_from``.
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, get_args, get_origin, get_type_hints

from planner import PlannerError
from planner.belief import BeliefModel, make_model
from planner.remp import RempParams
from planner.stimuli import CONDITIONS

DEFAULT_CONFIG = Path(__file__).parent / "configs" / "tuned-v1.json"  # the grid search's winner


@dataclass(frozen=True)
class TaskPlanParams:
    n_starts: int = 3  # |S|
    n_targets: int = 8  # |G|
    a1: float = 0.3  # S: ||q - q_neutral|| < a1 (rad)
    a2: float = 0.25  # G: farther than a2 * workspace width from every ee(q), q in S
    target_margin: float = 0.02  # targets this far (x workspace width) inside f's boundary
    selector: str = "greedy"  # greedy | fixed_t (Algorithm 3) | incremental (Algorithm 2)
    budget: int = 20000  # most search-tree nodes (REMP solves) Algorithms 2/3 may use
    epsilon: float = 1.0  # Algorithm 2 stops when sigma_{t-1} - sigma_t < epsilon
    max_demos: int = 10  # Algorithm 2's cap on T


@dataclass(frozen=True)
class TraversalParams:
    seed: int = 2022  # the pool's base seed: draw k of the pool has seed seed + k
    n_seeds: int = 100  # reference draws (seeds 0..n_seeds-1): simulated_iou_mean / _se
    reached_radius: float = 0.1  # x workspace width: a waypoint within this of a path is reached


@dataclass(frozen=True)
class AnimationParams:
    fps: int = 30
    speed: float = 0.35  # end-effector path length per second, in workspace widths
    min_duration: float = 2.0  # s
    max_duration: float = 6.0  # s


@dataclass(frozen=True)
class HumanParams:
    """The simulated participant in the game (planner.human); not tuned."""

    temperature: float = 0.5  # Boltzmann temperature, in reward units


@dataclass(frozen=True)
class GroundTruthParams:
    resolution: dict[str, float] = field(
        default_factory=lambda: {"A": 0.005, "B": 0.005, "C": 0.025}
    )

    def for_robot(self, robot: Any) -> float:
        """The grid spacing (m) for ``robot`` (a :class:`planner.robot.Robot`): the
        config's entry for its name, else the robot file's ``ground_truth.resolution``
        (an imported robot's, ``robot import --workspace``)."""
        if robot.name in self.resolution:
            return float(self.resolution[robot.name])
        own = (robot.data.get("ground_truth") or {}).get("resolution")
        if own is None:
            raise PlannerError(
                f"robot {robot.name}: no ground_truth.resolution in the config "
                f"(it has {sorted(self.resolution)}) nor in its robot file"
            )
        return float(own)


@dataclass(frozen=True)
class Config:
    version: str = "0"
    # the robot files planned: names (robots/*.json) or robot file paths
    robots: tuple[str, ...] = ("A", "B", "C")
    conditions: tuple[str, ...] = CONDITIONS
    demos_per_robot: int = 4
    # traversal draws in the bundle's pool (docs/protocol.md, section 10); each traversal
    # participant is given one of them per robot
    traversal_draws: int = 8
    seed: int = 0
    workers: int = 2
    belief: BeliefModel = field(default_factory=BeliefModel)
    remp: RempParams = field(default_factory=RempParams)
    taskplan: TaskPlanParams = field(default_factory=TaskPlanParams)
    traversal: TraversalParams = field(default_factory=TraversalParams)
    animation: AnimationParams = field(default_factory=AnimationParams)
    ground_truth: GroundTruthParams = field(default_factory=GroundTruthParams)
    human: HumanParams = field(default_factory=HumanParams)
    overrides: dict[str, dict[str, dict[str, Any]]] = field(default_factory=dict)
    tuned_from: dict[str, Any] = field(default_factory=dict)  # provenance (planner.tune)
    # provenance of a belief fitted to a study's answers (planner.humanfit.fitted_config)
    fitted_from: dict[str, Any] = field(default_factory=dict)

    def for_robot(self, name: str) -> Config:
        """This config with the robot's overrides applied (and no overrides left).

        ``name``: a robot's name or a robot file's path (a ``robots`` entry; its
        overrides are under the robot's name)."""
        raw = self.to_dict()
        for section, values in self.overrides.get(robot_name(name), {}).items():
            if section not in raw or not isinstance(raw[section], dict):
                raise PlannerError(f"overrides.{name}: unknown section {section!r}")
            raw[section].update(values)
        raw["overrides"] = {}
        return from_dict(raw)

    def to_dict(self) -> dict[str, Any]:
        out = dataclasses.asdict(self)
        out["robots"] = list(self.robots)
        out["conditions"] = list(self.conditions)
        if self.belief.KIND != "mixture":  # the default kind is left out (hashes unchanged)
            out["belief"]["kind"] = self.belief.KIND
        if not self.fitted_from:  # left out unless fitted (hashes unchanged)
            del out["fitted_from"]
        return copy.deepcopy(out)

    def canonical_json(self) -> str:
        return canonical_json(self.to_dict())

    def hash(self) -> str:
        return hashlib.sha256(self.canonical_json().encode()).hexdigest()


SECTIONS = {
    "belief": BeliefModel,
    "remp": RempParams,
    "taskplan": TaskPlanParams,
    "traversal": TraversalParams,
    "animation": AnimationParams,
    "ground_truth": GroundTruthParams,
    "human": HumanParams,
}


def _number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def _type_error(hint: Any, value: Any) -> str | None:
    """What is wrong with ``value`` for a field annotated ``hint`` (None: nothing)."""
    origin, args = get_origin(hint), get_args(hint)
    if hint is bool:
        ok, want = isinstance(value, bool), "true or false"
    elif hint is int:
        ok, want = isinstance(value, int) and not isinstance(value, bool), "an integer"
    elif hint is float:
        ok, want = _number(value), "a number"
    elif hint is str:
        ok, want = isinstance(value, str), "a string"
    elif origin is tuple and args[:1] == (str,):
        ok = isinstance(value, list | tuple) and all(isinstance(v, str) for v in value)
        want = "a list of strings"
    elif origin is dict and args == (str, float):
        ok = isinstance(value, dict) and all(_number(v) for v in value.values())
        want = "an object of numbers"
    elif origin is dict:
        ok, want = isinstance(value, dict), "an object"
    else:
        return None
    return None if ok else f"expected {want}, got {value!r}"


def robot_name(entry: str) -> str:
    """The robot's name for a ``robots`` entry: a name, or a robot file's path (one with a
    suffix, as :func:`planner.robot.load_robot` reads it), whose ``name`` it is."""
    if not Path(entry).suffix:
        return entry
    from planner.robot import load_robot

    return load_robot(entry).name


def _checked(cls: type, values: dict[str, Any], where: str) -> dict[str, Any]:
    """``values`` for ``cls``, refused with the field's name when a field is unknown or
    of the wrong type (``{"taskplan": {"n_starts": "three"}}`` would fail later, deep in
    the planner, or not at all)."""
    if not isinstance(values, dict):
        raise PlannerError(f"config {where}: expected an object, got {values!r}")
    known = {f.name for f in dataclasses.fields(cls)}
    unknown = set(values) - known
    if unknown:
        raise PlannerError(f"config {where}: unknown field(s) {sorted(unknown)}")
    hints = get_type_hints(cls)
    for name, value in values.items():
        problem = _type_error(hints[name], value)
        if problem is not None:
            field_name = name if where == "top level" else f"{where}.{name}"
            raise PlannerError(f"config {field_name}: {problem}")
    return values


def _build(cls: type, values: dict[str, Any], where: str) -> Any:
    return cls(**_checked(cls, values, where))


def from_dict(raw: dict[str, Any]) -> Config:
    """Build a :class:`Config` from a plain dict (missing fields take defaults)."""
    raw = copy.deepcopy(raw)
    kwargs: dict[str, Any] = {}
    for key, value in raw.items():
        if key == "belief":
            values = dict(value)
            kind = str(values.pop("kind", "mixture"))
            try:
                kwargs[key] = make_model(kind, **_checked(BeliefModel, values, key))
            except ValueError as exc:
                raise PlannerError(f"config belief: {exc}") from None
        elif key in SECTIONS:
            kwargs[key] = _build(SECTIONS[key], value, key)
        elif key in ("robots", "conditions"):
            problem = _type_error(tuple[str, ...], value)
            if problem is not None:
                raise PlannerError(f"config {key}: {problem}")
            kwargs[key] = tuple(value)
        else:
            kwargs[key] = value
    cfg = _build(Config, kwargs, "top level")
    bad = set(cfg.conditions) - set(CONDITIONS)
    if bad:
        raise PlannerError(f"config conditions: unknown {sorted(bad)}")
    draws = cfg.traversal_draws
    if isinstance(draws, bool) or not isinstance(draws, int) or draws < 1:
        raise PlannerError(f"config traversal_draws: expected an integer >= 1, got {draws!r}")
    if cfg.taskplan.selector not in ("greedy", "fixed_t", "incremental"):
        raise PlannerError(
            f"config taskplan.selector: expected greedy|fixed_t|incremental, "
            f"got {cfg.taskplan.selector!r}"
        )
    return cfg


def load_config(path: str | Path | None = None) -> Config:
    """Load a config file (default: :data:`DEFAULT_CONFIG`, the tuned config)."""
    path = Path(path) if path is not None else DEFAULT_CONFIG
    try:
        raw = json.loads(path.read_text())
    except FileNotFoundError:
        raise PlannerError(f"config file not found: {path}") from None
    except json.JSONDecodeError as exc:
        raise PlannerError(f"config file {path} is not valid JSON: {exc}") from None
    if "version" not in raw:
        raise PlannerError(f"config file {path} has no 'version' field")
    return from_dict(raw)


def canonical_json(value: Any) -> str:
    """Sorted keys, no whitespace, no NaN: the form every hash is taken of."""
    return json.dumps(value, sort_keys=True, separators=(",", ":"), allow_nan=False)
