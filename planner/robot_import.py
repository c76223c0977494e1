"""A robot file from a URDF: ``python -m planner robot import URDF --base LINK --tip LINK``.

The importer reads the URDF with yourdfpy (``calib[robots]``) and writes the robot file
format of :mod:`planner.robot`:

- the chain: the URDF joints from ``--base`` down to ``--tip``, with their origins
  (translation and ``rpy``), axes and limits: the soft limits of a
  ``<safety_controller>`` (what the PR2's controllers enforce), otherwise ``<limit>``;
  continuous joints unbounded. Fixed joints with an identity origin are left out (they
  do not move a frame), except the tip's. A joint held with ``--fixed NAME=VALUE``
  stays at that value: a prismatic joint as ``fixed_value`` (the planner moves only
  revolute and continuous joints), a revolute one folded into a ``fixed`` element's
  rotation.
- the collision model (:mod:`planner.body`'s generic form): every link with collision
  geometry (meshes through :mod:`planner.meshes`, boxes, cylinders, spheres) bounded by
  one capsule along its principal axis, or a sphere when that is smaller, containing
  every vertex. Links that move with the chain become ``arm_links`` between two
  ``points`` fixed in their chain element's frame; the others (the fixed body) are
  base-frame ``body`` shapes, placed with the off-chain joints at their ``--fixed``
  values (mimic joints following) or zero.

What a URDF does not say is left to the caller (docs/planner.md, "A robot from its
URDF"): the base, the tip, the joints held, the tool plane (``--plane``), the
workspace and the objects.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from planner import PlannerError
from planner.meshes import MeshError, enclosing_radius, mesh_vertices, primitive_vertices

CLEARANCE = 0.01  # m, the gap every collision check demands (as C's)
IDENTITY_TOL = 1e-12


class RobotImportError(PlannerError):
    """A URDF, or a choice of base, tip, held joints or plane, the importer cannot use."""


@dataclass(frozen=True)
class Chain:
    """The imported chain: the robot file's elements and, per URDF link on the chain,
    the index of the element whose frame it is (-1: the base frame)."""

    elements: list[dict[str, Any]]
    link_frame: dict[str, int]
    first_moving: int


# -- small geometry -------------------------------------------------------------------------
def _axis_matrix(axis: np.ndarray, angle: float) -> np.ndarray:
    k = axis / np.linalg.norm(axis)
    skew = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.cos(angle) * np.eye(3) + np.sin(angle) * skew + (1 - np.cos(angle)) * np.outer(k, k)


def _rpy(rot: np.ndarray) -> list[float]:
    """URDF roll-pitch-yaw of a rotation matrix (R = Rz(y) Ry(p) Rx(r))."""
    roll = math.atan2(rot[2, 1], rot[2, 2])
    pitch = math.atan2(-rot[2, 0], math.hypot(rot[2, 1], rot[2, 2]))
    yaw = math.atan2(rot[1, 0], rot[0, 0])
    return [v + 0.0 for v in (roll, pitch, yaw)]  # + 0.0: no -0.0


def _motion(joint: Any, value: float) -> np.ndarray:
    t = np.eye(4)
    axis = np.asarray(joint.axis if joint.axis is not None else (1.0, 0.0, 0.0), float)
    if joint.type in ("revolute", "continuous"):
        t[:3, :3] = _axis_matrix(axis, value)
    elif joint.type == "prismatic":
        t[:3, 3] = axis * value
    return t


def _origin(joint: Any) -> np.ndarray:
    return np.eye(4) if joint.origin is None else np.asarray(joint.origin, float)


def _vec(v: Any) -> list[float]:
    return [float(x) + 0.0 for x in v]


# -- reading --------------------------------------------------------------------------------
def load_urdf(path: Path) -> Any:
    """The URDF as a yourdfpy model (meshes not loaded: :mod:`planner.meshes` reads them)."""
    try:
        import yourdfpy
    except ImportError as exc:  # pragma: no cover - the robots extra is not installed
        raise RobotImportError(
            "reading a URDF needs yourdfpy: pip install 'calib[robots]'"
        ) from exc
    if not Path(path).is_file():
        raise RobotImportError(f"URDF {path}: no such file")
    # well-formed XML first: yourdfpy recovers from a broken file (and logs it)
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as exc:
        raise RobotImportError(f"URDF {path} does not parse: {exc}") from exc
    if root.tag != "robot":
        raise RobotImportError(f"URDF {path} does not parse: root <{root.tag}>, not <robot>")
    try:
        model = yourdfpy.URDF.load(
            str(path),
            build_scene_graph=False,
            build_collision_scene_graph=False,
            load_meshes=False,
            load_collision_meshes=False,
        )
    except Exception as exc:  # lxml, yourdfpy's own and ValueErrors alike
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise RobotImportError(f"URDF {path} does not parse: {first}") from exc
    if not model.link_map:
        raise RobotImportError(f"URDF {path} does not parse: no <link> elements")
    return model


def joint_limits(joint: Any) -> tuple[float | None, float | None]:
    """The soft limits of the joint's safety controller, else its ``<limit>``; continuous
    joints unbounded."""
    if joint.type == "continuous":
        return None, None
    sc, limit = joint.safety_controller, joint.limit
    lo = hi = None
    if limit is not None:
        lo, hi = limit.lower, limit.upper
    if sc is not None:
        lo = sc.soft_lower_limit if sc.soft_lower_limit is not None else lo
        hi = sc.soft_upper_limit if sc.soft_upper_limit is not None else hi
    if lo is None or hi is None:
        raise RobotImportError(f"joint {joint.name!r} ({joint.type}) has no lower/upper limit")
    return float(lo), float(hi)


def _check_fixed(model: Any, fixed: dict[str, float]) -> None:
    for name, value in fixed.items():
        joint = model.joint_map.get(name)
        if joint is None:
            raise RobotImportError(f"--fixed {name}: the URDF has no joint {name!r}")
        if joint.type in ("fixed", "floating", "planar"):
            raise RobotImportError(
                f"--fixed {name}: a {joint.type} joint cannot be held at a value"
            )
        if joint.type == "continuous":
            continue
        # a held joint is not moved by the planner: its range is the joint's own
        # <limit> (the PR2's tucked pose holds l_wrist_flex_joint beyond its soft limit)
        limit = joint.limit
        lo: Any = None if limit is None else limit.lower
        hi: Any = None if limit is None else limit.upper
        if lo is None or hi is None:
            lo, hi = joint_limits(joint)
        if not float(lo) - 1e-12 <= value <= float(hi) + 1e-12:
            raise RobotImportError(
                f"--fixed {name}={value:g}: outside the joint's limits [{lo:g}, {hi:g}]"
            )


def chain_path(model: Any, base: str, tip: str) -> list[Any]:
    """The URDF joints from ``base`` down to ``tip``, in order."""
    for role, link in (("--base", base), ("--tip", tip)):
        if link not in model.link_map:
            raise RobotImportError(f"{role} {link}: the URDF has no link {link!r}")
    parent_joint = {j.child: j for j in model.joint_map.values()}
    path = []
    link = tip
    while link != base:
        joint = parent_joint.get(link)
        if joint is None:
            raise RobotImportError(f"--tip {tip} is not below --base {base}")
        path.append(joint)
        link = joint.parent
    if not path:
        raise RobotImportError(f"--tip {tip} is not below --base {base}: they are one link")
    return path[::-1]


def build_chain(model: Any, base: str, tip: str, fixed: dict[str, float]) -> Chain:
    path = chain_path(model, base, tip)
    elements: list[dict[str, Any]] = []
    link_frame = {base: -1}
    first_moving = -1
    for k, joint in enumerate(path):
        origin = _origin(joint)
        xyz, rot = origin[:3, 3], origin[:3, :3]
        el: dict[str, Any] = {"name": joint.name, "type": joint.type, "origin": _vec(xyz)}
        if joint.type in ("floating", "planar"):
            raise RobotImportError(
                f"joint {joint.name!r} is {joint.type}: the planner models revolute, "
                "continuous, prismatic (held) and fixed joints only"
            )
        if joint.type not in ("revolute", "continuous", "prismatic", "fixed"):
            raise RobotImportError(f"joint {joint.name!r}: unknown type {joint.type!r}")
        axis = _vec(np.asarray(joint.axis, float) / np.linalg.norm(joint.axis))
        held = joint.name in fixed
        if joint.type != "fixed" and joint.mimic is not None and not held:
            raise RobotImportError(
                f"joint {joint.name!r} mimics {joint.mimic.joint!r}: the planner moves each "
                f"joint on its own; hold it with --fixed {joint.name}=VALUE"
            )
        if joint.type == "prismatic":
            if not held:
                raise RobotImportError(
                    f"joint {joint.name!r} is prismatic: the planner moves only revolute "
                    f"and continuous joints; hold it with --fixed {joint.name}=VALUE"
                )
            el["axis"], el["fixed_value"] = axis, float(fixed[joint.name])
        elif joint.type in ("revolute", "continuous") and held:
            # held: a fixed element whose rotation includes the joint's at its value
            rot = rot @ _axis_matrix(np.asarray(axis), float(fixed[joint.name]))
            el.update(type="fixed", axis=axis, fixed_value=float(fixed[joint.name]))
        elif joint.type in ("revolute", "continuous"):
            el["axis"] = axis
            el["limits"] = list(joint_limits(joint))
            if first_moving < 0:
                first_moving = len(elements)
        if not np.allclose(rot, np.eye(3), rtol=0.0, atol=IDENTITY_TOL):
            el["rpy"] = _rpy(rot)
        identity = el["type"] == "fixed" and "rpy" not in el and not np.any(xyz)
        if identity and k < len(path) - 1:
            link_frame[joint.child] = len(elements) - 1  # the same frame as its parent's
            continue
        elements.append(el)
        link_frame[joint.child] = len(elements) - 1
    if first_moving < 0:
        raise RobotImportError(f"no revolute or continuous joint between {base} and {tip}")
    return Chain(elements, link_frame, first_moving)


# -- link poses and shapes ------------------------------------------------------------------
def link_poses(model: Any, values: dict[str, float]) -> dict[str, np.ndarray]:
    """Every link's pose in the URDF's root frame, joints at ``values`` (mimic joints
    following their joint; others zero)."""
    children: dict[str, list[Any]] = {}
    for j in model.joint_map.values():
        children.setdefault(j.parent, []).append(j)

    def value(j: Any) -> float:
        if j.name in values:
            return float(values[j.name])
        if j.mimic is not None and j.mimic.joint in model.joint_map:
            src = value(model.joint_map[j.mimic.joint])
            return float(j.mimic.multiplier or 1.0) * src + float(j.mimic.offset or 0.0)
        return 0.0

    child_links = {j.child for j in model.joint_map.values()}
    roots = [name for name in model.link_map if name not in child_links]
    poses: dict[str, np.ndarray] = {}
    stack = [(r, np.eye(4)) for r in roots]
    while stack:
        link, pose = stack.pop()
        if link in poses:
            continue
        poses[link] = pose
        for j in children.get(link, []):
            stack.append((j.child, pose @ _origin(j) @ _motion(j, value(j))))
    return poses


def link_vertices(model: Any, urdf: Path, link: Any) -> np.ndarray | None:
    """All collision vertices (N, 3) of a link in its frame; None without geometry."""
    parts = []
    for collision in link.collisions:
        g = collision.geometry
        if g is None:
            continue
        try:
            if g.mesh is not None:
                _, v = mesh_vertices(urdf, link.name, g.mesh.filename, g.mesh.scale)
            elif g.box is not None:
                v = primitive_vertices("box", tuple(float(s) for s in g.box.size))
            elif g.cylinder is not None:
                v = primitive_vertices("cylinder", (g.cylinder.radius, g.cylinder.length))
            elif g.sphere is not None:
                v = primitive_vertices("sphere", (g.sphere.radius,))
            else:
                continue
        except MeshError as exc:
            raise RobotImportError(str(exc)) from exc
        o = np.eye(4) if collision.origin is None else np.asarray(collision.origin, float)
        parts.append(v @ o[:3, :3].T + o[:3, 3])
    return np.concatenate(parts) if parts else None


def fit_shape(vertices: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """A capsule ``(a, b, radius)`` along the vertices' principal axis, or a sphere
    (``a == b``) when its volume is smaller, containing every vertex (the radius
    :func:`planner.meshes.enclosing_radius`, rounded up to the millimetre)."""
    v = np.asarray(vertices, float)
    lo, hi = v.min(axis=0), v.max(axis=0)
    centre = (lo + hi) / 2
    sphere_r = enclosing_radius(v, centre, centre)
    best = (centre, centre, sphere_r)
    best_volume = 4 / 3 * math.pi * sphere_r**3
    if len(v) >= 2:
        mean = v.mean(axis=0)
        _, _, vt = np.linalg.svd(v - mean, full_matrices=False)
        u = vt[0]
        local = (v - mean) @ vt.T  # principal coordinates
        mid = (local.min(axis=0) + local.max(axis=0)) / 2
        line = mean + vt[1] * mid[1] + vt[2] * mid[2]  # a point on the axis line
        t = (v - line) @ u
        perp = float(np.linalg.norm(local[:, 1:] - mid[1:], axis=1).max())
        t0, t1 = float(t.min()) + perp, float(t.max()) - perp
        if t1 > t0:
            a, b = line + t0 * u, line + t1 * u
            r = enclosing_radius(v, a, b)
            volume = math.pi * r * r * float(np.linalg.norm(b - a)) + 4 / 3 * math.pi * r**3
            if volume < best_volume:
                best = (a, b, r)
    a, b, r = best
    return np.round(a, 6), np.round(b, 6), enclosing_radius(v, np.round(a, 6), np.round(b, 6))


def _touching(a0, b0, link: dict[str, Any], shape: dict[str, Any]) -> bool:
    """Whether any of the arm link's sample spheres (as :mod:`planner.body` places them)
    comes within the clearance of the body shape."""
    from planner.meshes import segment_distances

    n = int(link["samples"])
    spacing = float(np.linalg.norm(b0 - a0)) / n
    centres = np.array([a0 + (k + 0.5) / n * (b0 - a0) for k in range(n)])
    a1 = np.array(shape.get("a", shape.get("center")), float)
    b1 = np.array(shape.get("b", shape.get("center")), float)
    gap = segment_distances(centres, a1, b1) - shape["radius"] - link["radius"] - spacing / 2
    return bool(gap.min() < CLEARANCE)


# -- the whole robot file ------------------------------------------------------------------
def import_robot(
    urdf: Path,
    base: str,
    tip: str,
    fixed: dict[str, float] | None = None,
    name: str | None = None,
    plane: float | None = None,
    approach: str = "horizontal",
    tool_axis: str | None = None,
    workspace: tuple[float, float, float, float] | None = None,
    neutral_at: tuple[float, float] | None = None,
    table: float | None = None,
    objects: list[tuple[float, float]] | None = None,
) -> dict[str, Any]:
    """The robot file (a dict, as JSON writes it) of the chain ``base`` .. ``tip``.

    With a ``plane``, the tool is held on it with its ``approach``
    (:attr:`planner.robot.Robot.approach`). With a ``workspace`` too (``x0, x1, y0,
    y1``, m, on the plane) the study fields: :func:`study_fields`. A ``table`` top
    (m) keeps every moving link's end above it (:mod:`planner.body`'s table).
    """
    urdf = Path(urdf)
    fixed = dict(fixed or {})
    model = load_urdf(urdf)
    chain_path(model, base, tip)  # the links first, then the held joints
    _check_fixed(model, fixed)
    chain = build_chain(model, base, tip, fixed)
    elements = chain.elements

    from planner.robot import _parse_chain, chain_frames

    parsed = _parse_chain(elements)
    n_q = sum(el.type in ("revolute", "continuous") for el in parsed)
    lo = np.array([-np.inf if e.limits[0] is None else e.limits[0] for e in parsed if _moving(e)])
    hi = np.array([np.inf if e.limits[1] is None else e.limits[1] for e in parsed if _moving(e)])
    neutral = np.clip(np.zeros(n_q), lo, hi)

    # reach: the tip stays within the chain's length of the first moving joint
    np_ns = _np_namespace()
    pts0, _ = chain_frames(np_ns, parsed, [0.0] * n_q)
    shoulder = np.array(pts0[chain.first_moving], float)
    reach = 0.0
    for el in parsed[chain.first_moving + 1 :]:
        o = np.asarray(el.origin, float)
        if el.type == "prismatic":
            o = o + np.asarray(el.axis) * el.fixed_value
        reach += float(np.linalg.norm(o))
    if plane is not None and abs(plane - shoulder[2]) > reach:
        raise RobotImportError(
            f"--plane {plane:g}: the tip cannot reach that height: it stays within "
            f"{reach:.3f} m of {elements[chain.first_moving]['name']} at z = {shoulder[2]:.3f}, "
            f"so between z = {shoulder[2] - reach:.3f} and {shoulder[2] + reach:.3f}"
        )

    # the links' poses: chain joints at zero (and at their held values), off-chain ones
    # at --fixed or zero
    poses = link_poses(model, fixed)
    base_inv = np.linalg.inv(poses[base])
    parent_joint = {j.child: j for j in model.joint_map.values()}

    def anchor(link: str) -> tuple[int, str]:
        """The chain element whose frame carries the link (-1: the base) and the
        chain link it hangs from."""
        at = link
        while at not in chain.link_frame:
            j = parent_joint.get(at)
            if j is None:  # not below the base: part of the fixed body
                return -1, base
            at = j.parent
        return chain.link_frame[at], at

    points: list[dict[str, Any]] = []
    arm_links: list[dict[str, Any]] = []
    body: list[dict[str, Any]] = []
    moving_shapes: list[tuple[str, int, np.ndarray, np.ndarray, float]] = []
    for link in model.link_map.values():
        v = link_vertices(model, urdf, link)
        if v is None:
            continue
        frame, hung = anchor(link.name)
        if frame >= chain.first_moving:
            rel = np.linalg.inv(poses[hung]) @ poses[link.name]
            local = v @ rel[:3, :3].T + rel[:3, 3]
            a, b, r = fit_shape(local)
            frame_name = elements[frame]["name"]
            if np.array_equal(a, b):
                points.append({"name": f"{link.name}/c", "frame": frame_name, "offset": _vec(a)})
                ends = (f"{link.name}/c", f"{link.name}/c")
                samples = 1
            else:
                points.append({"name": f"{link.name}/a", "frame": frame_name, "offset": _vec(a)})
                points.append({"name": f"{link.name}/b", "frame": frame_name, "offset": _vec(b)})
                ends = (f"{link.name}/a", f"{link.name}/b")
                samples = max(1, math.ceil(float(np.linalg.norm(b - a)) / r))
            arm_links.append(
                {
                    "name": link.name,
                    "from": ends[0],
                    "to": ends[1],
                    "radius": r,
                    "start": 0.0,
                    "samples": samples,
                }
            )
            moving_shapes.append((link.name, frame, a, b, r))
        else:
            rel = base_inv @ poses[link.name]
            placed = v @ rel[:3, :3].T + rel[:3, 3]
            a, b, r = fit_shape(placed)
            if np.array_equal(a, b):
                body.append({"name": link.name, "type": "sphere", "center": _vec(a), "radius": r})
            else:
                body.append(
                    {"name": link.name, "type": "capsule", "a": _vec(a), "b": _vec(b), "radius": r}
                )

    # pairs that overlap at the zero configuration (clipped into the limits) touch by
    # construction (a link and the one it is mounted on): never checked
    from planner.robot import AttachedPoint

    names = [el.name for el in parsed]
    attached = tuple(
        AttachedPoint(p["name"], names.index(p["frame"]), tuple(p["offset"])) for p in points
    )
    pts, _ = chain_frames(np_ns, parsed, list(neutral), attached)
    where = {p.name: np.array(pts[len(parsed) + k], float) for k, p in enumerate(attached)}
    ignore = []
    for link_spec in arm_links:
        a0, b0 = where[link_spec["from"]], where[link_spec["to"]]
        for shape in body:
            if _touching(a0, b0, link_spec, shape):
                ignore.append([link_spec["name"], shape["name"]])

    display = _display_points(parsed, chain.first_moving)
    # the workspace: a square around the first moving joint, as wide as the reach
    # (at the plane's height, when there is one)
    dz = 0.0 if plane is None else plane - shoulder[2]
    half = math.sqrt(max(reach**2 - dz**2, 0.0))
    robot_name = name or model.robot.name or urdf.stem
    held = ", ".join(f"{k}={v:g}" for k, v in fixed.items()) or "none"
    data: dict[str, Any] = {
        "name": robot_name,
        "kind": "urdf",
        "description": (
            f"{model.robot.name}: the chain from {base} to {tip} imported from its URDF "
            "(planner robot import); every link's collision geometry bounded by a capsule "
            "or a sphere"
        ),
        "source": f"{urdf.name}: base {base}, tip {tip}, held joints {held}",
        "chain": elements,
        "points": points,
        "links": _links(parsed, display),
        "display_points": display,
        "workspace_from_base": [[1, 0, 0], [0, 1, 0]],
        "workspace_origin": [0.0, 0.0],
        "neutral_q": _vec(neutral),
        "workspace": {
            "x": [round(shoulder[0] - half, 3), round(shoulder[0] + half, 3)],
            "y": [round(shoulder[1] - half, 3), round(shoulder[1] + half, 3)],
        },
        "query_grid": {"nx": 5, "ny": 5},
        "objects": [],
        "collision": {
            "clearance": CLEARANCE,
            "arm_links": arm_links,
            "body": body,
            "ignore": ignore,
        },
    }
    if table is not None:
        if plane is not None and plane <= table:
            raise RobotImportError(f"--table {table:g}: expected below --plane {plane:g}")
        data["collision"]["table"] = {"top_z": float(table)}
    if plane is not None:
        data["tool_plane"] = {"z": float(plane)}
        if approach != "horizontal" or tool_axis is not None:
            data["tool_plane"]["approach"] = approach
        if tool_axis is not None:
            data["tool_plane"]["tool_axis"] = tool_axis
    if workspace is not None:
        if plane is None:
            raise RobotImportError("--workspace: needs --plane (the workspace lies on it)")
        data.update(study_fields(data, workspace, neutral_at, objects))
    elif objects:
        raise RobotImportError("--object: needs --workspace")
    return data


#: C's objects at fractions (x, y) of its workspace, the layout an imported robot's repeat
OBJECT_FRACTIONS = (
    ("o1", 0.5, 0.2, "red"),
    ("o2", 0.1875, 0.35, "blue"),
    ("o3", 0.8125, 0.85, "green"),
    ("o4", 0.25, 0.85, "orange"),
)
GT_CELLS, GT_STEP = 32, 0.005  # the ground truth's default grid: ~32 cells across, in 5 mm
NEUTRAL_SEEDS = 64  # random IK seeds (generator seeded 0) for the neutral configuration


def study_fields(
    data: dict[str, Any],
    workspace: tuple[float, float, float, float],
    neutral_at: tuple[float, float] | None = None,
    objects: list[tuple[float, float]] | None = None,
) -> dict[str, Any]:
    """The fields a study robot needs, for a robot on a plane facing the workspace:

    - ``workspace_from_base`` as C's: the base's x-axis (the arm's front) is the
      workspace's +y, its y-axis the workspace's -x; ``workspace`` the box
      ``x0 .. x1`` by ``y0 .. y1`` on the plane;
    - ``neutral_q``: the IK solution (every configuration constraint: the plane, the
      approach, the collision model) with the tool at ``neutral_at`` (default the
      box's middle) farthest from the joint limits (as a
      fraction of each joint's range) over the solutions from the clipped zero
      configuration and :data:`NEUTRAL_SEEDS` random ones;
    - ``ground_truth.resolution``: the grid spacing a config without an entry for the
      robot uses (:meth:`planner.config.GroundTruthParams.for_robot`), the workspace's
      width in :data:`GT_CELLS` cells, rounded down to :data:`GT_STEP`;
    - ``objects``: at ``objects`` (x, y) when given (ids ``o1``, ``o2``, ... and
      C's colours), else four at C's fractions of the box (:data:`OBJECT_FRACTIONS`).
    """
    from planner.ik import ik_solver
    from planner.reachability import random_seeds
    from planner.robot import robot_from_data

    x0, x1, y0, y1 = (float(v) for v in workspace)
    if not (x0 < x1 and y0 < y1):
        raise RobotImportError(f"--workspace {x0:g},{x1:g},{y0:g},{y1:g}: expected x0<x1, y0<y1")
    point = np.array(
        neutral_at if neutral_at is not None else (0.5 * (x0 + x1), y0 + 0.5 * (y1 - y0))
    )
    out: dict[str, Any] = {
        "workspace_from_base": [[0, -1, 0], [1, 0, 0]],
        "workspace_origin": [0.0, 0.0],
        "workspace": {"x": [x0, x1], "y": [y0, y1]},
        "ground_truth": {
            "resolution": GT_STEP * max(1, math.floor((x1 - x0) / GT_CELLS / GT_STEP))
        },
    }
    if objects:
        colors = [c for *_, c in OBJECT_FRACTIONS] + ["purple", "brown"]
        if len(objects) > len(colors):
            raise RobotImportError(f"--object: at most {len(colors)} objects")
        spots = [(f"o{k + 1}", float(x), float(y), colors[k]) for k, (x, y) in enumerate(objects)]
    else:
        spots = [
            (oid, x0 + fx * (x1 - x0), y0 + fy * (y1 - y0), c)
            for oid, fx, fy, c in OBJECT_FRACTIONS
        ]
    for _, x, y, _ in spots:
        if not (x0 <= x <= x1 and y0 <= y <= y1):
            raise RobotImportError(f"--object {x:g},{y:g}: outside the workspace")
    out["objects"] = [
        {"id": oid, "x": round(x, 4), "y": round(y, 4), "color": c} for oid, x, y, c in spots
    ]
    robot = robot_from_data({**data, **out}, Path(f"<{data['name']}>"))
    seeds = [robot.neutral_q] + random_seeds(robot, NEUTRAL_SEEDS, np.random.default_rng(0))
    ik = ik_solver(robot)
    lo, hi = robot.limit_arrays()
    span = np.where(np.isfinite(hi - lo), hi - lo, np.inf)
    best, margin = None, -np.inf
    for seed in seeds:
        res = ik.solve(point, seed)
        # the solution farthest from its joint limits (as a fraction of each range)
        m = float(np.min(np.minimum(res.q - lo, hi - res.q) / span)) if res.reached else -np.inf
        if m > margin:
            best, margin = res, m
    if best is None:
        raise RobotImportError(
            f"--neutral-at {point[0]:g},{point[1]:g}: no configuration on the plane reaches it"
        )
    out["neutral_q"] = [round(float(v), 9) for v in best.q]
    return out


def _moving(el: Any) -> bool:
    return el.type in ("revolute", "continuous")


def _np_namespace() -> Any:
    from planner.robot import NUMPY

    return NUMPY


def _display_points(parsed: tuple[Any, ...], first_moving: int) -> list[str]:
    """The first moving joint, every later moving joint away from the previous one,
    and the tip: the joints a drawing of the arm shows."""
    out = [parsed[first_moving].name]
    for el in parsed[first_moving + 1 : -1]:
        if _moving(el) and any(el.origin):
            out.append(el.name)
    out.append(parsed[-1].name)
    return out


def _links(parsed: tuple[Any, ...], display: list[str]) -> list[dict[str, Any]]:
    """Between consecutive display points: the chain length (m) from one to the next."""
    names = [el.name for el in parsed]
    out = []
    for a, b in zip(display, display[1:], strict=False):
        i, j = names.index(a), names.index(b)
        length = 0.0
        for el in parsed[i + 1 : j + 1]:
            o = np.asarray(el.origin, float)
            if el.type == "prismatic":
                o = o + np.asarray(el.axis) * el.fixed_value
            length += float(np.linalg.norm(o))
        out.append({"name": f"{a}-{b}", "length": round(length, 9)})
    return out


def write_robot(data: dict[str, Any], out: Path) -> None:
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=2) + "\n")
    tmp.replace(out)


# -- command line -----------------------------------------------------------------------------
def _fixed_value(text: str) -> tuple[str, float]:
    name, sep, value = text.partition("=")
    try:
        if not sep or not name:
            raise ValueError
        return name, float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected JOINT=VALUE, got {text!r}") from None


def _floats(n: int) -> Any:
    def parse(text: str) -> tuple[float, ...]:
        try:
            values = tuple(float(v) for v in text.split(","))
        except ValueError:
            values = ()
        if len(values) != n:
            raise argparse.ArgumentTypeError(f"expected {n} comma-separated numbers, got {text!r}")
        return values

    return parse


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """The ``robot`` subcommand (``robot import``)."""
    p = subparsers.add_parser("robot", help="robot files (import one from a URDF)")
    sub = p.add_subparsers(dest="robot_command", metavar="ACTION")
    sub.required = True
    imp = sub.add_parser(
        "import",
        help="write a robot file from a URDF (docs/planner.md, 'A robot from its URDF')",
        description=(
            "Write a robot file (planner/robots/*.json format) for the chain from --base "
            "to --tip of a URDF, with its limits and collision shapes."
        ),
    )
    imp.add_argument("urdf", type=Path, metavar="URDF")
    imp.add_argument("--base", required=True, metavar="LINK", help="the chain's base link")
    imp.add_argument("--tip", required=True, metavar="LINK", help="the tool link")
    imp.add_argument(
        "--fixed",
        action="append",
        default=[],
        type=_fixed_value,
        metavar="JOINT=VALUE",
        help="hold a joint at a value (a chain joint, or an off-chain one placing the body)",
    )
    imp.add_argument("--name", default=None, help="the robot's name (default: the URDF's)")
    imp.add_argument(
        "--plane", type=float, default=None, metavar="HEIGHT", help="tool plane height (m)"
    )
    imp.add_argument(
        "--approach",
        choices=("horizontal", "down"),
        default="horizontal",
        help="the tool axis on the plane: horizontal (the PR2's) or pointing down",
    )
    imp.add_argument(
        "--tool-axis",
        choices=("x", "y", "z"),
        default=None,
        help="the tool frame's approach axis (default: x if horizontal, z if down)",
    )
    imp.add_argument(
        "--table",
        type=float,
        default=None,
        metavar="HEIGHT",
        help="a table top (m, below the plane) every moving link stays above",
    )
    imp.add_argument(
        "--workspace",
        type=_floats(4),
        default=None,
        metavar="X0,X1,Y0,Y1",
        help="the study's workspace box on the plane (m): also writes the neutral "
        "configuration (by IK) and the objects",
    )
    imp.add_argument(
        "--neutral-at",
        type=_floats(2),
        default=None,
        metavar="X,Y",
        help="the neutral configuration's tool point (default: the workspace's middle)",
    )
    imp.add_argument(
        "--object",
        type=_floats(2),
        action="append",
        default=[],
        metavar="X,Y",
        help="a study object on the plane (repeatable; default: four at C's fractions "
        "of the workspace)",
    )
    imp.add_argument("--out", type=Path, default=None, help="file to write (default: stdout)")
    imp.set_defaults(func=run_import)


def run_import(args: argparse.Namespace) -> int:
    fixed: dict[str, float] = {}
    for name, value in args.fixed:
        if name in fixed:
            raise RobotImportError(f"--fixed {name}: given twice")
        fixed[name] = value
    if (args.approach != "horizontal" or args.tool_axis) and args.plane is None:
        raise RobotImportError("--approach/--tool-axis: need --plane")
    if args.neutral_at is not None and args.workspace is None:
        raise RobotImportError("--neutral-at: needs --workspace")
    data = import_robot(
        args.urdf,
        args.base,
        args.tip,
        fixed,
        args.name,
        args.plane,
        approach=args.approach,
        tool_axis=args.tool_axis,
        workspace=args.workspace,
        neutral_at=args.neutral_at,
        table=args.table,
        objects=args.object,
    )
    if args.out is None:
        sys.stdout.write(json.dumps(data, indent=2) + "\n")
        return 0
    write_robot(data, args.out)
    n_q = sum(el["type"] in ("revolute", "continuous") for el in data["chain"])
    print(
        f"wrote {args.out}: {n_q} joints, {len(data['collision']['arm_links'])} moving and "
        f"{len(data['collision']['body'])} fixed collision shapes",
        file=sys.stderr,
    )
    return 0
