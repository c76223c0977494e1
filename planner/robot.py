"""Robot models loaded from data files, with one kinematic description.

A robot file (``planner/robots/*.json``) holds a serial chain: each element is
a joint (``revolute``, ``continuous``, ``prismatic`` held at ``fixed_value``, or
``fixed``) with its URDF origin (translation, and an ``rpy`` rotation, zero when
absent) and axis. A file may also name ``points`` fixed in a chain element's frame
(``{"name", "frame", "offset"}``, the frame after that element's own motion; an
imported robot's moving collision shapes end at them): their base-frame positions
follow the chain elements' in :meth:`Robot.points_np` and :meth:`Robot.points_ca`.
Forward
kinematics is written once, in :func:`chain_frames`, against an array
namespace (NumPy or CasADi), so the NumPy and the CasADi models cannot drift
apart.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import casadi as ca
import numpy as np

from planner import PlannerError

ROBOTS_DIR = Path(__file__).parent / "robots"
MOVING_TYPES = ("revolute", "continuous")
APPROACHES = ("horizontal", "down")


@dataclass(frozen=True)
class ChainElement:
    """One element of a serial chain (URDF joint with rpy = 0)."""

    name: str
    type: str
    origin: tuple[float, float, float]
    axis: tuple[float, float, float] = (0.0, 0.0, 1.0)
    limits: tuple[float | None, float | None] = (None, None)
    fixed_value: float = 0.0
    rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class AttachedPoint:
    """A point fixed in the frame of chain element ``index`` (after its own motion)."""

    name: str
    index: int
    offset: tuple[float, float, float]


@dataclass(frozen=True)
class Robot:
    """A robot description: kinematics, limits, workspace and study objects."""

    name: str
    kind: str
    path: Path
    sha256: str
    data: dict[str, Any] = field(repr=False)
    chain: tuple[ChainElement, ...] = field(repr=False)
    attached: tuple[AttachedPoint, ...] = field(repr=False, default=())

    # -- description -----------------------------------------------------
    @property
    def joints(self) -> list[ChainElement]:
        return [el for el in self.chain if el.type in MOVING_TYPES]

    @property
    def joint_names(self) -> list[str]:
        return [el.name for el in self.joints]

    @property
    def n_q(self) -> int:
        return len(self.joints)

    @property
    def joint_limits(self) -> list[tuple[float | None, float | None]]:
        """Per joint ``(lo, hi)``; ``None`` for an unbounded continuous joint."""
        return [el.limits for el in self.joints]

    def limit_arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper bounds of shape (n_q,), +-inf where unbounded."""
        lo = np.array([-np.inf if a is None else a for a, _ in self.joint_limits])
        hi = np.array([np.inf if b is None else b for _, b in self.joint_limits])
        return lo, hi

    @property
    def neutral_q(self) -> np.ndarray:
        return np.asarray(self.data["neutral_q"], dtype=float)

    @property
    def space(self) -> str:
        """``"2d"`` (the default: a rectangle on the table, seen from above) or ``"3d"``
        (``workspace.space = "3d"``: a box above the table, the hand free in it)."""
        return str(self.data["workspace"].get("space", "2d"))

    @property
    def is_3d(self) -> bool:
        return self.space == "3d"

    @property
    def dims(self) -> int:
        """Coordinates of a workspace point: 2 (x, y on the plane) or 3 (x, y, z)."""
        return 3 if self.is_3d else 2

    @property
    def axes(self) -> tuple[str, ...]:
        """The workspace's coordinate names: ``("x", "y")`` or ``("x", "y", "z")``."""
        return ("x", "y", "z")[: self.dims]

    @property
    def workspace(self) -> dict[str, list[float]]:
        """The workspace's range on each of :attr:`axes` (m), ``{"x": [lo, hi], ...}``."""
        return {k: list(self.data["workspace"][k]) for k in self.axes}

    @property
    def workspace_scale(self) -> float:
        """Width of the workspace rectangle (m): the unit the human model measures in."""
        x = self.data["workspace"]["x"]
        return float(x[1] - x[0])

    @property
    def links(self) -> list[dict[str, Any]]:
        return [dict(link) for link in self.data["links"]]

    @property
    def objects(self) -> list[dict[str, Any]]:
        return [dict(o) for o in self.data["objects"]]

    @property
    def point_names(self) -> list[str]:
        """Names of the rows of :meth:`points_np`: the chain elements, then the points."""
        return [el.name for el in self.chain] + [p.name for p in self.attached]

    @property
    def tool_index(self) -> int:
        """Row of the tool (the last chain element) in :meth:`points_np`."""
        return len(self.chain) - 1

    @property
    def display_indices(self) -> list[int]:
        names = [el.name for el in self.chain]
        return [names.index(n) for n in self.data["display_points"]]

    @property
    def tool_plane_z(self) -> float | None:
        plane = self.data.get("tool_plane")
        return None if plane is None else float(plane["z"])

    @property
    def constrained(self) -> bool:
        """Configurations are constrained beyond the joint limits (:mod:`planner.constraints`):
        a robot on a plane, or a robot in 3D (clear of its table and its own body)."""
        return self.on_plane or (self.is_3d and "collision" in self.data)

    @property
    def on_plane(self) -> bool:
        """The tool is held on the horizontal plane ``tool_plane.z`` with its approach
        constrained (the PR2, or an imported arm given a plane): the configuration
        constraints of :mod:`planner.constraints` apply and IK gives the ground truth."""
        return self.kind != "planar" and self.tool_plane_z is not None

    @property
    def approach(self) -> tuple[str, int]:
        """``(mode, k)``: the tool frame's axis ``k`` (0, 1, 2: x, y, z) is held
        ``"horizontal"`` (no vertical component: the PR2's x-axis, the default) or
        ``"down"`` (along -z: an arm reaching down onto a table, the Panda's z-axis),
        from ``tool_plane.approach`` and ``tool_plane.tool_axis``."""
        plane = self.data.get("tool_plane") or {}
        mode = str(plane.get("approach", "horizontal"))
        if mode not in APPROACHES:
            raise PlannerError(
                f"robot {self.name}: tool_plane.approach {mode!r} not in {APPROACHES}"
            )
        axis = str(plane.get("tool_axis", "x" if mode == "horizontal" else "z"))
        if axis not in ("x", "y", "z"):
            raise PlannerError(f"robot {self.name}: tool_plane.tool_axis {axis!r} not x, y or z")
        return mode, "xyz".index(axis)

    def base_xy(self, point: np.ndarray) -> np.ndarray:
        """The base frame's (x, y) under a workspace point (dims,)."""
        m = np.asarray(self.data["workspace_from_base"], dtype=float)
        d = np.asarray(point, dtype=float) - np.asarray(self.data["workspace_origin"], dtype=float)
        if self.is_3d:
            return np.linalg.solve(m, d)[:2]
        return np.linalg.solve(m[:, :2], d)

    # -- kinematics ------------------------------------------------------
    def frames_np(self, q: np.ndarray) -> tuple[list[list[Any]], list[list[Any]]]:
        """Positions of every chain element and the tool rotation (NumPy).

        ``q`` of shape (n_q,) or (M, n_q); entries broadcast over the leading axis.
        """
        q = np.asarray(q, dtype=float)
        if q.shape[-1] != self.n_q:
            raise ValueError(f"q: expected shape (..., {self.n_q}), got {q.shape}")
        cols = [q[..., i] for i in range(self.n_q)]
        return chain_frames(NUMPY, self.chain, cols, self.attached)

    def points_np(self, q: np.ndarray) -> np.ndarray:
        """Base-frame positions of every chain element (then of the attached points),
        shape (..., n_elements + n_points, 3)."""
        q = np.asarray(q, dtype=float)
        pts, _ = self.frames_np(q)
        lead = q.shape[:-1]
        return np.stack(
            [np.stack([np.broadcast_to(np.asarray(c, float), lead) for c in p], -1) for p in pts],
            axis=-2,
        )

    def to_workspace(self, p: np.ndarray) -> np.ndarray:
        """Map base-frame points (..., 3) to workspace points (..., dims)."""
        m = np.asarray(self.data["workspace_from_base"], dtype=float)
        return np.asarray(p) @ m.T + np.asarray(self.data["workspace_origin"], dtype=float)

    def ee_np(self, q: np.ndarray) -> np.ndarray:
        """Tool position in the workspace, shape (..., dims) for q of shape (..., n_q)."""
        return self.to_workspace(self.points_np(q)[..., self.tool_index, :])

    def display_np(self, q: np.ndarray) -> np.ndarray:
        """Display joints (base to tool) in the workspace, shape (..., n_display, dims)."""
        return self.to_workspace(self.points_np(q)[..., self.display_indices, :])

    def frames_ca(self, q: ca.SX | ca.MX) -> tuple[list[list[Any]], list[list[Any]]]:
        """CasADi version of :meth:`frames_np` for a column ``q`` of length n_q."""
        if q.shape != (self.n_q, 1):
            raise ValueError(f"q: expected shape ({self.n_q}, 1), got {q.shape}")
        return chain_frames(CASADI, self.chain, [q[i] for i in range(self.n_q)], self.attached)

    def points_ca(self, q: ca.SX | ca.MX) -> list[Any]:
        """Base-frame positions of every chain element as CasADi 3-vectors."""
        pts, _ = self.frames_ca(q)
        return [ca.vertcat(*p) for p in pts]

    def ee_ca(self, q: ca.SX | ca.MX) -> Any:
        """Tool position in the workspace as a CasADi vector of length dims."""
        m = np.asarray(self.data["workspace_from_base"], dtype=float)
        o = np.asarray(self.data["workspace_origin"], dtype=float)
        return ca.mtimes(ca.DM(m), self.points_ca(q)[self.tool_index]) + ca.DM(o)

    def ee_function(self) -> ca.Function:
        q = ca.SX.sym("q", self.n_q)
        return ca.Function("ee", [q], [self.ee_ca(q)])


def _mul(a: Any, b: Any) -> Any:
    # Skip exact zeros and ones so the NumPy and SX graphs stay small.
    if isinstance(a, float) and a == 0.0 or isinstance(b, float) and b == 0.0:
        return 0.0
    if isinstance(a, float) and a == 1.0:
        return b
    if isinstance(b, float) and b == 1.0:
        return a
    return a * b


def _add(a: Any, b: Any) -> Any:
    if isinstance(a, float) and a == 0.0:
        return b
    if isinstance(b, float) and b == 0.0:
        return a
    return a + b


def _matmul(r: list[list[Any]], s: list[list[Any]]) -> list[list[Any]]:
    out = []
    for i in range(3):
        row = []
        for j in range(3):
            acc: Any = 0.0
            for k in range(3):
                acc = _add(acc, _mul(r[i][k], s[k][j]))
            row.append(acc)
        out.append(row)
    return out


def _matvec(r: list[list[Any]], v: tuple[float, ...] | list[Any]) -> list[Any]:
    out = []
    for i in range(3):
        acc: Any = 0.0
        for k in range(3):
            acc = _add(acc, _mul(r[i][k], float(v[k]) if isinstance(v[k], int) else v[k]))
        out.append(acc)
    return out


def _axis_rotation(xp: Any, axis: tuple[float, float, float], angle: Any) -> list[list[Any]]:
    """Rodrigues' rotation c I + s [k]x + (1 - c) k k^T about a unit axis k."""
    k = [float(a) for a in axis]
    c, s = xp.cos(angle), xp.sin(angle)
    one_minus_c = 1.0 - c
    skew = [[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]]
    rows = []
    for i in range(3):
        row = []
        for j in range(3):
            entry = _add(_mul(k[i] * k[j], one_minus_c), _mul(skew[i][j], s))
            if i == j:
                entry = _add(entry, c)
            row.append(entry)
        rows.append(row)
    return rows


def rpy_matrix(rpy: tuple[float, float, float] | list[float]) -> list[list[float]]:
    """URDF's fixed-axis roll-pitch-yaw rotation Rz(yaw) Ry(pitch) Rx(roll)."""
    r, p, y = (float(v) for v in rpy)
    cr, sr, cp, sp, cy, sy = (
        math.cos(r),
        math.sin(r),
        math.cos(p),
        math.sin(p),
        math.cos(y),
        math.sin(y),
    )
    return [
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ]


def chain_frames(
    xp: Any,
    chain: tuple[ChainElement, ...],
    q: list[Any],
    attached: tuple[AttachedPoint, ...] = (),
) -> tuple[list[list[Any]], list[list[Any]]]:
    """Forward kinematics of a serial chain, generic over the array namespace.

    ``xp`` provides ``cos`` and ``sin`` (NumPy or CasADi); ``q`` is a list of
    n_q scalars (floats, arrays of one shape, or CasADi scalars). Returns the
    base-frame position (list of 3 scalars) of every chain element, taken
    after its origin offset and before its own rotation (then, for each
    ``attached`` point, its position in the frame after its element's motion),
    and the rotation of the last frame (3 x 3 nested lists).
    """
    rot: list[list[Any]] = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
    pos: list[Any] = [0.0, 0.0, 0.0]
    points = []
    extra: list[list[Any]] = [[] for _ in attached]
    i = 0
    for index, el in enumerate(chain):
        offset = _matvec(rot, el.origin)
        pos = [_add(p, o) for p, o in zip(pos, offset, strict=True)]
        points.append(list(pos))
        if any(el.rpy):
            rot = _matmul(rot, rpy_matrix(el.rpy))
        if el.type in MOVING_TYPES:
            rot = _matmul(rot, _axis_rotation(xp, el.axis, q[i]))
            i += 1
        elif el.type == "prismatic":
            slide = _matvec(rot, tuple(a * el.fixed_value for a in el.axis))
            pos = [_add(p, o) for p, o in zip(pos, slide, strict=True)]
            points[-1] = list(pos)
        elif el.type != "fixed":
            raise PlannerError(f"chain element {el.name!r}: unknown type {el.type!r}")
        for k, point in enumerate(attached):
            if point.index == index:
                at = _matvec(rot, point.offset)
                extra[k] = [_add(p, o) for p, o in zip(pos, at, strict=True)]
    if i != len(q):
        raise ValueError(f"q: expected {i} joint values, got {len(q)}")
    return points + extra, rot


NUMPY = SimpleNamespace(cos=np.cos, sin=np.sin)
CASADI = SimpleNamespace(cos=ca.cos, sin=ca.sin)


def _parse_chain(raw: list[dict[str, Any]]) -> tuple[ChainElement, ...]:
    out = []
    for el in raw:
        limits = el.get("limits") or [None, None]
        out.append(
            ChainElement(
                name=el["name"],
                type=el["type"],
                origin=tuple(float(v) for v in el["origin"]),  # type: ignore[arg-type]
                axis=tuple(float(v) for v in el.get("axis", (0, 0, 1))),  # type: ignore[arg-type]
                limits=(
                    None if limits[0] is None else float(limits[0]),
                    None if limits[1] is None else float(limits[1]),
                ),
                fixed_value=float(el.get("fixed_value", 0.0)),
                rpy=tuple(float(v) for v in el.get("rpy", (0, 0, 0))),  # type: ignore[arg-type]
            )
        )
    return tuple(out)


def _parse_points(raw: list[dict[str, Any]], chain: tuple[ChainElement, ...]):
    names = [el.name for el in chain]
    out = []
    for p in raw:
        if p["frame"] not in names:
            raise PlannerError(f"point {p['name']!r}: no chain element {p['frame']!r}")
        offset = tuple(float(v) for v in p["offset"])
        out.append(AttachedPoint(p["name"], names.index(p["frame"]), offset))  # type: ignore[arg-type]
    return tuple(out)


def robot_names() -> list[str]:
    return sorted(p.stem for p in ROBOTS_DIR.glob("*.json"))


def load_robot(name_or_path: str | Path) -> Robot:
    """Load a robot by name (``"A"``) from ``planner/robots`` or from a file path."""
    path = Path(name_or_path)
    if not path.suffix:
        path = ROBOTS_DIR / f"{name_or_path}.json"
    if not path.is_file():
        raise PlannerError(f"robot file not found: {path} (known: {', '.join(robot_names())})")
    raw_bytes = path.read_bytes()
    return robot_from_data(json.loads(raw_bytes), path, hashlib.sha256(raw_bytes).hexdigest())


def robot_from_data(data: dict[str, Any], path: Path, sha256: str | None = None) -> Robot:
    """A :class:`Robot` from a robot file's contents (``sha256`` by default that of
    their JSON text: a robot not yet written, as ``robot import`` checks it)."""
    if sha256 is None:
        sha256 = hashlib.sha256(json.dumps(data, sort_keys=True).encode()).hexdigest()
    chain = _parse_chain(data["chain"])
    robot = Robot(
        name=data["name"],
        kind=data["kind"],
        path=Path(path),
        sha256=sha256,
        data=data,
        chain=chain,
        attached=_parse_points(data.get("points", []), chain),
    )
    _check_space(robot)
    if robot.neutral_q.shape != (robot.n_q,):
        raise PlannerError(
            f"robot {robot.name}: neutral_q expected shape ({robot.n_q},), "
            f"got {robot.neutral_q.shape}"
        )
    return robot


def _check_space(robot: Robot) -> None:
    """A robot file's workspace is consistent with its space (2D or 3D)."""
    ws = robot.data.get("workspace")
    if not isinstance(ws, dict):
        raise PlannerError(f"robot {robot.name}: workspace expected an object with x and y")
    space = ws.get("space", "2d")
    if space not in ("2d", "3d"):
        raise PlannerError(f"robot {robot.name}: workspace.space {space!r} is not '2d' or '3d'")
    for key in robot.axes:
        r = ws.get(key)
        if not (isinstance(r, list) and len(r) == 2 and float(r[0]) < float(r[1])):
            raise PlannerError(
                f"robot {robot.name}: workspace.{key} expected [lo, hi] with lo < hi, got {r!r}"
            )
    m = np.asarray(robot.data["workspace_from_base"], dtype=float)
    o = np.asarray(robot.data["workspace_origin"], dtype=float)
    if m.shape != (robot.dims, 3) or o.shape != (robot.dims,):
        raise PlannerError(
            f"robot {robot.name}: a {space} workspace needs workspace_from_base of shape "
            f"({robot.dims}, 3) and workspace_origin of length {robot.dims}, got "
            f"{m.shape} and {o.shape}"
        )
    if not robot.is_3d:
        return
    if robot.kind == "planar":
        raise PlannerError(f"robot {robot.name}: a planar arm has no 3D workspace")
    if "tool_plane" in robot.data:
        raise PlannerError(
            f"robot {robot.name}: workspace.space '3d' leaves the hand free in 3D, but the "
            "file holds it on a plane (tool_plane): remove one of them"
        )
    if abs(np.linalg.det(m)) < 1e-9:
        raise PlannerError(f"robot {robot.name}: workspace_from_base is singular")
    for obj in robot.data.get("objects", []):
        if not isinstance(obj.get("z"), (int, float)):
            raise PlannerError(
                f"robot {robot.name}: object {obj.get('id')!r} needs a height z in a 3D workspace"
            )
    grid = robot.data.get("query_grid", {})
    if int(grid.get("nz", 0)) < 3:
        raise PlannerError(
            f"robot {robot.name}: a 3D workspace needs query points at >= 3 heights "
            f"(query_grid.nz), got {grid.get('nz')!r}"
        )
