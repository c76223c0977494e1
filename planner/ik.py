"""Inverse kinematics onto a workspace point, as a small CasADi NLP.

Used by the ground truth (is this table-plane point reachable?), by the start
set S (project a perturbed neutral configuration onto the tool plane) and for
REMP's initial guesses. The problem is built once per robot and solved many
times with parameters.

    minimise    ||ee(q) - target||^2 + mu ||q - q_seed||^2
    subject to  joint limits, configuration constraints (planner.constraints)

The point is reachable when the minimum distance is below ``tolerance``:
the distance form always has a solution, so a local failure shows as a
distance rather than as an unreliable infeasibility verdict.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from planner.constraints import configuration_constraints, constraint_violation
from planner.robot import Robot

REACH_TOLERANCE = 1e-4  # m; below this the target counts as reached
FEASIBILITY_TOLERANCE = 1e-6  # largest violation of a limit or configuration constraint


@dataclass(frozen=True)
class IkResult:
    q: np.ndarray  # of shape (n_q,)
    distance: float  # m, from the tool to the target
    feasible: bool  # configuration constraints hold (within 1e-6)
    status: str

    @property
    def reached(self) -> bool:
        return self.feasible and self.distance < REACH_TOLERANCE

    @property
    def success(self) -> bool:
        """The target is reached by a configuration that satisfies every constraint."""
        return self.reached

    @property
    def message(self) -> str:
        if self.reached:
            return f"reached within {self.distance:.2e} m ({self.status})"
        if not self.feasible:
            return f"no configuration within the constraints ({self.status})"
        return (
            f"closest approach {self.distance:.4f} m, above the {REACH_TOLERANCE:g} m "
            f"tolerance ({self.status})"
        )


class IkSolver:
    """Built once per robot; :meth:`solve` many times."""

    def __init__(self, robot: Robot, mu: float = 1e-6, max_iter: int = 200):
        self.robot = robot
        n = robot.n_q
        # decision variables and parameters
        q = ca.SX.sym("q", n)
        target = ca.SX.sym("target", robot.dims)
        seed = ca.SX.sym("seed", n)
        # objective
        err = robot.ee_ca(q) - target
        objective = ca.dot(err, err) + mu * ca.dot(q - seed, q - seed)
        # constraints: the (sample, shape) pairs REMP carries; every answer is checked
        # against all of them (constraint_violation) and re-solved with all if it fails
        cons = configuration_constraints(robot, q, pairs="nlp")
        self._lbg, self._ubg = cons.lbg, cons.ubg
        self._lbx, self._ubx = robot.limit_arrays()
        # solver
        nlp = {"x": q, "p": ca.vertcat(target, seed), "f": objective, "g": cons.g}
        opts: dict[str, Any] = {
            "expand": True,
            "print_time": False,
            "ipopt": {
                "print_level": 0,
                "sb": "yes",
                "max_iter": max_iter,
                "tol": 1e-10,
                "acceptable_tol": 1e-8,
                "constr_viol_tol": 1e-8,
            },
        }
        self._solver = ca.nlpsol("ik", "ipopt", nlp, opts)
        full = configuration_constraints(robot, q, pairs="all")
        self._full: Any = None
        if full.size != cons.size:
            nlp_full = {**nlp, "g": full.g}
            self._full = (ca.nlpsol("ik_full", "ipopt", nlp_full, opts), full.lbg, full.ubg)

    def solve(self, target: np.ndarray, seed: np.ndarray) -> IkResult:
        """IK for ``target`` of shape (dims,) from ``seed`` of shape (n_q,)."""
        target = np.asarray(target, dtype=float).reshape(self.robot.dims)
        seed = np.asarray(seed, dtype=float).reshape(self.robot.n_q)
        x0 = np.clip(seed, self._lbx + 1e-6, self._ubx - 1e-6)
        res = self._run(self._solver, self._lbg, self._ubg, x0, target, seed)
        if self._full is not None and not res.feasible and res.distance < REACH_TOLERANCE:
            # a pair the reduced problem leaves out is violated: solve with every pair
            solver, lbg, ubg = self._full
            res = self._run(solver, lbg, ubg, res.q, target, seed)
        return res

    def _run(self, solver, lbg, ubg, x0, target, seed) -> IkResult:
        sol = solver(
            x0=x0,
            p=np.concatenate([target, seed]),
            lbx=self._lbx,
            ubx=self._ubx,
            lbg=lbg,
            ubg=ubg,
        )
        q = np.asarray(sol["x"]).ravel()
        status = solver.stats()["return_status"]
        dist = float(np.linalg.norm(self.robot.ee_np(q) - target))
        # every configuration constraint (all collision pairs) and the joint limits
        feasible = bool(constraint_violation(self.robot, q)[0] <= FEASIBILITY_TOLERANCE)
        return IkResult(q=q, distance=dist, feasible=feasible, status=status)

    def solve_multi(self, target: np.ndarray, seeds: list[np.ndarray]) -> IkResult:
        """First reaching solution over ``seeds`` (in order), else the closest one."""
        best: IkResult | None = None
        for seed in seeds:
            res = self.solve(target, seed)
            if res.reached:
                return res
            if best is None or (res.feasible, -res.distance) > (best.feasible, -best.distance):
                best = res
        assert best is not None
        return best


_SOLVERS: dict[tuple[str, str], IkSolver] = {}
_SOLVERS_LOCK = threading.Lock()


def ik_solver(robot: Robot) -> IkSolver:
    """The robot's solver, built once per process (building it costs far more than a solve).

    Keyed by the robot's name and file hash, so a changed robot file gets a new one.
    """
    key = (robot.name, robot.sha256)
    with _SOLVERS_LOCK:
        solver = _SOLVERS.get(key)
        if solver is None:
            solver = _SOLVERS[key] = IkSolver(robot)
    return solver
