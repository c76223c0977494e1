"""REMP: reachability-expressive motion planning as a CasADi NLP solved by Ipopt.

For a start configuration xi_1 (parameter), a target x_r (parameter) and the
simulated human's belief b sampled on a coarse belief grid (parameter):

    minimise    alpha * sum_{i=2..N} exp(beta * (b~(ee(xi_i)) - 1))
                + (1 / lambda) * sum_{i=1..N-1} ||xi_{i+1} - xi_i||^2
    subject to  ee(xi_N) = x_r                        (terminal equality)
                lo <= xi_i <= hi                       (joint limits, bounds)
                ee(xi_i) inside the workspace rectangle, i = 2..N
                ||ee(xi_{i+1}) - ee(xi_i)|| <= max_path_length * width / (N - 1)
                g(xi_i) within bounds, i = 2..N        (planner.constraints: PR2 tool
                                                        plane, approach, table)
                PR2: the table at 1/4, 1/2, 3/4 of every segment; the body
                (planner.body) at every waypoint and segment midpoint, in a second
                NLP used when the first's solution fails the checks

Every solution is re-checked in NumPy, for the PR2 with the dense check between
waypoints along the curve the animation plays (planner.body.path_violation,
planner.curve.joint_curve); one that fails is reported as failed.

The paper's v_i = exp(beta (b - f)) has f(ee(xi_i)) = 1 at every waypoint of a
feasible trajectory (the waypoint is reached within limits without collision,
so its end-effector position is reachable by definition); the cost uses that
identity rather than a smoothed f. b~ is a smooth interpolant of the belief
grid: normalised Gaussian kernel weights along x and y (a separable
Nadaraya-Watson smoother), b~(x, y) = k_x(x)^T B k_y(y), differentiable in q.
The static baseline c_s is the same problem with B = b0 everywhere.

The NLP is composed of the cost and constraint pieces of :mod:`planner.remp_nlp`, built
once per robot (``build_remp``) and solved many times, over CasADi's own evaluation of
its functions or, once loaded (:meth:`Remp.load_compiled`, :meth:`Remp.compile`), over
the same functions compiled to machine code (:mod:`planner.compiled`): the same solution
to the last bit, faster.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from planner import PlannerError, compiled
from planner.body import collision_model, path_violation
from planner.constraints import constraint_violation
from planner.remp_nlp import (
    BeliefCost,
    BodyRows,
    Bounds,
    ConfigurationRows,
    EachWaypoint,
    GoalRows,
    JointLimits,
    Problem,
    SmoothnessCost,
    StepRows,
    TableRows,
    WorkspaceRows,
)
from planner.robot import Robot

log = logging.getLogger("planner.remp")

TERMINAL_TOLERANCE = 1e-3  # m; a trajectory ending farther from its target is a failure
CONVERGED = ("Solve_Succeeded", "Solved_To_Acceptable_Level")
CONSTRAINT_TOLERANCE = 1e-5  # violation of joint limits / configuration constraints
# The NLP checks each segment's midpoint with its clearance widened by this share of the
# Lipschitz bound of every checked point's motion over the segment (sum_j rho_j |dq_j|).
MIDPOINT_LIPSCHITZ = 0.125
NEAR_MU_INIT = 1e-5  # Ipopt's initial barrier parameter from a guess near the solution
TABLE_FRACTIONS = (0.25, 0.5, 0.75)  # where along each segment the NLP checks the table
BETWEEN = "collision_between_waypoints"  # status of a solution that fails the dense check
# The NLPs compiled: the one every solve uses. The PR2's body NLP (its rows at every
# waypoint and midpoint) is rarely solved, and gcc -O1 had not compiled its 1.7 million
# instructions after 12 minutes and 9 GB of memory.
COMPILED_KINDS = ("base",)


class RempError(PlannerError):
    """A REMP solve failed; carries the solver's status."""

    def __init__(self, message: str, status: str):
        super().__init__(f"{message} (solver status: {status})")
        self.status = status


@dataclass(frozen=True)
class RempParams:
    n_waypoints: int = 20
    alpha: float = 1.0
    beta: float = 5.0
    lam: float = 1.0
    # Longest end-effector path, in workspace widths, shared evenly by the N - 1 steps:
    # consecutive waypoints are at most max_path_length / (N - 1) widths apart.
    max_path_length: float = 2.0
    belief_grid: int = 15  # belief-grid nodes along the workspace's x; y spaced alike
    tol: float = 1e-6
    max_iter: int = 300


@dataclass
class RempResult:
    """Outcome of one solve (shapes: q (N, n_q), ee (N, 2))."""

    success: bool
    status: str
    message: str
    iterations: int
    seconds: float
    objective: float
    q: np.ndarray
    ee: np.ndarray
    _x: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(0))
    _lam_x: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(0))
    _lam_g: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(0))
    _nlp: str = field(repr=False, default="base")  # which NLP solved it ("base" or "body")

    def raise_for_status(self) -> RempResult:
        if not self.success:
            raise RempError(self.message, self.status)
        return self

    def solver_stats(self) -> dict[str, Any]:
        return {"status": self.status, "iterations": self.iterations, "seconds": self.seconds}


def belief_grid_axes(robot: Robot, n_x: int) -> tuple[np.ndarray, ...]:
    """The belief grid's axes: ``n_x`` nodes along x, y (and z in 3D) spaced alike."""
    (x0, x1), (y0, y1) = robot.workspace["x"], robot.workspace["y"]
    spacing = (x1 - x0) / (n_x - 1)
    n_y = max(2, int(round((y1 - y0) / spacing)) + 1)
    if not robot.is_3d:
        return np.linspace(x0, x1, n_x), np.linspace(y0, y1, n_y)
    z0, z1 = robot.workspace["z"]
    n_z = max(2, int(round((z1 - z0) / spacing)) + 1)
    return np.linspace(x0, x1, n_x), np.linspace(y0, y1, n_y), np.linspace(z0, z1, n_z)


def _weights_np(values: np.ndarray, centres: np.ndarray) -> np.ndarray:
    k = np.exp(-0.5 * ((values[:, None] - centres[None]) / (centres[1] - centres[0])) ** 2)
    return k / k.sum(1, keepdims=True)


def smooth_belief_np(
    xs: np.ndarray,
    ys: np.ndarray,
    grid: np.ndarray,
    points: np.ndarray,
    zs: np.ndarray | None = None,
) -> np.ndarray:
    """NumPy twin of the NLP's belief interpolant, at points (M, 2) on the grid
    (nbx, nby), or (M, 3) on the grid (nbx, nby, nbz) over ``zs``; returns (M,)."""
    axes = (xs, ys) if zs is None else (xs, ys, zs)
    weights = [_weights_np(points[:, k], a) for k, a in enumerate(axes)]
    if zs is None:
        return np.einsum("mi,ij,mj->m", weights[0], grid, weights[1])
    return np.einsum("mi,ijk,mj,mk->m", weights[0], grid, weights[1], weights[2])


class Remp:
    """The REMP NLP for one robot, built once; :meth:`solve` many times."""

    def __init__(self, robot: Robot, params: RempParams):
        if params.n_waypoints < 3:
            raise ValueError(f"n_waypoints: expected >= 3, got {params.n_waypoints}")
        self.robot = robot
        self.params = params
        big_n = params.n_waypoints
        self.belief_axes = belief_grid_axes(robot, params.belief_grid)
        self.belief_xs, self.belief_ys = self.belief_axes[:2]
        #: the belief grid's heights (a 3D robot), else None
        self.belief_zs = self.belief_axes[2] if robot.is_3d else None
        t0 = time.perf_counter()

        belief_cost = BeliefCost(
            self.belief_xs, self.belief_ys, params.alpha, params.beta, zs=self.belief_zs
        )
        #: b~(point, belief): the smooth belief interpolant the cost uses
        self.belief_at = belief_cost.belief_at
        steps = StepRows.for_path(robot, params.max_path_length, big_n)
        box = WorkspaceRows.of(robot)
        problem = Problem(robot, big_n, int(np.prod(self.belief_shape)))
        # The rows in Ipopt's order: the goal, every step, then each waypoint's box and
        # configuration rows, then (the PR2) the table between waypoints. The body's rows
        # (planner.body) are a second NLP, the first's rows and then the body pairs at
        # every waypoint and segment midpoint; a solve uses it only when the first's
        # solution fails the dense check (the body is rarely in the way).
        problem.add(
            belief_cost,
            SmoothnessCost(params.lam),
            GoalRows(),
            EachWaypoint(steps),
            EachWaypoint(box, ConfigurationRows()),
            JointLimits.of(robot),
        )
        model = collision_model(robot)
        if model is not None:
            problem.add(TableRows(model, TABLE_FRACTIONS), BodyRows(model, MIDPOINT_LIPSCHITZ))
        # The path rows (step length, workspace box) only bind when the belief pulls the
        # path about; with a constant belief they are lifted and the solution is checked
        # against them instead.
        self._box_lo, self._box_hi = box.lo, box.hi
        self._max_step_sq = steps.max_sq
        self._lbx, self._ubx = problem.lbx, problem.ubx
        self._nlps = {kind: problem.nlp(kind) for kind in problem.kinds}
        self._bounds: dict[str, Bounds] = {kind: problem.bounds(kind) for kind in problem.kinds}

        # -- solver --------------------------------------------------------------
        self._opts = _solver_options(params)
        self._solvers: dict[tuple[str, str], Any] = {}
        # The same solvers over compiled NLP functions (planner.compiled), every mode of a
        # kind built when its library is loaded: the same iterates to the last bit, faster.
        self._compiled: dict[tuple[str, str], Any] = {}
        for mode in ("cold", "near", "warm"):
            self._solver("base", mode)
        self.build_seconds = time.perf_counter() - t0
        self._ik: Any = None

    # -- helpers ---------------------------------------------------------------------
    def _solver(self, kind: str, mode: str = "cold") -> Any:
        """NLP ``kind``'s ("base" or "body") solver for a start of ``mode``: "cold" (a
        joint-space line), "near" (a guess near the solution) or "warm" (a previous
        solution's primal and dual values); over the compiled library once one is loaded.
        Built when first used."""
        found = self._compiled.get((kind, mode))
        return found if found is not None else self._interpreted(kind, mode)

    def _interpreted(self, kind: str, mode: str) -> Any:
        """The solver over CasADi's own evaluation of the NLP (its virtual machine)."""
        if (kind, mode) not in self._solvers:
            self._solvers[kind, mode] = ca.nlpsol(
                self._solver_name(kind, mode), "ipopt", self._nlps[kind], self._opts[mode]
            )
        return self._solvers[kind, mode]

    @staticmethod
    def _solver_name(kind: str, mode: str) -> str:
        name = "remp" if kind == "base" else f"remp_{kind}"
        return name if mode == "cold" else f"{name}_{mode}"

    # -- compiled NLP functions (planner.compiled) --------------------------------------
    @property
    def compiled(self) -> tuple[str, ...]:
        """The NLPs ("base", "body") whose solves run over a compiled library."""
        return tuple(sorted({kind for kind, _ in self._compiled}))

    def library(self, cache_dir: Path | str, kind: str = "base") -> Path:
        """Where NLP ``kind``'s compiled library is (or would be) under ``cache_dir``."""
        return compiled.library(cache_dir, self._nlps[kind])

    def load_compiled(self, cache_dir: Path | str) -> list[str]:
        """Use the libraries of this robot's NLPs (those of :data:`COMPILED_KINDS`) found in
        ``cache_dir``'s compiled cache, each checked against CasADi's own evaluation
        first; returns the NLPs loaded. A library that fails the check (another NLP's, a
        damaged file) is not used, and the log says why."""
        loaded = []
        for kind in COMPILED_KINDS:
            if kind not in self._nlps or kind in self.compiled:
                continue
            path = self.library(cache_dir, kind)
            if not path.exists():
                continue
            try:
                self._use(kind, path)
            except compiled.CompileError as exc:
                log.warning("robot %s: not using %s: %s", self.robot.name, path, exc)
                continue
            loaded.append(kind)
        return loaded

    def compile(self, cache_dir: Path | str) -> dict[str, float]:
        """Compile the NLPs of :data:`COMPILED_KINDS` into ``cache_dir``'s cache (where not
        there yet) and use them; returns each one's compile seconds (0 when it was
        cached). Raises :class:`compiled.CompileError`."""
        spent = {}
        for kind in COMPILED_KINDS:
            if kind not in self._nlps or kind in self.compiled:
                continue
            path, seconds = compiled.build(
                self._interpreted(kind, "cold"), self._nlps[kind], cache_dir
            )
            self._use(kind, path)
            spent[kind] = seconds
        return spent

    def unload_compiled(self) -> None:
        """Solve over CasADi's own evaluation again (the compiled libraries stay cached)."""
        self._compiled.clear()

    def _use(self, kind: str, path: Path) -> None:
        compiled.verify(path, self._interpreted(kind, "cold"))
        built = {
            mode: ca.nlpsol(
                self._solver_name(kind, mode),
                "ipopt",
                str(path),
                {k: v for k, v in self._opts[mode].items() if k != "expand"},
            )
            for mode in self._opts
        }
        # Whole solvers swapped in: a solve under way in another thread keeps its own.
        self._compiled.update({(kind, mode): solver for mode, solver in built.items()})

    @property
    def belief_points(self) -> np.ndarray:
        """Belief-grid nodes of shape (nbx * nby [* nbz], dims), the order :meth:`solve`
        expects."""
        grids = np.meshgrid(*self.belief_axes, indexing="ij")
        return np.stack([g.ravel() for g in grids], axis=1)

    @property
    def belief_shape(self) -> tuple[int, ...]:
        """(nbx, nby), or (nbx, nby, nbz) in 3D."""
        return tuple(len(a) for a in self.belief_axes)

    def goal_configurations(self, start_q: np.ndarray, target: np.ndarray) -> list[np.ndarray]:
        """IK solutions at the target used for initial guesses (nearest first)."""
        from planner.reachability import pan_seeds, planar_ik_all

        if self.robot.kind == "planar":
            out = planar_ik_all(self.robot, target)
            return sorted(out, key=lambda g: float(np.linalg.norm(g - start_q)))
        if self._ik is None:
            from planner.ik import ik_solver

            self._ik = ik_solver(self.robot)
        res = self._ik.solve_multi(target, [start_q] + pan_seeds(self.robot, target))
        return [res.q] if res.reached else []

    def _nearest_turn(self, start_q: np.ndarray, goal: np.ndarray) -> np.ndarray:
        """``goal`` with each unbounded (continuous) joint turned by whole turns to within
        half a turn of the start: the same pose, reached without spinning the joint."""
        lo, hi = self.robot.limit_arrays()
        free = ~np.isfinite(lo) & ~np.isfinite(hi)
        goal = np.asarray(goal, dtype=float).copy()
        turn = np.round((goal - start_q) / (2 * np.pi))
        goal[free] -= 2 * np.pi * turn[free]
        return goal

    def _check_inputs(self, start_q, target, belief) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        start_q = np.asarray(start_q, dtype=float)
        target = np.asarray(target, dtype=float)
        belief = np.asarray(belief, dtype=float)
        if start_q.shape != (self.robot.n_q,):
            raise ValueError(f"start_q: expected shape ({self.robot.n_q},), got {start_q.shape}")
        if target.shape != (self.robot.dims,):
            raise ValueError(f"target: expected shape ({self.robot.dims},), got {target.shape}")
        if belief.shape != self.belief_shape:
            raise ValueError(f"belief: expected shape {self.belief_shape}, got {belief.shape}")
        return start_q, target, belief

    # -- solve ------------------------------------------------------------------------
    def solve(
        self,
        start_q: np.ndarray,
        target: np.ndarray,
        belief: np.ndarray,
        warm_start: RempResult | None = None,
        init: np.ndarray | None = None,
        goals: list[np.ndarray] | None = None,
        check: bool = True,
    ) -> RempResult:
        """Plan from ``start_q`` (n_q,) to ``target`` (2,) under ``belief`` (nbx, nby).

        ``belief`` is the human's belief at :attr:`belief_points` (reshaped to
        :attr:`belief_shape`); pass a constant b0 for the static cost. Without
        ``warm_start`` or ``init`` the initial guess is the joint-space line to
        each IK solution at the target (``goals``, each of shape (n_q,), or
        computed here, nearest to the start first); the first that succeeds is
        kept. ``init`` (N, n_q) gives one initial guess instead. With a
        constant belief the step and workspace-box rows are lifted and the
        solution is checked against them (re-solved with them if needed).
        ``check``
        raises :class:`RempError` on failure; otherwise the result says so.
        """
        start_q, target, belief = self._check_inputs(start_q, target, belief)
        p = np.concatenate([start_q, target, belief.ravel(order="F")])
        if warm_start is not None:
            res = self._attempt(p, warm_start._x, start_q, target, False, warm_from=warm_start)
            return res.raise_for_status() if check else res
        near = init is not None
        if init is not None:
            guesses = [np.asarray(init, dtype=float)]
        else:
            if goals is None:
                goals = self.goal_configurations(start_q, target)
            if not goals:
                result = self._failure("no IK solution at the target", "ik_failed", start_q)
                return result.raise_for_status() if check else result
            big_n = self.params.n_waypoints
            s = np.linspace(0.0, 1.0, big_n)[:, None]
            guesses = [
                start_q[None] + s * (self._nearest_turn(start_q, g) - start_q)[None] for g in goals
            ]
        constant = bool(np.ptp(belief) == 0.0)
        best: RempResult | None = None
        spent = 0.0
        for guess in guesses:
            if guess.shape != (self.params.n_waypoints, self.robot.n_q):
                raise ValueError(
                    f"init: expected shape ({self.params.n_waypoints}, {self.robot.n_q}), "
                    f"got {guess.shape}"
                )
            res = self._attempt(p, guess[1:].ravel(), start_q, target, constant, near=near)
            spent += res.seconds
            if best is None or (res.success, -res.objective) > (best.success, -best.objective):
                best = res
            if res.success:
                break  # goals come nearest first: the nearest one that works
        assert best is not None
        best.seconds = spent
        return best.raise_for_status() if check else best

    def _failure(self, message: str, status: str, start_q: np.ndarray) -> RempResult:
        q = np.repeat(start_q[None], self.params.n_waypoints, axis=0)
        return RempResult(False, status, message, 0, 0.0, float("inf"), q, self.robot.ee_np(q))

    def _attempt(
        self,
        p,
        x0,
        start_q,
        target,
        free: bool,
        warm_from: RempResult | None = None,
        near: bool = False,
    ) -> RempResult:
        """One solve from ``x0``, re-solved as needed: with the path rows bound (when they
        were lifted), then with the body's rows (when the solution fails the checks). A
        re-solve starts from the converged solution before it: near its own."""
        kind = "base" if warm_from is None else warm_from._nlp
        mode = "warm" if warm_from is not None else ("near" if near else "cold")
        res = self._run(kind, p, x0, start_q, target, free, warm_from, mode)
        spent = res.seconds
        if free and not res.success and _converged(res):
            # converged outside the box or with a long step: solve with them bound
            res = self._run(kind, p, res._x, start_q, target, False, mode="near")
            spent += res.seconds
        if kind == "base" and "body" in self._bounds and not res.success and _converged(res):
            # in the body's way (at or between waypoints): solve with its rows
            res = self._run("body", p, res._x, start_q, target, False, mode="near")
            spent += res.seconds
        res.seconds = spent
        return res

    def _run(
        self,
        kind,
        p,
        x0,
        start_q,
        target,
        free: bool,
        warm_from: RempResult | None = None,
        mode: str = "cold",
    ) -> RempResult:
        lbg, ubg, lbg_free, ubg_free = self._bounds[kind]
        kwargs: dict[str, Any] = dict(
            x0=np.clip(x0, self._lbx, self._ubx),
            p=p,
            lbx=self._lbx,
            ubx=self._ubx,
            lbg=lbg_free if free else lbg,
            ubg=ubg_free if free else ubg,
        )
        if warm_from is not None:
            kwargs.update(lam_x0=warm_from._lam_x, lam_g0=warm_from._lam_g)
        solver = self._solver(kind, mode)
        t0 = time.perf_counter()
        sol = solver(**kwargs)
        seconds = time.perf_counter() - t0
        stats = solver.stats()
        status = str(stats["return_status"])
        xv = np.asarray(sol["x"]).ravel()
        q = np.vstack([start_q[None], xv.reshape(self.params.n_waypoints - 1, self.robot.n_q)])
        ee = self.robot.ee_np(q)
        err = float(np.linalg.norm(ee[-1] - target))
        worst = float(constraint_violation(self.robot, q[1:]).max())
        outside = np.maximum(self._box_lo - ee[1:], ee[1:] - self._box_hi).max()
        step = float(np.max(np.sum(np.diff(ee, axis=0) ** 2, axis=1))) - self._max_step_sq
        worst = max(worst, float(outside), step)
        converged = bool(stats["success"]) or status in CONVERGED
        success = converged and err <= TERMINAL_TOLERANCE and worst <= CONSTRAINT_TOLERANCE
        between = path_violation(self.robot, q) if success else 0.0
        if success and between > CONSTRAINT_TOLERANCE:
            success, status = False, BETWEEN
        if success:
            message = "solved"
        elif not converged:
            message = f"Ipopt did not converge to a solution from this start to {target.tolist()}"
        elif between > CONSTRAINT_TOLERANCE:
            message = (
                f"solution rejected: the path between waypoints comes {between:.2e} m closer "
                f"to the body or the table than the dense check allows"
            )
        else:
            message = (
                f"solution rejected: terminal error {err:.2e} m, constraint violation {worst:.2e}"
            )
        result = RempResult(
            success=success,
            status=status,
            message=message,
            iterations=int(stats.get("iter_count", 0)),
            seconds=seconds,
            objective=float(sol["f"]),
            q=q,
            ee=ee,
            _x=xv,
            _lam_x=np.asarray(sol["lam_x"]).ravel(),
            _lam_g=np.asarray(sol["lam_g"]).ravel(),
            _nlp=kind,
        )
        return result


def _solver_options(params: RempParams) -> dict[str, dict[str, Any]]:
    """Ipopt's options for a start of each mode: "cold", "near" and "warm"."""
    base: dict[str, Any] = {
        "print_level": 0,
        "sb": "yes",
        "tol": params.tol,
        "acceptable_tol": 1e-4,
        "acceptable_iter": 5,
        "constr_viol_tol": 1e-8,
        "max_iter": params.max_iter,
    }
    cold: dict[str, Any] = {"expand": True, "print_time": False, "ipopt": base}
    # From a guess near the solution (the static solution given as ``init``, or a
    # converged solve re-solved with more rows) the barrier starts where it would end:
    # Ipopt's default mu_init = 0.1 spends a score of iterations walking away from that
    # guess and back (same optima, a third of the iterations).
    near: dict[str, Any] = {**cold, "ipopt": {**base, "mu_init": NEAR_MU_INIT}}
    warm: dict[str, Any] = {
        "expand": True,
        "print_time": False,
        "ipopt": {
            **base,
            "warm_start_init_point": "yes",
            "warm_start_bound_push": 1e-6,
            "warm_start_mult_bound_push": 1e-6,
            "mu_init": 1e-5,
        },
    }
    return {"cold": cold, "near": near, "warm": warm}


def _converged(res: RempResult) -> bool:
    """Ipopt converged (the result may still have failed the checks)."""
    return res.status in CONVERGED or res.status == BETWEEN


def build_remp(robot: Robot, params: RempParams | None = None) -> Remp:
    """Build the REMP NLP for ``robot`` once."""
    return Remp(robot, params or RempParams())
