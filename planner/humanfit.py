"""The human belief model fitted to people's answers, by maximum likelihood.

Pure NumPy/SciPy: no database, no web framework. The study server fits the participants'
reachability estimates with it (docs/protocol.md, section 8), and a caller that has one
person's answers (for instance probes asked between demonstrations) can fit those alone,
with some parameters fixed, without the intervals (the fast path).

The response model (docs/belief-model.md, "Fitting the model"): after watching the
demonstrations ``xi_1..xi_T`` a person's belief at a point x is the model's b(x)
(:mod:`planner.belief`, with the prior b0 fixed), and their answer "reachable" at x is a
Bernoulli draw with

    p(x) = lapse / 2 + (1 - lapse) * s(logit b(x) / tau),    s = the logistic function

i.e. with probability ``lapse`` the answer is a coin flip, otherwise the belief read with
the sharpness ``tau``. tau = 1 is the reader who marks x with probability b(x) exactly
(s(logit b) = b); tau -> 0 is the planner's simulated participant, who marks {b > 0.5};
tau > 1 reads flatter than b. The answers are independent given the parameters. For the
mixture the parameters are gamma, weight, d0, lapse and tau; for the noisy-OR gamma,
lapse and tau.

Data come as :class:`Block` values: the normalised squared distances of the query points
to each demonstration's path, computed once (the only geometry the likelihood needs), and,
per point, how many answers there are and how many of them said "reachable". People who
watched the same demonstrations and answered at the same points share one block (their
answers are sufficient as counts), so a likelihood evaluation costs one pass over
(demonstrations x distinct points), whatever the number of people.

Estimates: L-BFGS-B on transformed parameters (log gamma, log d0, log tau, logit weight,
logit lapse) within :data:`BOUNDS`, with the analytic gradient, from several starts.

95 % intervals: profile likelihood, the values whose profile log-likelihood is within
c * chi2(1, 0.95) / 2 = c * 1.92 of the maximum. A person's answers are not independent
draws (one person has one gamma, one lapse rate, one way of reading their belief), so
when the blocks carry their answers person by person the factor c >= 1 of each parameter
is its participant-level sandwich variance over the model's (the cluster-robust
variance H^-1 J H^-1, J summing the participants' scores, over H^-1): the profile's
shape, with the width the participants' spread implies (a robust likelihood in the sense
of Royall and Tsou, 2003; for one parameter at a time, the adjustment of Chandler and
Bate, 2007). Without them c = 1 and a note says so. Where the
profile stays above the target up to a search bound, the interval ends at the bound and
:attr:`ParameterFit.open_ends` says so (the data do not bound the parameter on that side).
"""

from __future__ import annotations

import contextlib
import ctypes
import math
import threading
import time
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from scipy import optimize, special, stats

from planner.belief import BeliefModel, make_model, squared_distance_to_path

if TYPE_CHECKING:
    from planner.config import Config

PARAMETERS: dict[str, tuple[str, ...]] = {
    "mixture": ("gamma", "weight", "d0", "lapse", "tau"),
    "noisy_or": ("gamma", "lapse", "tau"),
}
"""The fitted parameters of each belief kind, in the order of the results: the belief
model's, then the response's (the lapse rate and the sharpness tau)."""

BERNOULLI_TAU = 1.0
"""tau of the reader who marks each point with probability b(x) (``fixed={"tau": 1}``)."""

BOUNDS: dict[str, tuple[float, float]] = {
    "gamma": (1.0, 1e5),
    "weight": (1e-4, 1.0 - 1e-6),
    "d0": (1e-5, 1.0),
    "lapse": (1e-6, 0.999),
    "tau": (1e-2, 1e2),
}
"""The search box (natural units). d0 is a squared distance in workspace widths squared;
at tau = 0.01 a point whose b is 0.51 is marked 98 % of the time (the threshold reader,
to the precision any study has)."""

DEFAULTS: dict[str, float] = {
    "gamma": 300.0,
    "weight": 0.5,
    "d0": 0.01,
    "lapse": 0.05,
    "tau": BERNOULLI_TAU,
}
"""The first start when none is given: the planner's belief model, a small lapse and the
Bernoulli reader."""

PROFILE_DROP = float(stats.chi2.ppf(0.95, 1) / 2.0)  # 1.9207...
LOG_PARAMETERS = frozenset({"gamma", "d0", "tau"})  # optimised as log x; the others as logit x


# -- data ------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Block:
    """Answers at some points after the same demonstrations.

    ``distances`` (T, M): normalised squared distance (squared distance / workspace
    width^2) of each of M points to each of the T demonstrations' paths, in the order
    shown; ``selected`` and ``answered`` (M,): how many answers said "reachable" and how
    many answers there are at each point; ``participants``: who answered (for counting).
    ``answers`` (R, M), optional: the same answers person by person (1.0 "reachable",
    0.0 not, NaN not answered), ``rows`` naming each row's person; the participant-level
    intervals need them (a person's answers are not independent draws), the estimates
    only the counts.
    """

    distances: np.ndarray
    selected: np.ndarray
    answered: np.ndarray
    participants: frozenset[str] = frozenset()
    answers: np.ndarray | None = None
    rows: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        d = np.asarray(self.distances, dtype=float)
        if d.ndim != 2:
            raise ValueError(f"distances: expected shape (T, M), got {d.shape}")
        m = d.shape[1]
        k = np.asarray(self.selected, dtype=float)
        n = np.asarray(self.answered, dtype=float)
        if k.shape != (m,) or n.shape != (m,):
            raise ValueError(f"selected and answered: expected shape ({m},)")
        if np.any(k < 0) or np.any(k > n) or not np.all(np.isfinite(d)) or np.any(d < 0):
            raise ValueError("expected 0 <= selected <= answered and finite distances >= 0")
        object.__setattr__(self, "distances", d)
        object.__setattr__(self, "selected", k)
        object.__setattr__(self, "answered", n)
        rows = tuple(str(r) for r in self.rows)
        if self.answers is not None:
            a = np.asarray(self.answers, dtype=float)
            if a.ndim != 2 or a.shape[1] != m or len(rows) != a.shape[0]:
                raise ValueError(
                    f"answers: expected shape (len(rows), {m}) = ({len(rows)}, {m}), got {a.shape}"
                )
            given = ~np.isnan(a)
            if np.any(given & (a != 0.0) & (a != 1.0)):
                raise ValueError("answers: expected 1.0, 0.0 or NaN")
            if not (
                np.array_equal(given.sum(axis=0), n)
                and np.array_equal(np.where(given, a, 0.0).sum(axis=0), k)
            ):
                raise ValueError("answers: their counts differ from selected and answered")
            if len(set(rows)) != len(rows):
                raise ValueError("rows: a person has one row per block")
            object.__setattr__(self, "answers", a)
        elif rows:
            raise ValueError("rows: expected with answers only")
        object.__setattr__(self, "rows", rows)
        object.__setattr__(self, "participants", frozenset(self.participants) | set(rows))

    @property
    def n_demos(self) -> int:
        return int(self.distances.shape[0])

    @property
    def n_points(self) -> int:
        """The number of answers (Bernoulli draws) in the block."""
        return int(self.answered.sum())


def path_distances(paths: Sequence[np.ndarray], points: np.ndarray, scale: float) -> np.ndarray:
    """(T, M): each of ``points`` (M, 2) to each path (K, 2), squared, over ``scale``^2."""
    points = np.asarray(points, dtype=float).reshape(-1, 2)
    if not paths:
        return np.zeros((0, len(points)))
    return np.vstack([squared_distance_to_path(points, p) / scale**2 for p in paths])


def block_of(
    distances: np.ndarray,
    answers: np.ndarray | Sequence[Sequence[bool]] | Sequence[bool],
    participants: Iterable[str] = (),
) -> Block:
    """A block from ``distances`` (T, M) (:func:`path_distances`) and ``answers``: (M,) for
    one person or (R, M) for R people who watched the same paths, True = "reachable"; a
    NaN (float input) is a point not answered. ``participants``: one name per row of
    ``answers`` (kept person by person for the participant-level intervals), or none."""
    d = np.asarray(distances, dtype=float)
    a = np.asarray(answers, dtype=float)
    if a.ndim == 1:
        a = a[None, :]
    if a.ndim != 2 or d.ndim != 2 or a.shape[1] != d.shape[1]:
        raise ValueError(f"answers: expected shape (R, {d.shape[-1]}), got {a.shape}")
    people = tuple(str(p) for p in participants)
    if people and len(people) != a.shape[0]:
        raise ValueError(f"participants: expected one per row of answers ({a.shape[0]})")
    given = ~np.isnan(a)
    return Block(
        distances=d,
        selected=np.where(given, a, 0.0).sum(axis=0),
        answered=given.sum(axis=0).astype(float),
        answers=a if people else None,
        rows=people,
    )


def observe(
    paths: Sequence[np.ndarray],
    points: np.ndarray,
    scale: float,
    answers: np.ndarray | Sequence[Sequence[bool]] | Sequence[bool],
    participants: Iterable[str] = (),
) -> Block:
    """A block from demonstration ``paths`` (end-effector paths (K, 2), in the order shown),
    query ``points`` (M, 2), the workspace width ``scale`` (m) and ``answers`` as in
    :func:`block_of`."""
    return block_of(path_distances(paths, points, scale), answers, participants)


class _Data:
    """The blocks stacked into one (T_max, M) array with a mask (points without answers
    dropped), so one likelihood evaluation is a handful of vectorised operations; and,
    when every block has its answers person by person, those answers one by one
    (``who``, ``column``, ``answer``), for the participant-level intervals."""

    def __init__(self, blocks: Sequence[Block]) -> None:
        blocks = [b for b in blocks if b.n_points > 0]
        t_max = max((b.n_demos for b in blocks), default=0)
        columns, masks, ks, ns = [], [], [], []
        for b in blocks:
            keep = b.answered > 0
            d = np.zeros((t_max, int(keep.sum())))
            mask = np.zeros_like(d)
            d[: b.n_demos] = b.distances[:, keep]
            mask[: b.n_demos] = 1.0
            columns.append(d)
            masks.append(mask)
            ks.append(b.selected[keep])
            ns.append(b.answered[keep])
        self.d = np.hstack(columns) if columns else np.zeros((0, 0))
        self.mask = np.hstack(masks) if masks else np.zeros((0, 0))
        self.k = np.concatenate(ks) if ks else np.zeros(0)
        self.n = np.concatenate(ns) if ns else np.zeros(0)
        self.n_points = int(self.n.sum())
        self.full = bool(np.all(self.mask > 0))  # every point after the same number of demos
        self.participants = frozenset().union(*(b.participants for b in blocks))
        self.clusters: tuple[str, ...] = ()
        self.who = self.column = np.zeros(0, dtype=int)
        self.answer = np.zeros(0)
        if blocks and all(b.answers is not None for b in blocks):
            self._by_person(blocks)

    def _by_person(self, blocks: Sequence[Block]) -> None:
        index: dict[str, int] = {}
        who, column, answer = [], [], []
        offset = 0
        for b in blocks:
            assert b.answers is not None
            keep = b.answered > 0
            columns = np.full(len(keep), -1)
            columns[keep] = offset + np.arange(int(keep.sum()))
            offset += int(keep.sum())
            rows, points = np.nonzero(~np.isnan(b.answers))
            people = np.array([index.setdefault(name, len(index)) for name in b.rows], dtype=int)
            who.append(people[rows])
            column.append(columns[points])
            answer.append(b.answers[rows, points])
        self.clusters = tuple(index)
        self.who = np.concatenate(who)
        self.column = np.concatenate(column)
        self.answer = np.concatenate(answer)


# -- the likelihood --------------------------------------------------------------------------


PRODUCT_LIMIT = 600.0
"""Below this bound on T gamma d0 the likelihood ratios L are multiplied in floating point
(no overflow: L <= w exp(gamma d0) + 1 - w), one exp per (demonstration, point) and one log
per point; above it, summed as logs."""


def _log_odds_mixture(
    data: _Data, gamma: float, weight: float, d0: float, prior: float, grad: bool
) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """logit b at each point and, if ``grad``, its derivatives (M,) with respect to
    log gamma, logit weight and log d0."""
    log_e = -gamma * (data.d - d0)
    if data.d.shape[0] * gamma * d0 < PRODUCT_LIMIT:
        # L = w exp(-gamma (d - d0)) + 1 - w; a padded demonstration (mask 0) has L = 1
        kernel = weight * np.exp(log_e)
        ratio = kernel + (1.0 - weight)
        if not data.full:
            ratio = np.where(data.mask > 0, ratio, 1.0)
        x = special.logit(prior) + np.log(np.prod(ratio, axis=0))
        if not grad:
            return x, {}
        r = kernel / ratio  # w E / L, the share of the kernel in L
    else:
        log_w, log_1w = math.log(weight), math.log1p(-weight)
        ell = np.logaddexp(log_w + log_e, log_1w)  # log L
        x = special.logit(prior) + np.sum(ell * data.mask, axis=0)
        if not grad:
            return x, {}
        r = np.exp(log_w + log_e - ell)
    if not data.full:
        r = r * data.mask
    return x, {
        "gamma": np.sum(-gamma * (data.d - d0) * r, axis=0),
        "weight": np.sum(r - weight * data.mask, axis=0),
        "d0": np.sum(gamma * d0 * r, axis=0),
    }


LOG_2 = math.log(2.0)


def _log_odds_noisy_or(
    data: _Data, gamma: float, grad: bool
) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """logit b at each point and, if ``grad``, its derivative (M,) with respect to
    log gamma."""
    gd = np.maximum(gamma * data.d, 1e-300)
    # log (1 - k), k = exp(-gamma d), accurate at both ends (Maechler's log1mexp): a point
    # far from every path keeps its tiny b, which tau < 1 would otherwise round to 0
    near = gd <= LOG_2
    log_1k = np.where(
        near,
        np.log(-np.expm1(-np.minimum(gd, LOG_2))),
        np.log1p(-np.exp(-np.maximum(gd, LOG_2))),
    )
    s = np.sum(log_1k * data.mask, axis=0)  # log (1 - b)
    log_b = np.log(-np.expm1(np.minimum(s, -1e-300)))
    x = log_b - s
    if not grad:
        return x, {}
    # d log(1 - k) / d log gamma = gamma d k / (1 - k); with s = log(1 - b),
    # d logit b / ds = -1 / b
    ds = np.sum(gd * np.exp(-gd) / -np.expm1(-gd) * data.mask, axis=0)
    return x, {"gamma": -ds * np.exp(-log_b)}


def _log_odds(
    data: _Data, kind: str, values: Mapping[str, float], prior: float, grad: bool
) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    if kind == "mixture":
        return _log_odds_mixture(data, values["gamma"], values["weight"], values["d0"], prior, grad)
    return _log_odds_noisy_or(data, values["gamma"], grad)


def _points(
    data: _Data, kind: str, values: Mapping[str, float], prior: float, grad: bool
) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
    """p and 1 - p at each point, p = lapse / 2 + (1 - lapse) s(logit b / tau), and, if
    ``grad``, dp with respect to each parameter's transformed value, (M,) each.

    s and 1 - s come from one exp(-|u|), each exact to its own precision (1 - s is never
    formed as a difference), and p, 1 - p >= lapse / 2 > 0."""
    lapse, tau = values["lapse"], values["tau"]
    x, dx = _log_odds(data, kind, values, prior, grad)
    u = x / tau
    e = np.exp(-np.abs(u))
    small = e / (1.0 + e)  # s(-|u|)
    large = 1.0 / (1.0 + e)  # s(|u|)
    up = u >= 0
    s, s1 = np.where(up, large, small), np.where(up, small, large)  # s(u), 1 - s(u)
    half = lapse / 2.0
    p = half + (1.0 - lapse) * s
    q = half + (1.0 - lapse) * s1
    if not grad:
        return p, q, {}
    dp_du = (1.0 - lapse) * s * s1
    dp = {name: dp_du * dxi / tau for name, dxi in dx.items()}
    # d/d logit lapse = lapse (1 - lapse) (1/2 - s); d u / d log tau = -u
    dp["lapse"] = lapse * (1.0 - lapse) * (0.5 - s)
    dp["tau"] = -dp_du * u
    return p, q, dp


def _evaluate(
    data: _Data, kind: str, values: Mapping[str, float], prior: float, grad: bool
) -> tuple[float, dict[str, float]]:
    """The log-likelihood and, if ``grad``, its derivatives with respect to each parameter's
    transformed value (log or logit)."""
    p, q, dp = _points(data, kind, values, prior, grad)
    k, n = data.k, data.n
    ll = float(np.sum(k * np.log(p) + (n - k) * np.log(q)))
    if not grad:
        return ll, {}
    dll_dp = k / p - (n - k) / q  # d/dp of k log p + (n - k) log(1 - p)
    # sums, not a matmul: no BLAS threads
    return ll, {name: float(np.sum(dll_dp * d)) for name, d in dp.items()}


def _participant_scores(
    data: _Data, kind: str, values: Mapping[str, float], prior: float, names: Sequence[str]
) -> np.ndarray:
    """(P, K): each participant's score, the derivative of their own answers'
    log-likelihood with respect to ``names`` (transformed), at ``values``."""
    p, q, dp = _points(data, kind, values, prior, grad=True)
    y, at = data.answer, data.column
    per_answer = y / p[at] - (1.0 - y) / q[at]
    n_people = len(data.clusters)
    return np.column_stack(
        [
            np.bincount(data.who, weights=per_answer * dp[name][at], minlength=n_people)
            for name in names
        ]
    ).reshape(n_people, len(names))


def _with_response(values: Mapping[str, float]) -> dict[str, float]:
    """``values`` with the Bernoulli reader's tau = 1 where none is given."""
    return {"tau": BERNOULLI_TAU, **values}


def log_likelihood(
    observations: Sequence[Block],
    values: Mapping[str, float],
    kind: str = "mixture",
    prior: float = 0.5,
) -> float:
    """The log-likelihood of the answers under the parameters ``values`` (every parameter of
    :data:`PARAMETERS` for ``kind``; without ``tau``, the Bernoulli reader's tau = 1)."""
    _check_kind(kind)
    return _evaluate(_Data(observations), kind, _with_response(values), prior, grad=False)[0]


def selection_probability(
    block: Block, values: Mapping[str, float], kind: str = "mixture", prior: float = 0.5
) -> np.ndarray:
    """p(x) = lapse / 2 + (1 - lapse) s(logit b(x) / tau) at each of the block's points,
    (M,) (without ``tau`` in ``values``, tau = 1: (1 - lapse) b(x) + lapse / 2)."""
    _check_kind(kind)
    m = block.distances.shape[1]
    data = _Data([Block(block.distances, np.zeros(m), np.ones(m))])
    p, _q, _ = _points(data, kind, _with_response(values), prior, grad=False)
    return np.asarray(p)


# -- the fit ---------------------------------------------------------------------------------

_blas_lock = threading.Lock()
_blas_users = 0
_blas_saved: list[tuple[Any, Any, int]] = []


def _openblas_controls() -> list[tuple[Any, Any]]:
    """(get, set) thread-count functions of the OpenBLAS copies SciPy and NumPy ship."""
    import numpy
    import scipy

    found = []
    for package, suffix in ((scipy, ""), (numpy, "64_")):
        libs = Path(str(package.__file__)).resolve().parent.parent / f"{package.__name__}.libs"
        for path in sorted(libs.glob("libscipy_openblas*.so*")):
            try:
                lib = ctypes.CDLL(str(path))
                get = getattr(lib, f"scipy_openblas_get_num_threads{suffix}")
                put = getattr(lib, f"scipy_openblas_set_num_threads{suffix}")
            except (OSError, AttributeError):
                continue
            get.restype = ctypes.c_int
            found.append((get, put))
    return found


@contextlib.contextmanager
def _one_blas_thread() -> Iterator[None]:
    """OpenBLAS limited to one thread while fitting: L-BFGS-B's tiny linear algebra gains
    nothing from threads, and on a busy machine their hand-offs made a fit 15 times slower.
    Restored when the last concurrent fit ends; a no-op where no OpenBLAS is found."""
    global _blas_users
    with _blas_lock:
        if _blas_users == 0:
            try:
                controls = _openblas_controls()
            except Exception:  # a build without the bundled OpenBLAS: nothing to limit
                controls = []
            _blas_saved.clear()
            for get, put in controls:
                _blas_saved.append((get, put, int(get())))
                put(1)
        _blas_users += 1
    try:
        yield
    finally:
        with _blas_lock:
            _blas_users -= 1
            if _blas_users == 0:
                for _get, put, threads in _blas_saved:
                    put(threads)
                _blas_saved.clear()


@dataclass(frozen=True)
class ParameterFit:
    """One parameter's estimate and 95 % profile-likelihood interval.

    ``ci95`` is None for a fixed parameter or when no intervals were asked for;
    ``open_ends`` names the ends ("lower", "upper") where the interval reached the search
    bound (:data:`BOUNDS`) without the profile dropping by its target (1.92, times the
    participant-level factor): unbounded by the data.
    """

    estimate: float
    ci95: tuple[float, float] | None = None
    fixed: bool = False
    open_ends: tuple[str, ...] = ()

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "estimate": self.estimate,
            "ci95": None if self.ci95 is None else list(self.ci95),
        }
        if self.fixed:
            out["fixed"] = True
        if self.open_ends:
            out["open_ends"] = list(self.open_ends)
        return out


@dataclass(frozen=True)
class Fit:
    kind: str
    prior: float
    parameters: dict[str, ParameterFit]
    n_participants: int
    n_points: int  # answers (Bernoulli draws)
    log_likelihood: float
    converged: bool
    intervals: str  # "adjusted profile", "profile" or "none"
    seconds: float
    n_evaluations: int
    notes: tuple[str, ...] = field(default_factory=tuple)
    # per parameter, the participant-level factor on the profile's drop (empty: none)
    interval_factors: dict[str, float] = field(default_factory=dict)

    def values(self) -> dict[str, float]:
        return {name: p.estimate for name, p in self.parameters.items()}

    def model(self) -> BeliefModel:
        """The fitted belief model (no lapse or tau: those are how answers are read from the
        belief, not the belief)."""
        v = self.values()
        fields = {k: v[k] for k in ("gamma", "d0", "weight") if k in v}
        return make_model(self.kind, prior=self.prior, **fields)

    def to_json(self) -> dict[str, Any]:
        return {
            "kind": self.kind,
            "prior": self.prior,
            "parameters": {name: p.to_json() for name, p in self.parameters.items()},
            "n_participants": self.n_participants,
            "n_points": self.n_points,
            "log_likelihood": self.log_likelihood,
            "converged": self.converged,
            "intervals": self.intervals,
            "seconds": self.seconds,
            "n_evaluations": self.n_evaluations,
            "interval_factors": dict(self.interval_factors),
            "notes": list(self.notes),
        }


class FitError(ValueError):
    """Nothing to fit, or a request the fit cannot honour (the message says which)."""


def _check_kind(kind: str) -> None:
    if kind not in PARAMETERS:
        raise FitError(f"kind: expected one of {sorted(PARAMETERS)}, got {kind!r}")


def _to_z(name: str, value: float) -> float:
    return math.log(value) if name in LOG_PARAMETERS else float(special.logit(value))


def _from_z(name: str, z: float) -> float:
    return math.exp(z) if name in LOG_PARAMETERS else float(special.expit(z))


class _Problem:
    """The negative log-likelihood over the free parameters' transformed values."""

    def __init__(
        self,
        data: _Data,
        kind: str,
        prior: float,
        free: Sequence[str],
        fixed: Mapping[str, float],
        bounds: Mapping[str, tuple[float, float]],
    ) -> None:
        self.data, self.kind, self.prior = data, kind, prior
        self.free = list(free)
        self.fixed = dict(fixed)
        self.bounds = {n: bounds[n] for n in self.free}
        self.z_bounds = {n: (_to_z(n, bounds[n][0]), _to_z(n, bounds[n][1])) for n in self.free}
        self.evaluations = 0

    def values(self, z: np.ndarray, names: Sequence[str]) -> dict[str, float]:
        out = dict(self.fixed)
        out.update({n: _from_z(n, float(v)) for n, v in zip(names, z, strict=True)})
        return out

    def objective(
        self, names: Sequence[str], pinned: Mapping[str, float]
    ) -> Callable[[np.ndarray], tuple[float, np.ndarray]]:
        """-LL and its gradient over ``names`` (transformed), with ``pinned`` (natural units)
        held besides the fixed parameters."""

        def f(z: np.ndarray) -> tuple[float, np.ndarray]:
            self.evaluations += 1
            values = {**self.values(z, names), **pinned}
            ll, grad = _evaluate(self.data, self.kind, values, self.prior, grad=True)
            if not math.isfinite(ll):
                return 1e300, np.zeros(len(names))
            return -ll, -np.array([grad[n] for n in names])

        return f

    def maximise(
        self,
        names: Sequence[str],
        z0: np.ndarray,
        pinned: Mapping[str, float] | None = None,
        tolerance: str = "tight",
    ) -> tuple[np.ndarray, float, bool]:
        """The maximum over ``names`` from ``z0``: (z, log-likelihood, converged), to the
        precision of ``tolerance`` (:data:`TOLERANCES`)."""
        pinned = dict(pinned or {})
        if not names:
            values = {**self.fixed, **pinned}
            self.evaluations += 1
            return z0, _evaluate(self.data, self.kind, values, self.prior, grad=False)[0], True
        result = optimize.minimize(
            self.objective(names, pinned),
            z0,
            jac=True,
            method="L-BFGS-B",
            bounds=[self.z_bounds[n] for n in names],
            options={"maxiter": 500, **TOLERANCES[tolerance]},
        )
        return np.asarray(result.x, dtype=float), -float(result.fun), bool(result.success)


TOLERANCES: dict[str, dict[str, float]] = {
    "tight": {"ftol": 1e-12, "gtol": 1e-7},  # the estimates
    "profile": {"ftol": 1e-9, "gtol": 1e-5},  # a profile point: its LL to ~1e-5
    "start": {"ftol": 1e-8, "gtol": 1e-5},  # a start, to find the best basin
}
"""L-BFGS-B's stopping rules by use (``ftol`` relative to the log-likelihood, a few
thousand here). The profile needs its points' log-likelihoods far more precisely than its
1e-3 target tolerance, not to 1e-12; the starts only need to find the basin the best of
them is then polished in."""


def _starts(
    free: Sequence[str], first: Mapping[str, float], n_starts: int, bounds: Mapping[str, Any]
) -> list[np.ndarray]:
    """``first``, then a deterministic Halton spread over a plausible box."""
    box = {
        "gamma": (math.log(10.0), math.log(3000.0)),
        "weight": (-2.0, 2.5),
        "d0": (math.log(1e-3), math.log(0.1)),
        "lapse": (float(special.logit(0.01)), float(special.logit(0.3))),
        "tau": (math.log(0.03), math.log(3.0)),
    }
    out = [np.array([_to_z(n, first[n]) for n in free])]
    if n_starts > 1 and free:
        sampler = stats.qmc.Halton(d=len(free), scramble=False)
        sampler.fast_forward(1)  # skip the corner (0, ..., 0)
        for u in sampler.random(n_starts - 1):
            out.append(
                np.array(
                    [
                        box[n][0] + ui * (box[n][1] - box[n][0])
                        for n, ui in zip(free, u, strict=True)
                    ]
                )
            )
    clipped = []
    for z in out:
        lo = np.array([_to_z(n, bounds[n][0]) for n in free])
        hi = np.array([_to_z(n, bounds[n][1]) for n in free])
        clipped.append(np.clip(z, lo, hi))
    return clipped


def fit(
    observations: Sequence[Block],
    *,
    kind: str = "mixture",
    prior: float = 0.5,
    fixed: Mapping[str, float] | None = None,
    start: Mapping[str, float] | None = None,
    n_starts: int = 6,
    intervals: bool = True,
    robust: bool = True,
    bounds: Mapping[str, tuple[float, float]] | None = None,
) -> Fit:
    """Maximum-likelihood estimates of the belief model's parameters, the lapse rate and
    the sharpness tau.

    ``observations``: :class:`Block` values (see :func:`observe`). ``kind``: the belief
    model (``"mixture"``: gamma, weight, d0; ``"noisy_or"``: gamma), with the response's
    lapse and tau; ``prior`` (b0) is never fitted. ``fixed``: parameters held at the given
    values (the rest are fitted; ``{"tau": 1}`` is the Bernoulli reader). ``start``: the
    first start (default :data:`DEFAULTS`), followed by ``n_starts - 1`` spread starts.
    ``intervals``: 95 % profile-likelihood intervals (the slow part); ``robust``: their
    drop widened by the participant-level sandwich (module docstring) when the blocks
    carry their answers person by person. The fast path, e.g. for one person's answers
    between demonstrations, is ``intervals=False, n_starts=1, start=<the previous fit's
    values>``. ``bounds``: replaces entries of :data:`BOUNDS`.

    Raises :class:`FitError` when there are no answers or the request is inconsistent.
    """
    with _one_blas_thread():
        return _fit(observations, kind, prior, fixed, start, n_starts, intervals, robust, bounds)


def _fit(
    observations: Sequence[Block],
    kind: str,
    prior: float,
    fixed: Mapping[str, float] | None,
    start: Mapping[str, float] | None,
    n_starts: int,
    intervals: bool,
    robust: bool,
    bounds: Mapping[str, tuple[float, float]] | None,
) -> Fit:
    started = time.perf_counter()
    _check_kind(kind)
    names = PARAMETERS[kind]
    fixed = dict(fixed or {})
    unknown = set(fixed) - set(names)
    if unknown:
        raise FitError(f"fixed: unknown parameter(s) {sorted(unknown)} for kind {kind!r}")
    box = {**BOUNDS, **(bounds or {})}
    for name, value in fixed.items():
        lo, hi = box[name]
        if not lo <= value <= hi:
            raise FitError(f"fixed {name} = {value} is outside [{lo}, {hi}]")
    data = _Data(observations)
    if data.n_points == 0:
        raise FitError("no answers to fit")
    free = [n for n in names if n not in fixed]
    problem = _Problem(data, kind, prior, free, fixed, box)
    first = {**DEFAULTS, **(start or {})}
    first = {n: min(max(first[n], box[n][0]), box[n][1]) for n in names}

    starts = _starts(free, first, max(1, n_starts), box)
    if len(starts) == 1:
        best_z, best_ll, converged = problem.maximise(free, starts[0])
    else:
        best_z, best_ll = starts[0], -math.inf
        for z0 in starts:
            z, ll, _ok = problem.maximise(free, z0, tolerance="start")
            if ll > best_ll:
                best_z, best_ll = z, ll
        best_z, best_ll, converged = problem.maximise(free, best_z)  # the best one, polished

    notes: list[str] = []
    results: dict[str, ParameterFit] = {}
    adjustment: dict[str, float] = {}
    method = "none"
    if intervals:
        # A profile that climbs above the maximum means a start missed it: move there and
        # profile again (rarely more than once).
        for _ in range(3):
            interior, v_model, flat = _curvature(problem, free, best_z)
            adjustment, why = (
                _adjustment(problem, free, best_z, interior, v_model) if robust else ({}, None)
            )
            if adjustment and flat:
                why = (
                    f"{', '.join(flat)}: not adjusted for the participants (the likelihood "
                    "is flat there at the maximum); held at the estimate for the others'"
                )
            steps = _wald_steps(interior, v_model, adjustment)
            found, better = _profile_all(problem, free, best_z, best_ll, adjustment, steps)
            if better is None:
                results = found
                break
            best_z, best_ll = better
            notes.append("the profile found a higher maximum than the starts; refitted")
        else:
            results = found
            notes.append("the maximum moved during profiling; intervals may be approximate")
        method = "adjusted profile" if adjustment else "profile"
        if robust and why:
            notes.append(why)
    estimate = problem.values(best_z, free)
    for name in names:
        if name in fixed:
            results[name] = ParameterFit(estimate=float(fixed[name]), fixed=True)
        elif name not in results:
            results[name] = ParameterFit(estimate=float(estimate[name]))
    for name in free:
        notes.extend(_weakness(name, results[name]))
    return Fit(
        kind=kind,
        prior=prior,
        parameters={n: results[n] for n in names},
        n_participants=len(data.participants),
        n_points=data.n_points,
        log_likelihood=best_ll,
        converged=converged,
        intervals=method,
        seconds=time.perf_counter() - started,
        n_evaluations=problem.evaluations,
        notes=tuple(notes),
        interval_factors=dict(adjustment),
    )


HESSIAN_STEP = 1e-4  # central differences of the analytic gradient, transformed units
AT_BOUND = 1e-6  # transformed units: a parameter this close to its bound is on it


def _curvature(
    problem: _Problem, free: Sequence[str], z_hat: np.ndarray
) -> tuple[list[str], np.ndarray | None, list[str]]:
    """The free parameters inside their bounds at ``z_hat`` whose observed information is
    positive definite, its inverse over them, and those left out for it.

    The information is the Hessian of -LL by central differences of the analytic
    gradient (transformed units, the bound parameters held). Where it is singular, the
    parameter that weighs most in its flattest direction is held at its estimate and left
    out, until what remains is positive definite (None when nothing does)."""
    names = [
        name
        for j, name in enumerate(free)
        if problem.z_bounds[name][0] + AT_BOUND < z_hat[j] < problem.z_bounds[name][1] - AT_BOUND
    ]
    if not names:
        return names, None, []
    values = problem.values(z_hat, free)
    objective = problem.objective(names, {n: values[n] for n in free if n not in names})
    z = np.array([z_hat[free.index(n)] for n in names])
    h = np.zeros((len(names), len(names)))
    for j in range(len(names)):
        step = np.zeros(len(names))
        step[j] = HESSIAN_STEP
        h[:, j] = (objective(z + step)[1] - objective(z - step)[1]) / (2.0 * HESSIAN_STEP)
    h = 0.5 * (h + h.T)
    kept, dropped = list(range(len(names))), []
    while kept:
        sub = h[np.ix_(kept, kept)]
        try:
            np.linalg.cholesky(sub)
        except np.linalg.LinAlgError:
            _w, vectors = np.linalg.eigh(sub)
            worst = kept[int(np.argmax(np.abs(vectors[:, 0])))]
            kept.remove(worst)
            dropped.append(names[worst])
            continue
        return [names[j] for j in kept], np.linalg.inv(sub), dropped
    return [], None, dropped


def _adjustment(
    problem: _Problem,
    free: Sequence[str],
    z_hat: np.ndarray,
    names: Sequence[str],
    v_model: np.ndarray | None,
) -> tuple[dict[str, float], str | None]:
    """Each free parameter's factor c >= 1 on the profile's drop: the participant-level
    sandwich variance over the model's, (H^-1 J H^-1)_jj / (H^-1)_jj, with H the observed
    information over ``names`` (``v_model`` = H^-1, :func:`_curvature`) and
    J = P / (P - 1) sum_i s_i s_i^T over the P participants' scores s_i, in transformed
    units; a parameter outside ``names`` (on its bound, or one the data hardly determine)
    keeps c = 1 and is held at its estimate for the others'. Empty, with the reason,
    when the answers are not known person by person."""
    data = problem.data
    if len(data.clusters) < 2:
        return {}, (
            "intervals not adjusted for the participants (their answers are not known "
            "person by person, or there is only one)"
        )
    factors = {name: 1.0 for name in free}
    if not names or v_model is None:
        return factors, None
    values = problem.values(z_hat, free)
    scores = _participant_scores(data, problem.kind, values, problem.prior, names)
    n = len(data.clusters)
    v_robust = v_model @ (n / (n - 1.0) * scores.T @ scores) @ v_model
    for j, name in enumerate(names):
        factors[name] = max(1.0, float(v_robust[j, j] / v_model[j, j]))
    return factors, None


def _wald_steps(
    names: Sequence[str], v_model: np.ndarray | None, adjustment: Mapping[str, float]
) -> dict[str, float]:
    """Each parameter's Wald half-width (transformed units, the adjustment applied): where
    its profile is expected to cross the target, the first step of the search for it."""
    if v_model is None:
        return {}
    z95 = math.sqrt(2.0 * PROFILE_DROP)
    return {
        name: z95 * math.sqrt(adjustment.get(name, 1.0) * float(v_model[j, j]))
        for j, name in enumerate(names)
    }


WEAK_RATIO = 10.0  # gamma, d0: an interval wider than this factor is weak identification
WEAK_WIDTH = 0.5  # weight, lapse: an interval wider than this is weak identification


def _weakness(name: str, parameter: ParameterFit) -> list[str]:
    """Notes on a parameter the data hardly determine: an open end, or a wide interval."""
    if parameter.open_ends:
        return [
            f"{name}: the data do not bound it on the {' and '.join(parameter.open_ends)} "
            "side (the interval ends at the search bound)"
        ]
    if parameter.ci95 is None:
        return []
    lo, hi = parameter.ci95
    if name in LOG_PARAMETERS and lo > 0 and hi / lo > WEAK_RATIO:
        return [f"{name}: weakly identified (the 95 % interval spans a factor of {hi / lo:.0f})"]
    if name not in LOG_PARAMETERS and hi - lo > WEAK_WIDTH:
        return [f"{name}: weakly identified (the 95 % interval is {hi - lo:.2f} wide)"]
    return []


def _profile_all(
    problem: _Problem,
    free: Sequence[str],
    z_hat: np.ndarray,
    ll_hat: float,
    adjustment: Mapping[str, float],
    steps: Mapping[str, float],
) -> tuple[dict[str, ParameterFit], tuple[np.ndarray, float] | None]:
    """Each free parameter's interval, where its profile has dropped by 1.92 times its
    ``adjustment`` (1 where none), searched from its Wald half-width ``steps`` where
    known; or a better maximum (z, LL) if the profile met one."""
    out: dict[str, ParameterFit] = {}
    for j, name in enumerate(free):
        ends: list[float] = []
        open_ends: list[str] = []
        drop = PROFILE_DROP * adjustment.get(name, 1.0)
        for side in ("lower", "upper"):
            end, better = _profile_end(
                problem, free, j, z_hat, ll_hat, side, drop, steps.get(name, 0.05)
            )
            if better is not None:
                return out, better
            if end is None:
                ends.append(problem.bounds[name][0 if side == "lower" else 1])
                open_ends.append(side)
            else:
                ends.append(_from_z(name, end))
        out[name] = ParameterFit(
            estimate=_from_z(name, float(z_hat[j])),
            ci95=(ends[0], ends[1]),
            open_ends=tuple(open_ends),
        )
    return out, None


PROFILE_LL_TOLERANCE = 1e-3  # an interval's end: where the profile is this close to its target


def _profile_end(
    problem: _Problem,
    free: Sequence[str],
    j: int,
    z_hat: np.ndarray,
    ll_hat: float,
    side: str,
    drop: float = PROFILE_DROP,
    first_step: float = 0.05,
    xtol: float = 1e-4,
) -> tuple[float | None, tuple[np.ndarray, float] | None]:
    """Where parameter ``j``'s profile log-likelihood falls to ``ll_hat - drop`` on ``side``
    (transformed units; None if it stays above up to the bound), or a better maximum.

    Steps outward from the estimate (``first_step``, then doubling) until the profile is
    below the target, then closes in on the crossing by false position on the signed root
    of the drop, sqrt(2 (LL_hat - LL)), which is nearly linear in the parameter (the
    Illinois variant: an end kept twice has its value halved, so neither end sticks),
    until the profile is within :data:`PROFILE_LL_TOLERANCE` of the target or the bracket
    is narrower than ``xtol``. Each inner maximisation starts from the optimum of the
    nearest value known to be above the target (a continuation path)."""
    name = free[j]
    others = [n for n in free if n != name]
    target = ll_hat - drop
    sign = -1.0 if side == "lower" else 1.0
    bound = problem.z_bounds[name][0 if side == "lower" else 1]

    def profile(zj: float, rest: np.ndarray) -> tuple[float, np.ndarray]:
        z, ll, _ = problem.maximise(others, rest, {name: _from_z(name, zj)}, "profile")
        return ll, z

    def better(zj: float, rest: np.ndarray, ll: float) -> tuple[np.ndarray, float]:
        return np.insert(rest, j, zj), ll

    root = math.sqrt(2.0 * drop)

    def signed(ll: float) -> float:
        """The signed root of the profile's drop less the target's: <= 0 inside, nearly
        linear in the parameter where the profile is nearly quadratic."""
        return math.sqrt(2.0 * max(ll_hat - ll, 0.0)) - root

    inside, inside_rest, g_inside = float(z_hat[j]), np.delete(z_hat, j), -root
    if sign * (bound - inside) <= 0:
        return None, None  # the estimate is on the bound
    step = max(first_step, 10.0 * xtol)
    while True:
        trial = inside + sign * step
        at_bound = sign * (trial - bound) >= 0
        if at_bound:
            trial = bound
        ll, rest = profile(trial, inside_rest)
        if ll > ll_hat + 1e-3:
            return None, better(trial, rest, ll)
        if ll < target:
            crossed, g_crossed = trial, signed(ll)
            break
        if at_bound:
            return None, None
        inside, inside_rest, g_inside = trial, rest, signed(ll)
        step *= 2.0
    kept = ""
    while abs(crossed - inside) > xtol:
        middle = crossed - g_crossed * (crossed - inside) / (g_crossed - g_inside)
        # never at (or too near) an end of the bracket
        lo, hi = sorted((inside, crossed))
        margin = 0.01 * (hi - lo)
        middle = min(max(middle, lo + margin), hi - margin)
        ll, rest = profile(middle, inside_rest)
        if ll > ll_hat + 1e-3:
            return None, better(middle, rest, ll)
        if abs(ll - target) < PROFILE_LL_TOLERANCE:
            return middle, None
        g = signed(ll)
        if ll > target:
            inside, inside_rest, g_inside = middle, rest, g
            if kept == "inside":
                g_crossed *= 0.5
            kept = "inside"
        else:
            crossed, g_crossed = middle, g
            if kept == "crossed":
                g_inside *= 0.5
            kept = "crossed"
    return 0.5 * (inside + crossed), None


# -- a fitted set as a planner config --------------------------------------------------------

CONFIG_DIGITS = 4
"""Significant digits of a fitted value in a config: far finer than any interval."""


def fitted_config(base: Config, result: Fit, version: str, provenance: Mapping[str, Any]) -> Config:
    """``base`` with the fitted belief parameters (gamma, weight, d0, rounded to
    :data:`CONFIG_DIGITS` significant digits; the prior and the kind kept), the new
    ``version`` and a ``fitted_from`` record: ``provenance`` (where the data came from) plus
    the base config's version and hash and the fit itself (estimates unrounded, intervals,
    n and log-likelihood)."""
    from planner.config import from_dict

    if result.kind != base.belief.KIND:
        raise FitError(f"a {result.kind} fit cannot replace a {base.belief.KIND} belief")
    raw = base.to_dict()
    raw["version"] = version
    for name, value in result.values().items():
        if name in raw["belief"]:
            raw["belief"][name] = float(f"{value:.{CONFIG_DIGITS}g}")
    raw["fitted_from"] = {
        **dict(provenance),
        "base_version": base.version,
        "base_hash": base.hash(),
        "fit": result.to_json(),
    }
    return from_dict(raw)
