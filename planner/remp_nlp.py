"""The pieces REMP's NLP (:class:`planner.remp.Remp`) is composed of.

A :class:`Problem` holds the decision variables (waypoints 2..N), the parameters (the
start, the target, the belief grid) and the expressions its pieces share (each waypoint's
end effector, the chain's points along a segment: built once, so the NLP computes each
once). Each piece adds to it:

- a cost, a term of the objective: :class:`BeliefCost` (the legibility term,
  alpha * sum exp(beta (b~ - 1))), :class:`SmoothnessCost` (the squared joint steps / lambda);
- rows, constraints with their bounds: :class:`GoalRows` (the terminal equality),
  :class:`StepRows` (the end effector's step length), :class:`WorkspaceRows` (the
  workspace rectangle), :class:`ConfigurationRows` (:mod:`planner.constraints`: the tool
  plane, the approach, the table at the waypoints), :class:`TableRows` (the table between
  waypoints), and :class:`BodyRows` (the body, in the second NLP only);
- :class:`JointLimits`, the bounds of the decision variables.

Ipopt's iterates depend on the order of the rows and of the terms, which is the order the
pieces are added in (:class:`EachWaypoint` interleaves per-waypoint pieces, waypoint by
waypoint). A path row (step length, workspace box) is lifted when the belief is constant:
:meth:`Problem.bounds` gives its bounds both ways.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol

import casadi as ca
import numpy as np

from planner.body import CollisionModel, collision_rows
from planner.constraints import CA, configuration_constraints
from planner.robot import Robot

# bounds of a kind: (lbg, ubg, lbg with the path rows lifted, ubg with them lifted)
Bounds = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]


@dataclass
class _Rows:
    """One block of rows: ``lbg <= g <= ubg``; ``path`` marks the rows lifted when the
    belief is constant."""

    g: Any
    lbg: np.ndarray
    ubg: np.ndarray
    path: np.ndarray


class Problem:
    """REMP's NLP under construction: its symbols, shared expressions, terms and rows.

    ``x`` (n_q, N - 1) holds waypoints 2..N; the parameters are ``start`` (n_q),
    ``target`` (2) and ``belief`` (n_belief, the grid column-major).
    """

    def __init__(self, robot: Robot, n_waypoints: int, n_belief: int):
        self.robot = robot
        self.n_waypoints = n_waypoints
        self.x = ca.SX.sym("xi", robot.n_q, n_waypoints - 1)
        self.start = ca.SX.sym("start", robot.n_q)
        self.target = ca.SX.sym("target", robot.dims)
        self.belief = ca.SX.sym("belief", n_belief)
        self.waypoints = ca.horzcat(self.start, self.x)
        self.terms: list[Any] = []
        self.rows: dict[str, list[_Rows]] = {"base": [], "body": []}
        self.lbx = np.zeros(0)
        self.ubx = np.zeros(0)
        self._ee: dict[int, Any] = {}
        self._points: dict[tuple[int, float], list[Any]] = {}
        self._objective: Any = None

    def add(self, *pieces: Piece) -> Problem:
        """Add each piece's terms and rows, in order."""
        for piece in pieces:
            piece.add_to(self)
        return self

    def waypoint(self, i: int) -> Any:
        """Waypoint ``i`` (0: the start) as a column of n_q."""
        return self.waypoints[:, i]

    def ee(self, i: int) -> Any:
        """End-effector position (2) of waypoint ``i``, built once."""
        if i not in self._ee:
            self._ee[i] = self.robot.ee_ca(self.waypoint(i))
        return self._ee[i]

    def points_along(self, i: int, t: float) -> list[Any]:
        """The chain's points (:meth:`Robot.points_ca`) at ``t`` along segment ``i``
        (waypoint ``i`` to ``i + 1``; 0.5: their mean), built once."""
        if (i, t) not in self._points:
            a, b = self.waypoint(i), self.waypoint(i + 1)
            q = (a + b) / 2 if t == 0.5 else a + t * (b - a)
            self._points[i, t] = self.robot.points_ca(q)
        return self._points[i, t]

    def add_cost(self, term: Any) -> None:
        """Add ``term`` to the objective."""
        if self._objective is not None:
            raise RuntimeError("the objective was built already")
        self.terms.append(term)

    def add_rows(
        self, g: Any, lbg: np.ndarray, ubg: np.ndarray, path: bool = False, kind: str = "base"
    ) -> None:
        """Rows ``lbg <= g <= ubg``; ``path``: lifted when the belief is constant. The
        rows of ``kind`` "body" come after the base rows, in the body NLP only."""
        self.rows[kind].append(_Rows(g, lbg, ubg, np.full(len(lbg), path)))

    def bound_variables(self, lo: np.ndarray, hi: np.ndarray) -> None:
        """Bounds of every decision variable, in ``ca.vec(x)``'s order."""
        self.lbx, self.ubx = lo, hi

    def _blocks(self, kind: str) -> list[_Rows]:
        return self.rows["base"] if kind == "base" else self.rows["base"] + self.rows[kind]

    @property
    def kinds(self) -> tuple[str, ...]:
        """The NLPs: "base", and "body" when a piece added body rows."""
        return ("base", "body") if self.rows["body"] else ("base",)

    def objective(self) -> Any:
        """The sum of the terms, in the order they were added; built once."""
        if self._objective is None:
            total = self.terms[0]
            for term in self.terms[1:]:
                total = total + term
            self._objective = total
        return self._objective

    def nlp(self, kind: str) -> dict[str, Any]:
        """NLP ``kind`` as :func:`casadi.nlpsol` takes it (``x``, ``p``, ``f``, ``g``)."""
        return {
            "x": ca.vec(self.x),
            "p": ca.vertcat(self.start, self.target, self.belief),
            "f": self.objective(),
            "g": ca.vertcat(*[r.g for r in self._blocks(kind)]),
        }

    def bounds(self, kind: str) -> Bounds:
        """NLP ``kind``'s row bounds, bound and with the path rows lifted (infinite
        bounds: Ipopt drops them)."""
        blocks = self._blocks(kind)
        lbg = np.concatenate([r.lbg for r in blocks])
        ubg = np.concatenate([r.ubg for r in blocks])
        path = np.concatenate([r.path for r in blocks])
        return lbg, ubg, np.where(path, -np.inf, lbg), np.where(path, np.inf, ubg)


class Piece(Protocol):
    """A cost, rows or limits: adds its terms, rows or bounds to a :class:`Problem`."""

    def add_to(self, problem: Problem) -> None: ...


class WaypointPiece(Protocol):
    """Rows of one waypoint at a time (:class:`EachWaypoint`)."""

    def add_at(self, problem: Problem, i: int) -> None: ...


class EachWaypoint:
    """Each piece's rows at waypoint 2, then each one's at waypoint 3, ... to N."""

    def __init__(self, *pieces: WaypointPiece):
        self.pieces = pieces

    def add_to(self, problem: Problem) -> None:
        for i in range(1, problem.n_waypoints):
            for piece in self.pieces:
                piece.add_at(problem, i)


# -- costs -----------------------------------------------------------------------------------
def _kernel_weights(value: Any, centres: np.ndarray, width: float) -> Any:
    w = [ca.exp(-0.5 * ((value - c) / width) ** 2) for c in centres]
    total = w[0]
    for wk in w[1:]:
        total = total + wk
    return ca.vertcat(*w) / total


@dataclass
class BeliefCost:
    """alpha * sum_{i=2..N} exp(beta (b~(ee(xi_i)) - 1)): low where the human's belief
    (the grid on ``xs`` x ``ys``) is low. b~ (:attr:`belief_at`) is the grid's separable
    Nadaraya-Watson smoother (:func:`planner.remp.smooth_belief_np` in NumPy)."""

    xs: np.ndarray
    ys: np.ndarray
    alpha: float
    beta: float
    zs: np.ndarray | None = None  # a 3D robot's belief grid heights: b~ over (x, y, z)
    belief_at: ca.Function = field(init=False)

    def __post_init__(self) -> None:
        nbx, nby = len(self.xs), len(self.ys)
        if self.zs is not None:
            self._in_3d(nbx, nby, len(self.zs))
            return
        point = ca.SX.sym("point", 2)
        belief = ca.SX.sym("belief", nbx * nby)  # column-major (nbx, nby)
        kx = _kernel_weights(point[0], self.xs, float(self.xs[1] - self.xs[0]))
        ky = _kernel_weights(point[1], self.ys, float(self.ys[1] - self.ys[0]))
        b_mat = ca.reshape(belief, nbx, nby)
        self.belief_at = ca.Function(
            "belief_at", [point, belief], [ca.mtimes(ca.mtimes(kx.T, b_mat), ky)]
        )

    def _in_3d(self, nbx: int, nby: int, nbz: int) -> None:
        assert self.zs is not None
        point = ca.SX.sym("point", 3)
        belief = ca.SX.sym("belief", nbx * nby * nbz)  # column-major (nbx, nby, nbz)
        kx = _kernel_weights(point[0], self.xs, float(self.xs[1] - self.xs[0]))
        ky = _kernel_weights(point[1], self.ys, float(self.ys[1] - self.ys[0]))
        kz = _kernel_weights(point[2], self.zs, float(self.zs[1] - self.zs[0]))
        along_x = ca.mtimes(kx.T, ca.reshape(belief, nbx, nby * nbz))  # (1, nby * nbz)
        b_yz = ca.reshape(along_x, nby, nbz)
        self.belief_at = ca.Function(
            "belief_at", [point, belief], [ca.mtimes(ca.mtimes(ky.T, b_yz), kz)]
        )

    def add_to(self, problem: Problem) -> None:
        expressive: Any = 0
        for i in range(1, problem.n_waypoints):
            b_here = self.belief_at(problem.ee(i), problem.belief)
            expressive = expressive + ca.exp(self.beta * (b_here - 1.0))
        problem.add_cost(self.alpha * expressive)


@dataclass(frozen=True)
class SmoothnessCost:
    """(1 / lambda) sum_{i=1..N-1} ||xi_{i+1} - xi_i||^2."""

    lam: float

    def add_to(self, problem: Problem) -> None:
        diffs = problem.waypoints[:, 1:] - problem.waypoints[:, :-1]
        problem.add_cost(ca.sumsqr(diffs) / self.lam)


# -- rows ------------------------------------------------------------------------------------
class GoalRows:
    """ee(xi_N) = x_r: the path ends at the target."""

    def add_to(self, problem: Problem) -> None:
        ee = problem.ee(problem.n_waypoints - 1)
        dims = problem.robot.dims
        problem.add_rows(ee - problem.target, np.zeros(dims), np.zeros(dims))


@dataclass(frozen=True)
class StepRows:
    """||ee(xi_i) - ee(xi_{i-1})||^2 <= max_sq (path rows): waypoints evenly enough spaced
    that the polyline the belief model sees is the path the animation shows, and the cost
    samples all of it."""

    max_sq: float

    @classmethod
    def for_path(cls, robot: Robot, max_path_length: float, n_waypoints: int) -> StepRows:
        """Steps sharing ``max_path_length`` workspace widths evenly."""
        step = max_path_length / (n_waypoints - 1) * robot.workspace_scale
        return cls(step**2)

    def add_at(self, problem: Problem, i: int) -> None:
        step = ca.sumsqr(problem.ee(i) - problem.ee(i - 1))
        problem.add_rows(step, np.zeros(1), np.array([self.max_sq]), path=True)


@dataclass(frozen=True)
class WorkspaceRows:
    """lo <= ee(xi_i) <= hi (path rows): the end effector stays inside the workspace
    rectangle participants see."""

    lo: np.ndarray
    hi: np.ndarray

    @classmethod
    def of(cls, robot: Robot) -> WorkspaceRows:
        ranges = [robot.workspace[k] for k in robot.axes]
        return cls(np.array([r[0] for r in ranges]), np.array([r[1] for r in ranges]))

    def add_at(self, problem: Problem, i: int) -> None:
        problem.add_rows(problem.ee(i), self.lo, self.hi, path=True)


class ConfigurationRows:
    """g(xi_i) within its bounds (:func:`planner.constraints.configuration_constraints`,
    the table only of the collision pairs): the tool plane, the approach and the table."""

    def add_at(self, problem: Problem, i: int) -> None:
        cons = configuration_constraints(problem.robot, problem.waypoint(i), pairs="none")
        if cons.size:
            problem.add_rows(cons.g, cons.lbg, cons.ubg)


@dataclass(frozen=True)
class TableRows:
    """The table at ``fractions`` of every segment (the hand, on its plane at both ends,
    can dip toward the table between)."""

    model: CollisionModel
    fractions: tuple[float, ...]

    def add_to(self, problem: Problem) -> None:
        none = np.zeros((0, 2), dtype=int)
        for i in range(problem.n_waypoints - 1):
            for t in self.fractions:
                rows = collision_rows(CA, self.model, problem.points_along(i, t), none)
                g = ca.vertcat(*[r[0] for r in rows])
                problem.add_rows(g, np.zeros(len(rows)), np.full(len(rows), np.inf))


@dataclass(frozen=True)
class BodyRows:
    """The body's pairs (:attr:`CollisionModel.pairs`) at every waypoint after the start
    and at every segment's midpoint, there with the clearance widened by ``lipschitz``
    times the Lipschitz bound of each checked point's motion over the segment
    (sum_j rho_j |dq_j|): rows of the body NLP only."""

    model: CollisionModel
    lipschitz: float

    def add_to(self, problem: Problem) -> None:
        rho = [ca.DM(p.rho) for p in self.model.points]
        n_table = len(self.model.table_points)
        for i in range(problem.n_waypoints - 1):
            a, b = problem.waypoint(i), problem.waypoint(i + 1)
            dq = ca.sqrt((b - a) ** 2 + 1e-8)
            extra = [self.lipschitz * ca.dot(r, dq) for r in rho]
            ends = problem.robot.points_ca(b)
            for pts, ext in ((ends, None), (problem.points_along(i, 0.5), extra)):
                rows = collision_rows(CA, self.model, pts, self.model.pairs, extra=ext)[n_table:]
                if rows:
                    g = ca.vertcat(*[r[0] for r in rows])
                    n = len(rows)
                    problem.add_rows(g, np.zeros(n), np.full(n, np.inf), kind="body")


# -- limits ----------------------------------------------------------------------------------
@dataclass(frozen=True)
class JointLimits:
    """lo <= xi_i <= hi for i = 2..N: the joint limits as bounds of the variables."""

    lo: np.ndarray
    hi: np.ndarray

    @classmethod
    def of(cls, robot: Robot) -> JointLimits:
        lo, hi = robot.limit_arrays()
        return cls(lo, hi)

    def add_to(self, problem: Problem) -> None:
        n = problem.n_waypoints - 1
        problem.bound_variables(np.tile(self.lo, n), np.tile(self.hi, n))
