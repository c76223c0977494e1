"""Ground-truth reachability f(x) on a grid over the workspace and at query points.

- Planar 2-link arms: closed-form IK (both elbow branches) checked against the
  joint limits, exact at every point.
- PR2 (and any other robot on a plane, :attr:`planner.robot.Robot.on_plane`, with
  :func:`turn_seeds` for the pan seeds): a point is reachable when the IK of
  :mod:`planner.ik` (tool on the tool plane, approach held, links above the table and outside the
  body, soft joint limits) brings the tool within 0.1 mm of it from one of
  several seeds: the solution of the previous grid cell (a continuation scan)
  and two seeds with the shoulder pan turned toward the point. The scan's seeds miss
  some cells at the rim (the elbow near full extension), so every unreachable cell
  next to a reachable one is tried again from :data:`RIM_RESTARTS` random
  configurations within the joint limits (a generator seeded by the cell).

The grid is cached as ``.npz`` under the cache directory (``CALIB_CACHE_DIR``,
default ``var/cache/planner`` relative to the working directory), keyed by the
sha256 of the robot file, the resolution and :data:`METHOD_VERSION`. A cache
entry also keeps one IK solution per reachable cell, used for initial guesses.
"""

from __future__ import annotations

import hashlib
import itertools
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from planner.parallel import executor, uses_pool
from planner.robot import Robot, load_robot

METHOD_VERSION = "gt-3"  # gt-2: the PR2 as a body (planner.body); gt-3: rim restarts
RIM_RESTARTS = 24  # random IK seeds for each unreachable PR2 cell next to a reachable one
LIMIT_SLACK = 1e-9  # rad: a configuration on its limit, recovered by IK with rounding, counts


@dataclass(frozen=True)
class GroundTruth:
    """f on the grid: ``reachable[i, j]`` is the point (``xs[i]``, ``ys[j]``); in 3D
    (``zs`` given) ``reachable[i, j, k]`` is (``xs[i]``, ``ys[j]``, ``zs[k]``)."""

    xs: np.ndarray  # of shape (nx,)
    ys: np.ndarray  # of shape (ny,)
    reachable: np.ndarray  # bool, of shape (nx, ny) or (nx, ny, nz)
    q_ik: np.ndarray  # of shape reachable.shape + (n_q,); NaN where unreachable
    seconds: float  # how long the computation took (stored with the cache entry)
    cached: bool
    zs: np.ndarray | None = None  # of shape (nz,) in 3D

    @property
    def axes(self) -> tuple[np.ndarray, ...]:
        """The grid's axes: (xs, ys) or (xs, ys, zs)."""
        return (self.xs, self.ys) if self.zs is None else (self.xs, self.ys, self.zs)

    @property
    def points(self) -> np.ndarray:
        """Grid points of shape (nx * ny [* nz], dims), row-major in (i, j[, k])."""
        grids = np.meshgrid(*self.axes, indexing="ij")
        return np.stack([g.ravel() for g in grids], axis=1)

    @property
    def flat(self) -> np.ndarray:
        """f on :attr:`points`, float of shape (nx * ny [* nz],)."""
        return self.reachable.ravel().astype(float)

    def nearest(self, points: np.ndarray) -> np.ndarray:
        """f at the grid node nearest to each of ``points`` (M, dims); bool (M,)."""
        points = np.atleast_2d(points)
        index = tuple(
            np.abs(points[:, k : k + 1] - axis[None, :]).argmin(axis=1)
            for k, axis in enumerate(self.axes)
        )
        return self.reachable[index]

    def inside_distance(self) -> np.ndarray:
        """Each node's distance (m) to the nearest unreachable node, of reachable's shape."""
        from scipy.ndimage import distance_transform_edt

        if self.zs is None:
            spacing = float(self.xs[1] - self.xs[0])
            return distance_transform_edt(self.reachable) * spacing
        steps = tuple(float(a[1] - a[0]) for a in self.axes)
        return distance_transform_edt(self.reachable, sampling=steps)


def grid_axes(robot: Robot, resolution: float) -> tuple[np.ndarray, ...]:
    """Grid nodes with spacing at most ``resolution`` including the workspace's corners:
    (xs, ys), and zs for a 3D robot."""
    if resolution <= 0:
        raise ValueError(f"resolution: expected > 0, got {resolution}")
    axes = []
    for key in robot.axes:
        lo, hi = robot.workspace[key]
        n = int(np.ceil(round((hi - lo) / resolution, 9))) + 1
        axes.append(np.linspace(lo, hi, n))
    return tuple(axes)


def query_points(robot: Robot) -> np.ndarray:
    """Query points (cell centres of an nx x ny grid over the workspace), shape (nx*ny, 2).

    Indexed row by row from the robot's near-left corner: index = j * nx + i. In 3D the
    grid is nx x ny x nz, shape (nx*ny*nz, 3), layer by layer from the lowest:
    index = (k * ny + j) * nx + i.
    """
    spec = robot.data["query_grid"]
    nx, ny = int(spec["nx"]), int(spec["ny"])
    (x0, x1), (y0, y1) = robot.workspace["x"], robot.workspace["y"]
    xs = x0 + (np.arange(nx) + 0.5) * (x1 - x0) / nx
    ys = y0 + (np.arange(ny) + 0.5) * (y1 - y0) / ny
    if not robot.is_3d:
        return np.array([[x, y] for y in ys for x in xs])
    nz = int(spec["nz"])
    z0, z1 = robot.workspace["z"]
    zs = z0 + (np.arange(nz) + 0.5) * (z1 - z0) / nz
    return np.array([[x, y, z] for z in zs for y in ys for x in xs])


# -- planar: closed form --------------------------------------------------------
def _planar_branches(robot: Robot, points: np.ndarray):
    """Yield (ok (M,), q (M, 2)) for each elbow branch and 2 pi shift within the limits."""
    l1, l2 = (float(link["length"]) for link in robot.links)
    (lo1, lo2), (hi1, hi2) = robot.limit_arrays()
    x, y = points[:, 0], points[:, 1]
    c2 = (x**2 + y**2 - l1**2 - l2**2) / (2 * l1 * l2)
    inside = np.abs(c2) <= 1.0
    for sign in (1.0, -1.0):
        q2 = sign * np.arccos(np.clip(c2, -1.0, 1.0))
        q1 = np.arctan2(y, x) - np.arctan2(l2 * np.sin(q2), l1 + l2 * np.cos(q2))
        for k in (-1, 0, 1):
            a = q1 + 2 * np.pi * k
            ok = (
                inside
                & (a >= lo1 - LIMIT_SLACK)
                & (a <= hi1 + LIMIT_SLACK)
                & (q2 >= lo2 - LIMIT_SLACK)
                & (q2 <= hi2 + LIMIT_SLACK)
            )
            yield ok, np.stack([np.clip(a, lo1, hi1), np.clip(q2, lo2, hi2)], axis=1)


def planar_ik(robot: Robot, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Closed-form IK within limits for points (M, 2): (reachable (M,), q (M, 2) or NaN)."""
    points = np.atleast_2d(np.asarray(points, dtype=float))
    q_out = np.full((len(points), 2), np.nan)
    found = np.zeros(len(points), dtype=bool)
    for ok, q in _planar_branches(robot, points):
        new = ok & ~found
        q_out[new] = q[new]
        found |= new
    return found, q_out


def planar_ik_all(robot: Robot, point: np.ndarray) -> list[np.ndarray]:
    """Every closed-form IK solution (n_q,) within limits for one point (2,)."""
    point = np.asarray(point, dtype=float).reshape(1, 2)
    out: list[np.ndarray] = []
    for ok, q in _planar_branches(robot, point):
        if ok[0] and all(np.abs(q[0] - o).max() > 1e-9 for o in out):
            out.append(q[0])
    return out


# -- PR2: numerical IK ----------------------------------------------------------
def pan_seeds(robot: Robot, point: np.ndarray) -> list[np.ndarray]:
    """Seeds with the shoulder pan turned toward ``point`` (dims,), elbow bent two ways.

    Another robot on a plane (an imported arm): :func:`turn_seeds`."""
    if robot.kind != "pr2":
        return turn_seeds(robot, point)
    lo, hi = robot.limit_arrays()
    pan = robot.chain[2].origin  # the pan axis offset from the torso (URDF)
    torso = robot.chain[1].origin
    ax, ay = torso[0] + pan[0], torso[1] + pan[1]
    bx, by = robot.base_xy(point)
    phi = float(np.arctan2(by - ay, bx - ax))
    seeds = []
    for elbow in (-1.5, -0.6):
        s = robot.neutral_q.copy()
        s[0] = np.clip(phi, lo[0] + 0.05, hi[0] - 0.05)
        s[3] = elbow
        seeds.append(s)
    return seeds


def turn_seeds(robot: Robot, point: np.ndarray) -> list[np.ndarray]:
    """The neutral configuration with its first joint turned (by a whole turn either
    way too, within the limits) so the tool's bearing from that joint is ``point``'s
    (dims,): for an arm whose first joint turns about the vertical (the Panda's)."""
    lo, hi = robot.limit_arrays()
    first = next(k for k, el in enumerate(robot.chain) if el.type in ("revolute", "continuous"))
    pts = robot.points_np(robot.neutral_q)
    bx, by = robot.base_xy(point)
    d_point = np.array([bx, by]) - pts[first, :2]
    d_tool = pts[robot.tool_index, :2] - pts[first, :2]
    turn = float(np.arctan2(d_point[1], d_point[0]) - np.arctan2(d_tool[1], d_tool[0]))
    turn *= float(np.sign(robot.chain[first].axis[2]) or 1.0)
    seeds = []
    for k in (0, -1, 1):
        angle = robot.neutral_q[0] + np.angle(np.exp(1j * turn)) + 2 * np.pi * k
        if lo[0] <= angle <= hi[0]:
            s = robot.neutral_q.copy()
            s[0] = angle
            seeds.append(s)
    return seeds or [robot.neutral_q.copy()]


def _pr2_columns(args: tuple) -> tuple[np.ndarray, np.ndarray]:
    """The continuation scan over the columns ``xs`` of the grid ``xs`` x ``ys`` (at the
    height ``z``, in 3D: ``args`` then ends with it): (reachable, q_ik) of the columns."""
    robot_path, xs, ys = args[:3]
    height = args[3:]  # () on a plane, (z,) in 3D
    from planner.ik import ik_solver

    robot = load_robot(robot_path)
    ik = ik_solver(robot)
    reach = np.zeros((len(xs), len(ys)), dtype=bool)
    q_ik = np.full((len(xs), len(ys), robot.n_q), np.nan)
    previous: np.ndarray | None = None
    for i, x in enumerate(xs):
        order = range(len(ys)) if i % 2 == 0 else range(len(ys) - 1, -1, -1)
        for j in order:
            point = np.array([x, ys[j], *height])
            seeds = ([previous] if previous is not None else []) + pan_seeds(robot, point)
            res = ik.solve_multi(point, seeds)
            if res.reached:
                reach[i, j], q_ik[i, j] = True, res.q
                previous = res.q
            else:
                previous = None
    return reach, q_ik


def random_seeds(robot: Robot, n: int, rng: np.random.Generator) -> list[np.ndarray]:
    """``n`` configurations drawn uniformly within the joint limits (continuous joints
    over one turn), the fixed joints at their values."""
    lo, hi = robot.limit_arrays()
    lo = np.where(np.isfinite(lo), lo, -np.pi)
    hi = np.where(np.isfinite(hi), hi, np.pi)
    return [rng.uniform(lo, hi) for _ in range(n)]


def rim_cells(reachable: np.ndarray) -> np.ndarray:
    """Unreachable cells with a reachable neighbour (8 on a plane, 26 in 3D); (K, ndim)
    indices, in scan order."""
    padded = np.pad(reachable, 1)
    near = np.zeros_like(reachable)
    for offset in itertools.product((-1, 0, 1), repeat=reachable.ndim):
        shifted = zip(offset, reachable.shape, strict=True)
        near |= padded[tuple(slice(1 + d, 1 + d + n) for d, n in shifted)]
    return np.argwhere(near & ~reachable)


def _pr2_restarts(args: tuple) -> tuple[np.ndarray, np.ndarray]:
    """Random-seed IK at the rim cells ``cells`` (K, ndim) of the grid on ``axes``:
    (reached (K,), q (K, n_q))."""
    robot_path, axes, cells = args
    from planner.ik import ik_solver

    robot = load_robot(robot_path)
    ik = ik_solver(robot)
    reached = np.zeros(len(cells), dtype=bool)
    q = np.full((len(cells), robot.n_q), np.nan)
    for k, cell in enumerate(cells):
        rng = np.random.default_rng([int(c) for c in cell] + [len(a) for a in axes])
        point = np.array([a[c] for a, c in zip(axes, cell, strict=True)])
        res = ik.solve_multi(point, random_seeds(robot, RIM_RESTARTS, rng))
        if res.reached:
            reached[k], q[k] = True, res.q
    return reached, q


def classify_points(robot: Robot, points: np.ndarray) -> np.ndarray:
    """Ground truth at arbitrary points (M, dims), independent of any grid; bool (M,)."""
    points = np.atleast_2d(np.asarray(points, dtype=float))
    if robot.kind == "planar":
        return planar_ik(robot, points)[0]
    from planner.ik import ik_solver

    ik = ik_solver(robot)
    out = np.zeros(len(points), dtype=bool)
    for k, p in enumerate(points):
        seeds = pan_seeds(robot, p) + [robot.neutral_q]
        out[k] = ik.solve_multi(p, seeds).reached
    return out


# -- grid + cache ------------------------------------------------------------------
def cache_dir() -> Path:
    return Path(os.environ.get("CALIB_CACHE_DIR", "var/cache/planner"))


def cache_key(robot: Robot, resolution: float) -> str:
    text = f"{robot.sha256}:{resolution:.6f}:{METHOD_VERSION}"
    return hashlib.sha256(text.encode()).hexdigest()[:24]


def compute_ground_truth(
    robot: Robot, resolution: float, workers: int = 1, ray: str | None = None
) -> GroundTruth:
    """Compute f on the grid (no cache). PR2 columns are split in fixed chunks.

    The chunking is fixed (not tied to ``workers``) so the result is the same
    for any number of processes, local or on Ray (``ray``: :func:`planner.parallel.executor`).
    """
    import time

    t0 = time.perf_counter()
    axes = grid_axes(robot, resolution)
    xs, ys = axes[:2]
    if robot.kind == "planar":
        gx, gy = np.meshgrid(xs, ys, indexing="ij")
        reach, q = planar_ik(robot, np.stack([gx.ravel(), gy.ravel()], 1))
        reachable = reach.reshape(len(xs), len(ys))
        q_ik = q.reshape(len(xs), len(ys), 2)
    else:
        chunks = np.array_split(np.arange(len(xs)), 4)
        heights: list[tuple] = [()] if len(axes) == 2 else [(float(z),) for z in axes[2]]
        jobs = [(str(robot.path), xs[c], ys, *h) for h in heights for c in chunks]
        if uses_pool(workers, ray, len(jobs)):
            with executor(workers, ray) as pool:
                parts = list(pool.map(_pr2_columns, jobs))
        else:
            parts = [_pr2_columns(job) for job in jobs]
        layers = [
            (
                np.concatenate([p[0] for p in parts[n : n + 4]], axis=0),
                np.concatenate([p[1] for p in parts[n : n + 4]], axis=0),
            )
            for n in range(0, len(parts), 4)
        ]
        if len(axes) == 2:
            reachable, q_ik = layers[0]
        else:  # (nx, ny, nz) from the layers, lowest first
            reachable = np.stack([r for r, _ in layers], axis=2)
            q_ik = np.stack([q for _, q in layers], axis=2)
        # the rim, again from random seeds, until no new cell is reached (each cell is
        # tried once: its seeds are its own)
        tried = np.zeros_like(reachable)
        while True:
            cells = rim_cells(reachable)
            cells = cells[~tried[tuple(cells.T)]]
            if not len(cells):
                break
            tried[tuple(cells.T)] = True
            jobs2 = [(str(robot.path), axes, b) for b in np.array_split(cells, 4) if len(b)]
            if uses_pool(workers, ray, len(jobs2)):
                with executor(workers, ray) as pool:
                    found = list(pool.map(_pr2_restarts, jobs2))
            else:
                found = [_pr2_restarts(job) for job in jobs2]
            hit = np.concatenate([f[0] for f in found])
            if not hit.any():
                break
            got = cells[hit]
            reachable[tuple(got.T)] = True
            q_ik[tuple(got.T)] = np.concatenate([f[1] for f in found])[hit]
    zs = axes[2] if len(axes) == 3 else None
    return GroundTruth(xs, ys, reachable, q_ik, time.perf_counter() - t0, cached=False, zs=zs)


def ground_truth(
    robot: Robot,
    resolution: float,
    workers: int = 1,
    directory: Path | None = None,
    ray: str | None = None,
) -> GroundTruth:
    """f on the grid, from the cache when present (computed and stored otherwise)."""
    directory = cache_dir() if directory is None else Path(directory)
    path = directory / f"gt-{robot.name}-{cache_key(robot, resolution)}.npz"
    if path.is_file():
        with np.load(path) as data:
            return GroundTruth(
                data["xs"],
                data["ys"],
                data["reachable"].astype(bool),
                data["q_ik"],
                float(data["seconds"]),
                cached=True,
                zs=data.get("zs"),
            )
    gt = compute_ground_truth(robot, resolution, workers, ray)
    directory.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(f".{os.getpid()}.tmp.npz")
    arrays: dict[str, Any] = {
        "xs": gt.xs,
        "ys": gt.ys,
        "reachable": gt.reachable,
        "q_ik": gt.q_ik,
        "seconds": gt.seconds,
    }
    if gt.zs is not None:
        arrays["zs"] = gt.zs
    np.savez_compressed(tmp, **arrays)
    os.replace(tmp, path)
    return gt
