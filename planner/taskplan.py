"""Task planning: which (start, target) pairs the demonstrations use.

- :func:`start_set` S: configurations near the neutral one (||q - q_n|| < a1),
  sampled deterministically (the neutral configuration first).
- :func:`target_set` G: reachable grid nodes farther than a2 from every
  end-effector position of S, chosen by farthest-point sampling.
- :func:`remp_t` (Algorithm 1), :func:`greedy` (the default), :func:`fixed_t`
  (Algorithm 3, exhaustive over ordered sequences of distinct pairs, refused
  beyond a budget) and :func:`incremental` (Algorithm 2).

Conditions (:func:`plan_condition`): *belief* runs the configured selection with
the belief cost (``cost="belief"``: the simulated human's current belief); *static*
demonstrates belief's own (start, target) pairs, in belief's order, with the static
cost (``cost="static"``: the uniform prior b0), so the two differ only in the
trajectory: a functional robot has no model of the human to choose its tasks with.
*static_own* (a sensitivity variant, never in the bundle) runs the selection itself
with the static cost, each candidate scored by sigma after its own trajectory under
the belief of static's previous demonstrations.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from planner import PlannerError
from planner import belief as bm
from planner.config import TaskPlanParams
from planner.reachability import GroundTruth
from planner.remp import Remp, RempResult
from planner.robot import Robot

Pair = tuple[int, int]  # (start index in S, target index in G)


def start_set(robot: Robot, params: TaskPlanParams, seed: int) -> np.ndarray:
    """S of shape (n_starts, n_q): the neutral configuration, then seeded samples."""
    rng = np.random.default_rng(seed)
    lo, hi = robot.limit_arrays()
    out = [robot.neutral_q.copy()]
    ik = None
    if robot.constrained:
        from planner.ik import ik_solver

        ik = ik_solver(robot)
    tries = 0
    while len(out) < params.n_starts:
        tries += 1
        if tries > 200 * params.n_starts:
            raise PlannerError(f"robot {robot.name}: could not sample S within a1={params.a1}")
        direction = rng.normal(size=robot.n_q)
        direction /= np.linalg.norm(direction)
        q = robot.neutral_q + direction * params.a1 * rng.uniform(0.5, 0.95)
        q = np.clip(q, lo, hi)
        if ik is not None:  # onto the tool plane, collision-free, near the sample
            res = ik.solve(robot.ee_np(q), q)
            if not res.reached:
                continue
            q = res.q
        if np.linalg.norm(q - robot.neutral_q) < params.a1:
            out.append(q)
    return np.array(out)


def target_set(
    robot: Robot, gt: GroundTruth, starts: np.ndarray, params: TaskPlanParams
) -> tuple[np.ndarray, np.ndarray]:
    """G as (targets (n_targets, dims), IK solutions (n_targets, n_q)) from the grid."""
    inside = gt.inside_distance()  # distance to an unreachable node
    pts = gt.points
    margin_ok = inside.ravel() >= params.target_margin * robot.workspace_scale
    ee_s = robot.ee_np(starts)
    far = np.min(np.linalg.norm(pts[:, None] - ee_s[None], axis=2), axis=1)
    eligible = np.flatnonzero(margin_ok & (far > params.a2 * robot.workspace_scale))
    if len(eligible) < params.n_targets:
        raise PlannerError(
            f"robot {robot.name}: only {len(eligible)} grid nodes qualify for G "
            f"(a2={params.a2}, target_margin={params.target_margin}); need {params.n_targets}"
        )
    chosen = [int(eligible[np.argmax(far[eligible])])]
    dist = np.linalg.norm(pts[eligible] - pts[chosen[0]], axis=1)
    while len(chosen) < params.n_targets:
        k = int(eligible[np.argmax(dist)])
        chosen.append(k)
        dist = np.minimum(dist, np.linalg.norm(pts[eligible] - pts[k], axis=1))
    q_ik = gt.q_ik.reshape(-1, gt.q_ik.shape[-1])[chosen]
    return pts[chosen], q_ik


@dataclass
class Demo:
    """One planned demonstration."""

    pair: Pair | None
    start_q: np.ndarray  # (n_q,)
    target: np.ndarray  # (dims,)
    result: RempResult

    @property
    def path(self) -> np.ndarray:
        return self.result.ee


@dataclass
class Planner:
    """Everything one robot's planning needs: model, ground truth, solver, S and G."""

    robot: Robot
    remp: Remp
    gt: GroundTruth
    model: bm.BeliefModel
    starts: np.ndarray  # S, (n_s, n_q)
    targets: np.ndarray  # G, (n_g, dims)
    target_q: np.ndarray  # IK solution per target, (n_g, n_q)
    failures: list[str] = field(default_factory=list)
    _static: dict[Pair, RempResult] = field(default_factory=dict)
    _belief_previous: dict[Pair, RempResult] = field(default_factory=dict)
    solves: int = 0

    def begin(self) -> None:
        """Forget warm starts and failures: each selection starts from the same state."""
        self._belief_previous.clear()
        self.failures.clear()

    @property
    def pairs(self) -> list[Pair]:
        return [(s, g) for s in range(len(self.starts)) for g in range(len(self.targets))]

    def belief_on_grid(self, paths: Sequence[np.ndarray]) -> np.ndarray:
        return bm.belief_after(self.model, self.gt.points, paths, self.robot.workspace_scale)

    def sigma(self, paths: Sequence[np.ndarray]) -> float:
        return bm.calibration_error(self.belief_on_grid(paths), self.gt.flat)

    def goals_for(self, target_q: np.ndarray) -> list[np.ndarray]:
        if self.robot.kind == "planar":
            return []  # the solver's closed form gives both elbow branches
        return [target_q]

    def solve_static(
        self, start_q: np.ndarray, target: np.ndarray, target_q: np.ndarray, check: bool = True
    ) -> RempResult:
        """The static-cost solve from ``start_q`` to ``target``, toward the cached IK
        solution ``target_q`` (PR2). When that fails, it is retried toward the IK
        solutions solved from this start (:meth:`Remp.goal_configurations`): the cached
        one, found by the ground truth's scan, can be of an arm pose that this start
        reaches only through the table or the body (another elbow or wrist branch), so
        that Ipopt finds no feasible path from the joint-space line to it. The retry's
        solution passes the same checks; the first that succeeds is kept."""
        b0 = np.full(self.remp.belief_shape, self.model.prior)
        self.solves += 1
        goals = self.goals_for(target_q) or None
        res = self.remp.solve(start_q, target, b0, goals=goals, check=False)
        if not res.success and goals:
            other = [
                g
                for g in self.remp.goal_configurations(start_q, target)
                if not any(np.allclose(g, h, atol=1e-6) for h in goals)
            ]
            if other:
                retry = self.remp.solve(start_q, target, b0, goals=other, check=False)
                spent = res.seconds + retry.seconds
                res = retry if retry.success else res
                res.seconds = spent
        return res.raise_for_status() if check else res

    def static_for(self, pair: Pair) -> RempResult:
        if pair not in self._static:
            s, g = pair
            self._static[pair] = self.solve_static(
                self.starts[s], self.targets[g], self.target_q[g], check=False
            )
        return self._static[pair]

    def trajectory(self, pair: Pair, paths: Sequence[np.ndarray], cost: str) -> RempResult:
        """REMP for ``pair`` after ``paths``; ``cost`` is ``"belief"`` or ``"static"``.

        A belief solve is warm-started from this pair's previous belief solution
        (the previous step of the selection, under a belief one demonstration
        older), else initialised with the static solution, else with the joint-space
        line; the first that succeeds is kept. Before any demonstration the belief
        is b0 everywhere, the belief cost is the static one, and so is the solution.
        """
        if cost not in ("belief", "static"):
            raise ValueError(f"cost: expected 'belief' or 'static', got {cost!r}")
        static = self.static_for(pair)
        if cost == "static" or not static.success or not paths:
            return static
        s, g = pair
        belief = bm.belief_after(
            self.model, self.remp.belief_points, paths, self.robot.workspace_scale
        ).reshape(self.remp.belief_shape)
        start, target = self.starts[s], self.targets[g]
        attempts: list[dict] = []
        previous = self._belief_previous.get(pair)
        if previous is not None:
            attempts.append({"warm_start": previous})
        attempts.append({"init": static.q})
        attempts.append({"goals": self.goals_for(self.target_q[g]) or None})
        res = static
        for kwargs in attempts:
            self.solves += 1
            res = self.remp.solve(start, target, belief, check=False, **kwargs)
            if res.success:
                self._belief_previous[pair] = res
                break
        return res

    def demo(self, pair: Pair, paths: Sequence[np.ndarray], cost: str) -> Demo | None:
        res = self.trajectory(pair, paths, cost)
        if not res.success:
            self.failures.append(f"pair {pair} ({cost}): {res.status}: {res.message}")
            return None
        s, g = pair
        return Demo(pair, self.starts[s].copy(), self.targets[g].copy(), res)


def remp_t(planner: Planner, pairs: Sequence[Pair], cost: str) -> list[Demo]:
    """Algorithm 1: REMP for each pair in order, updating the belief in between."""
    planner.begin()
    demos: list[Demo] = []
    for pair in pairs:
        demo = planner.demo(pair, [d.path for d in demos], cost)
        if demo is None:
            raise PlannerError(f"REMP-T: {planner.failures[-1]}")
        demos.append(demo)
    return demos


def greedy_step(
    planner: Planner,
    paths: Sequence[np.ndarray],
    used: set[Pair],
    cost: str = "belief",
    trials: dict[Pair, Demo] | None = None,
) -> Demo:
    """One step of :func:`greedy` after ``paths``: the unused pair whose trajectory leaves
    the lowest sigma under ``planner.model`` (ties: first). ``trials``, if given, receives
    every pair's trajectory of this step (the live planner keeps them)."""
    paths = list(paths)
    best: tuple[float, Demo] | None = None
    for pair in planner.pairs:
        if pair in used:
            continue
        demo = planner.demo(pair, paths, cost)
        if demo is None:
            continue
        if trials is not None:
            trials[pair] = demo
        sigma = planner.sigma(paths + [demo.path])
        if best is None or sigma < best[0]:
            best = (sigma, demo)
    if best is None:
        last = planner.failures[-1] if planner.failures else "none"
        raise PlannerError(
            f"robot {planner.robot.name}: no candidate pair could be planned for demo "
            f"{len(paths) + 1}; last failure: {last}"
        )
    return best[1]


def greedy(
    planner: Planner, n_demos: int, cost: str, trials: list[dict[Pair, Demo]] | None = None
) -> list[Demo]:
    """At each t the unused pair whose trajectory leaves the lowest sigma (ties: first).
    ``trials``, if given, receives each step's trajectories of every pair tried."""
    planner.begin()
    demos: list[Demo] = []
    used: set[Pair] = set()
    for _ in range(n_demos):
        step: dict[Pair, Demo] = {}
        if trials is not None:
            trials.append(step)
        demo = greedy_step(planner, [d.path for d in demos], used, cost, step)
        demos.append(demo)
        assert demo.pair is not None
        used.add(demo.pair)
    return demos


def enumeration_size(n_pairs: int, n_demos: int) -> int:
    """Search-tree nodes of Algorithm 3: sum over t <= T of P! / (P - t)!."""
    return sum(math.perm(n_pairs, t) for t in range(1, n_demos + 1))


def _check_budget(planner: Planner, n_demos: int, budget: int, what: str) -> int:
    size = enumeration_size(len(planner.pairs), n_demos)
    if size > budget:
        raise PlannerError(
            f"{what}: enumerating ordered sequences of {n_demos} distinct pairs from "
            f"|S| x |G| = {len(planner.starts)} x {len(planner.targets)} = {len(planner.pairs)} "
            f"needs {size} REMP solves, over the budget of {budget}; use the greedy selector, "
            f"smaller n_starts/n_targets, or raise taskplan.budget"
        )
    return size


def fixed_t(
    planner: Planner, n_demos: int, cost: str, budget: int, _cache: dict | None = None
) -> tuple[list[Demo], float]:
    """Algorithm 3: the ordered sequence of ``n_demos`` distinct pairs with the lowest sigma.

    Depth-first over the search tree, each prefix planned once. Returns the
    demos and their sigma.
    """
    _check_budget(planner, n_demos, budget, "Algorithm 3")
    if _cache is None:
        planner.begin()
    cache: dict[tuple[Pair, ...], Demo | None] = {} if _cache is None else _cache
    best: tuple[float, list[Demo]] | None = None

    def visit(prefix: tuple[Pair, ...], demos: list[Demo]) -> None:
        nonlocal best
        if len(prefix) == n_demos:
            sigma = planner.sigma([d.path for d in demos])
            if best is None or sigma < best[0]:
                best = (sigma, list(demos))
            return
        for pair in planner.pairs:
            if pair in prefix:
                continue
            key = prefix + (pair,)
            if key not in cache:
                cache[key] = planner.demo(pair, [d.path for d in demos], cost)
            demo = cache[key]
            if demo is not None:
                visit(key, demos + [demo])

    visit((), [])
    if best is None:
        raise PlannerError(f"Algorithm 3: no sequence of {n_demos} pairs could be planned")
    return best[1], best[0]


def incremental(planner: Planner, cost: str, params: TaskPlanParams) -> list[Demo]:
    """Algorithm 2: Algorithm 3 for T = 1, 2, ... until sigma stops falling by epsilon."""
    planner.begin()
    cache: dict = {}  # prefixes are shared between T and T + 1
    previous = planner.sigma([])
    best: list[Demo] = []
    for t in range(1, params.max_demos + 1):
        if best and enumeration_size(len(planner.pairs), t) > params.budget:
            planner.failures.append(f"Algorithm 2 stopped at T = {t - 1}: T = {t} is over budget")
            break
        demos, sigma = fixed_t(planner, t, cost, params.budget, _cache=cache)
        best = demos
        if previous - sigma < params.epsilon:
            break
        previous = sigma
    return best


def on_pairs(planner: Planner, demos: Sequence[Demo], cost: str) -> list[Demo]:
    """REMP-T (Algorithm 1) with ``cost`` over the pairs of ``demos``, in their order.

    The planner's earlier failures are kept (REMP-T itself starts afresh).
    """
    failures = list(planner.failures)
    pairs = []
    for d in demos:
        if d.pair is None:
            raise PlannerError("on_pairs: a demonstration without a (start, target) pair")
        pairs.append(d.pair)
    out = remp_t(planner, pairs, cost)
    planner.failures[:0] = failures
    return out


# The methods the planner can plan demonstrations with. Not the study's conditions
# (planner.stimuli.CONDITIONS, app.vocabulary.CONDITIONS): static_own is planned for the
# simulations only, and traversal and adaptive are not planned here.
PLANNED_METHODS = ("belief", "static", "static_own")


def plan_condition(
    planner: Planner,
    kind: str,
    n_demos: int,
    params: TaskPlanParams,
    belief_demos: Sequence[Demo] | None = None,
) -> list[Demo]:
    """The demonstrations of method ``kind`` (one of :data:`PLANNED_METHODS`).

    ``belief``: the configured selection with the belief cost. ``static``: belief's
    pairs in belief's order with the static cost (``belief_demos`` if given, else
    belief's selection is run first). ``static_own``: the selection with the static cost.
    """
    if kind == "belief":
        return select(planner, n_demos, "belief", params)
    if kind == "static":
        if belief_demos is None:
            belief_demos = select(planner, n_demos, "belief", params)
        return on_pairs(planner, belief_demos, "static")
    if kind == "static_own":
        return select(planner, n_demos, "static", params)
    raise PlannerError(f"unknown method {kind!r}; expected one of {list(PLANNED_METHODS)}")


def select(planner: Planner, n_demos: int, cost: str, params: TaskPlanParams) -> list[Demo]:
    """The configured selector."""
    if params.selector == "greedy":
        return greedy(planner, n_demos, cost)
    if params.selector == "fixed_t":
        return fixed_t(planner, n_demos, cost, params.budget)[0]
    if params.selector == "incremental":
        return incremental(planner, cost, params)
    raise PlannerError(f"unknown selector {params.selector!r}")
