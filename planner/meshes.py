"""Collision shapes from a robot description's meshes.

A link's collision mesh is bounded by a capsule (a segment and a radius) or a sphere
that contains every vertex: the radius is the largest distance of a vertex from the
segment, rounded up to the millimetre. The PR2's two arms take their shapes from the
same meshes this way (``pr2_shapes``), so the moving arm and the tucked one are one
model of the same links.

The meshes come from ``example-robot-data`` (an optional dependency, ``pip install
'calib[robots]'``), which ships the description packages (``pr2_description``,
``panda_description``, ...) with their meshes; trimesh reads them.
"""

from __future__ import annotations

import math
import sys
import xml.etree.ElementTree as ET
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np


class MeshError(ValueError):
    """A description package, a link or a mesh file that cannot be read."""


def description_dir(package: str) -> Path:
    """The folder of a description package shipped by example-robot-data, e.g.
    ``description_dir("pr2_description")``."""
    for root in [Path(p) for p in sys.path] + [Path(sys.prefix)]:
        for base in (root / "cmeel.prefix", root):
            candidate = base / "share" / "example-robot-data" / "robots" / package
            if candidate.is_dir():
                return candidate
    raise MeshError(
        f"description package {package!r} not found: install example-robot-data "
        "(pip install 'calib[robots]')"
    )


def segment_distances(vertices: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance of each vertex (N, 3) from the segment ``a``-``b`` (3,); (N,)."""
    vertices = np.asarray(vertices, dtype=float)
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    d = b - a
    length2 = float(d @ d)
    if length2 == 0.0:
        return np.linalg.norm(vertices - a, axis=1)
    t = np.clip(((vertices - a) @ d) / length2, 0.0, 1.0)
    return np.linalg.norm(vertices - (a + t[:, None] * d), axis=1)


def enclosing_radius(vertices: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    """The radius, rounded up to the millimetre, of the capsule ``a``-``b`` (a sphere
    when ``a == b``) that contains every vertex (N, 3)."""
    far = float(segment_distances(vertices, a, b).max())
    return math.ceil(far * 1000.0 - 1e-9) / 1000.0


@dataclass(frozen=True)
class LinkMesh:
    """The collision vertices of one link, in the link's own frame; (N, 3)."""

    link: str
    files: tuple[Path, ...]
    vertices: np.ndarray


def collision_vertices(urdf: Path, link: str) -> LinkMesh:
    """Every collision mesh vertex of ``link`` in its frame (the collision origins
    applied; the PR2's and most arms' collision origins are the identity)."""
    try:
        root = ET.parse(urdf).getroot()
    except (OSError, ET.ParseError) as exc:
        raise MeshError(f"{urdf}: {exc}") from exc
    element = next((e for e in root.findall("link") if e.get("name") == link), None)
    if element is None:
        raise MeshError(f"{urdf}: no link named {link!r}")
    parts, files = [], []
    for collision in element.findall("collision"):
        mesh = collision.find("geometry/mesh")
        if mesh is None:
            continue
        scale = np.array([float(s) for s in (mesh.get("scale") or "1 1 1").split()])
        path, vertices = mesh_vertices(urdf, link, mesh.get("filename", ""), scale)
        parts.append(_place(vertices, collision.find("origin")))
        files.append(path)
    if not parts:
        raise MeshError(f"link {link!r} has no collision mesh")
    return LinkMesh(link, tuple(files), np.concatenate(parts))


def mesh_vertices(
    urdf: Path, link: str, filename: str, scale: np.ndarray | float | None = None
) -> tuple[Path, np.ndarray]:
    """The file and the (scaled) vertices (N, 3) of one of ``link``'s meshes, named
    as the URDF names it (``package://``, ``file://`` or relative to the URDF)."""
    import trimesh  # optional dependency (calib[robots])

    path = _resolve(urdf, filename)
    if not path.is_file():
        raise MeshError(f"link {link!r}: mesh file {path} is missing")
    try:
        loaded: Any = trimesh.load(path, force="mesh")
    except Exception as exc:  # trimesh raises many kinds on a broken file
        raise MeshError(f"link {link!r}: mesh file {path} cannot be read: {exc}") from exc
    vertices = np.array(loaded.vertices, dtype=np.float64).reshape(-1, 3)
    if len(vertices) == 0:
        raise MeshError(f"link {link!r}: mesh file {path} has no vertices")
    factor = np.ones(3) if scale is None else np.broadcast_to(np.asarray(scale, float), (3,))
    return path, vertices * factor


PRIMITIVE_SIDES = 32  # a cylinder's rims as polygons of this many sides


def primitive_vertices(kind: str, size: tuple[float, ...]) -> np.ndarray:
    """Points (N, 3) whose convex hull contains a URDF primitive centred at the origin:
    a box's corners (``size`` = its three sides), a cylinder's rims as circumscribed
    polygons (``size`` = radius, length; axis z), a sphere's circumscribed polyhedron
    (``size`` = radius: an icosphere grown until each face's plane is a radius from the
    centre). A capsule or sphere that contains these points (it is convex) contains the
    primitive."""
    if kind == "box":
        h = np.asarray(size, float) / 2
        return np.array(
            [
                [sx * h[0], sy * h[1], sz * h[2]]
                for sx in (-1, 1)
                for sy in (-1, 1)
                for sz in (-1, 1)
            ]
        )
    n = PRIMITIVE_SIDES
    angles = 2 * np.pi * np.arange(n) / n
    grow = 1.0 / math.cos(math.pi / n)  # a circumscribed polygon's vertex radius
    if kind == "cylinder":
        r, length = (float(v) for v in size)
        ring = np.stack([r * grow * np.cos(angles), r * grow * np.sin(angles)], axis=1)
        return np.concatenate(
            [np.column_stack([ring, np.full(n, z)]) for z in (-length / 2, length / 2)]
        )
    if kind == "sphere":
        import trimesh  # optional dependency (calib[robots])

        (r,) = (float(v) for v in size)
        ico = trimesh.creation.icosphere(subdivisions=2)
        v = np.asarray(ico.vertices, float)
        # every face's plane at least r from the centre: the hull contains the sphere
        normals = np.asarray(ico.face_normals, float)
        nearest = float(np.abs(np.einsum("ij,ij->i", normals, v[ico.faces[:, 0]])).min())
        return v * (r / nearest)
    raise MeshError(f"unknown primitive {kind!r}")


def _resolve(urdf: Path, filename: str) -> Path:
    """A mesh's ``package://`` or relative file name as a path."""
    if filename.startswith("package://"):
        rest = filename[len("package://") :]
        # package://example-robot-data/robots/pr2_description/meshes/... or
        # package://pr2_description/meshes/...: find the description folder itself
        parts = Path(rest).parts
        for k, part in enumerate(parts):
            if part.endswith("_description"):
                return description_dir(part).joinpath(*parts[k + 1 :])
        return urdf.parent.joinpath(*parts[1:])
    if filename.startswith("file://"):
        return Path(filename[len("file://") :])
    return (urdf.parent / filename).resolve()


def _place(vertices: np.ndarray, origin: ET.Element | None) -> np.ndarray:
    if origin is None:
        return vertices
    xyz = np.array([float(v) for v in (origin.get("xyz") or "0 0 0").split()])
    r, p, y = (float(v) for v in (origin.get("rpy") or "0 0 0").split())
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    rot = np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )
    return vertices @ rot.T + xyz


# The PR2's arm links as the planner models them (C.json's ``arm_links`` and the tucked
# arm's ``shapes``): the mesh of each link, in its frame, and the capsule's segment in
# that frame (the URDF's joint offsets along x: upper arm 0.4 m, forearm 0.321 m, tool
# frame 0.18 m beyond the wrist). The same numbers serve both arms; ``side`` is r or l.
PR2_ARM_SHAPES: tuple[tuple[str, str, tuple[float, float, float]], ...] = (
    ("shoulder_lift", "shoulder_lift_link", (0.0, 0.0, 0.0)),
    ("upper_arm", "upper_arm_link", (0.4, 0.0, 0.0)),
    ("forearm", "forearm_link", (0.321, 0.0, 0.0)),
    ("gripper", "gripper_palm_link", (0.18, 0.0, 0.0)),
)


def pr2_shapes(urdf: Path | None = None, side: str = "r") -> dict[str, float]:
    """The enclosing radius of each PR2 arm shape of :data:`PR2_ARM_SHAPES`, from the
    meshes of ``pr2_description`` (``side`` "r" or "l"); {shape: radius in m}."""
    urdf = description_dir("pr2_description") / "urdf" / "pr2.urdf" if urdf is None else urdf
    out = {}
    for shape, link, end in PR2_ARM_SHAPES:
        mesh = collision_vertices(urdf, f"{side}_{link}")
        out[shape] = enclosing_radius(mesh.vertices, np.zeros(3), np.array(end))
    return out


def outside(vertices: np.ndarray, segments: Iterable[tuple[np.ndarray, np.ndarray, float]]):
    """The vertices (N, 3) inside none of the capsules ``(a, b, radius)``; (M, 3)."""
    vertices = np.asarray(vertices, dtype=float)
    inside = np.zeros(len(vertices), dtype=bool)
    for a, b, radius in segments:
        inside |= segment_distances(vertices, a, b) <= radius + 1e-12
    return vertices[~inside]
