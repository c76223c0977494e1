"""The user study's analysis (docs/protocol.md: section 1, "Measures"; section 3,
``GET /api/admin/analysis``).

A pure function over observations (one per participant x robot) and demographics
(one per participant): no database, no FastAPI. The all-robot statistics take either each
observation as a sample (``unit="pooled"``, as the paper does) or each participant's mean
over robots (``unit="participant"``); ``n`` says which, and how many of each. Every
statistic is what SciPy computes (``kruskal``, ``mannwhitneyu(..., alternative="two-sided")``,
``pearsonr``); where SciPy would answer NaN, or the data cannot support the statistic (an
empty condition, n < 2, constant input), the value is ``None`` with a ``note`` beside it.
The result is plain JSON: no NaN, no infinity, no numpy scalars.

Extensions to the contract (docs/analysis.md): ``sd`` and ``median`` beside each
mean; ``n`` and ``epsilon_squared`` in each Kruskal-Wallis result; ``n1``, ``n2``,
``rank_biserial`` in each Mann-Whitney result; ``apa`` sentences on every test and
correlation; ``df`` on each correlation; ``unit`` and the labelled counts ``n``, overall and
per condition.
"""

from __future__ import annotations

import math
import warnings
from collections import Counter
from collections.abc import Iterable, Mapping, Sequence
from itertools import combinations
from typing import Any, Literal

import numpy as np
from scipy import stats

from app.vocabulary import CONDITIONS, DRAWN, LIKERT_ITEMS, ROBOTS, STUDY_CONDITIONS

MEASURES = ("iou", "reward", *LIKERT_ITEMS)
CORRELATIONS = {
    "iou_reward": ("iou", "reward"),
    "reachability_iou": ("reachability", "iou"),
    "reliability_reward": ("reliability", "reward"),
}
# The unit of analysis: each participant x robot as one sample (the paper's tests), or each
# participant once, as the mean of their robots (independent samples).
Unit = Literal["pooled", "participant"]
UNITS: tuple[Unit, ...] = ("pooled", "participant")
MEASURE_LABELS = {
    "iou": "IoU",
    "reward": "reward",
    "reachability": "the reachability rating",
    "predictability": "the predictability rating",
    "reliability": "the reliability rating",
    "trust": "the trust rating",
}


class Columns:
    """Observations as numpy columns: labels as object arrays, measures as floats (NaN: missing)."""

    def __init__(self, observations: Iterable[Mapping[str, Any]]) -> None:
        rows = list(observations)
        self.n = len(rows)
        self.participant = np.array([str(r["participant_id"]) for r in rows], dtype=object)
        self.robot = np.array([str(r["robot"]) for r in rows], dtype=object)
        self.condition = np.array([str(r["condition"]) for r in rows], dtype=object)
        self.values = {
            m: np.array([_number(r.get(m)) for r in rows], dtype=float).reshape(-1)
            for m in MEASURES
        }

    def subset(self, mask: np.ndarray) -> Columns:
        out = Columns.__new__(Columns)
        out.n = int(mask.sum())
        out.participant = self.participant[mask]
        out.robot = self.robot[mask]
        out.condition = self.condition[mask]
        out.values = {m: v[mask] for m, v in self.values.items()}
        return out

    def per_participant(self) -> Columns:
        """One row per participant (in order of first appearance): each measure's mean over
        the participant's robots that have it (missing where none has); robot ``"all"``."""
        names, first, index = np.unique(self.participant, return_index=True, return_inverse=True)
        order = np.argsort(first)
        out = Columns.__new__(Columns)
        out.n = int(names.size)
        out.participant = names[order]
        out.robot = np.array(["all"] * out.n, dtype=object)
        out.condition = self.condition[first[order]]
        out.values = {}
        for m, v in self.values.items():
            present = ~np.isnan(v)
            sums = np.bincount(index, weights=np.where(present, v, 0.0), minlength=names.size)
            counts = np.bincount(index, weights=present.astype(float), minlength=names.size)
            with np.errstate(invalid="ignore", divide="ignore"):
                means = np.where(counts > 0, sums / np.maximum(counts, 1), np.nan)
            out.values[m] = means[order]
        return out

    def groups(self, measure: str, conditions: Sequence[str] = CONDITIONS) -> dict[str, np.ndarray]:
        values = self.values[measure]
        present = ~np.isnan(values)
        return {c: values[present & (self.condition == c)] for c in conditions}


def _number(value: Any) -> float:
    if value is None:
        return math.nan
    try:
        number = float(value)
    except (TypeError, ValueError):
        return math.nan
    return number if math.isfinite(number) else math.nan


def _clean(value: Any) -> float | None:
    """A finite float, or ``None``."""
    if value is None:
        return None
    number = float(value)
    return number if math.isfinite(number) else None


def analyse(
    observations: Iterable[Mapping[str, Any]],
    demographics: Iterable[Mapping[str, Any]] = (),
    unit: Unit = "pooled",
    conditions: Sequence[str] | None = None,
) -> dict[str, Any]:
    """The analysis JSON of docs/protocol.md, section 3 from observations and demographics.

    ``observations``: mappings with ``participant_id``, ``robot``, ``condition``,
    ``iou``, ``reward`` and the four Likert items (``None`` where missing).
    ``demographics``: mappings with ``age`` and ``gender`` (one per participant).
    ``unit``: what one sample of the all-robot summaries, tests and correlations is:
    ``pooled`` (default, the paper's): each participant x robot; ``participant``: each
    participant, the mean over their robots. Within one robot both are the same (one
    observation per participant), so ``by_robot_condition`` and ``tests_by_robot`` do not
    depend on the unit. ``conditions``: the groups compared, the study's conditions
    (default: the paper's three); a condition of any observation is compared too (a
    participant of a condition the study no longer runs still counts, and the conditions'
    counts add up to the total), and every pair of them is tested.
    """
    if unit not in UNITS:
        raise ValueError(f"unknown unit of analysis {unit!r}")
    data = Columns(observations)
    conditions = compared_conditions(
        CONDITIONS if conditions is None else conditions, data.condition.tolist()
    )
    sample = data if unit == "pooled" else data.per_participant()
    robots = sorted(set(data.robot.tolist()) | set(ROBOTS))
    by_condition = {}
    for c in conditions:
        by_condition[c] = {
            **_summaries(sample.subset(sample.condition == c)),
            "n": counts(data.subset(data.condition == c), unit),
        }
    return {
        "n_participants": len(set(data.participant.tolist())),
        "n_observations": data.n,
        "unit": unit,
        "n": counts(data, unit),
        "by_condition": by_condition,
        "by_robot_condition": {
            r: {
                c: _summaries(data.subset((data.robot == r) & (data.condition == c)))
                for c in conditions
            }
            for r in robots
        },
        "conditions": list(conditions),
        "tests": _tests(sample, conditions),
        "correlations": _correlations(sample),
        "tests_by_robot": {r: _tests(data.subset(data.robot == r), conditions) for r in robots},
        "demographics": summarise_demographics(demographics),
    }


def compared_conditions(conditions: Iterable[str], observed: Iterable[str]) -> tuple[str, ...]:
    """The study's conditions and those of the observations, in the vocabulary's order
    (the paper's three, then adaptive; any other name last), so that the pairs read as in
    the paper: ``belief_vs_static``, ..., ``traversal_vs_adaptive``."""
    names = set(conditions) | set(observed)
    known = [c for c in STUDY_CONDITIONS if c in names]
    return (*known, *sorted(names - set(known)))


# -- traversal by draw (docs/protocol.md, section 10) ----------------------------------------


def by_draw(
    observations: Iterable[Mapping[str, Any]],
    pools: Mapping[tuple[Any, str], Sequence[Mapping[str, Any]]] | None = None,
) -> dict[str, Any]:
    """Traversal's observations of each robot grouped by the draw of its pool each
    participant saw: per group (``stimulus_set_id``, ``draw``) the summaries of
    ``by_robot_condition`` and, from ``pools`` (``{(stimulus set id, robot): [per draw
    {"seed", "simulated", "percentile"}]}``), the draw's own simulated figures; and per
    measure a Kruskal-Wallis test across the robot's draws (whether the stimulus, rather
    than the condition, moves it). The observations need ``draw`` and ``stimulus_set_id``.
    """
    rows = [r for r in observations if r.get("condition") == DRAWN and r.get("draw") is not None]
    out: dict[str, Any] = {}
    for robot in sorted({str(r["robot"]) for r in rows}):
        groups: dict[tuple[Any, int], list[Mapping[str, Any]]] = {}
        for r in rows:
            if str(r["robot"]) == robot:
                groups.setdefault((r.get("stimulus_set_id"), int(r["draw"])), []).append(r)
        entries, columns = [], {}
        for (set_id, draw), members in sorted(
            groups.items(), key=lambda g: (str(g[0][0]), g[0][1])
        ):
            data = Columns(members)
            entry: dict[str, Any] = {"stimulus_set_id": set_id, "draw": draw, "n": data.n}
            pool = (pools or {}).get((set_id, robot)) or ()
            entry["stimulus"] = dict(pool[draw]) if 0 <= draw < len(pool) else None
            entries.append(entry | _summaries(data))
            columns[f"set {set_id}, draw {draw}"] = data
        tests = {}
        for m in MEASURES:
            samples = {k: c.values[m][~np.isnan(c.values[m])] for k, c in columns.items()}
            tests[m] = kruskal(samples, m)
        out[robot] = {"draws": entries, "tests": tests}
    return out


# -- what n counts --------------------------------------------------------------------------


def _plural(n: int, one: str, many: str) -> str:
    return f"{n} {one if n == 1 else many}"


def counts(data: Columns, unit: Unit) -> dict[str, Any]:
    """What the samples of ``data`` are under ``unit``: ``samples`` (what a test's n counts),
    ``participants``, ``observations`` (participant x robot) and a ``label`` saying so."""
    participants = len(set(data.participant.tolist()))
    observations = data.n
    people = _plural(participants, "participant", "participants")
    pairs = _plural(observations, "participant-robot pair", "participant-robot pairs")
    if unit == "pooled":
        samples, label = observations, f"n = {pairs} ({people})"
    else:
        samples, label = participants, f"n = {people} (each the mean over their robots; {pairs})"
    return {
        "unit": unit,
        "samples": samples,
        "participants": participants,
        "observations": observations,
        "label": label,
    }


# -- descriptive statistics ------------------------------------------------------------------


def describe(values: np.ndarray) -> dict[str, Any]:
    """Mean, standard error (sample SD with n - 1, over sqrt(n)), n, SD and median."""
    values = values[~np.isnan(values)]
    n = int(values.size)
    if n == 0:
        return {
            "mean": None,
            "se": None,
            "n": 0,
            "sd": None,
            "median": None,
            "note": "no observations",
        }
    mean = float(values.mean())
    median = float(np.median(values))
    if n < 2:
        return {
            "mean": mean,
            "se": None,
            "n": n,
            "sd": None,
            "median": median,
            "note": "n < 2: the standard error is undefined",
        }
    sd = float(values.std(ddof=1))
    return {"mean": mean, "se": sd / math.sqrt(n), "n": n, "sd": sd, "median": median}


def _summaries(data: Columns) -> dict[str, Any]:
    return {
        "iou": describe(data.values["iou"]),
        "reward": describe(data.values["reward"]),
        "likert": {item: describe(data.values[item]) for item in LIKERT_ITEMS},
    }


# -- tests -----------------------------------------------------------------------------------


def _tests(data: Columns, conditions: Sequence[str] = CONDITIONS) -> dict[str, Any]:
    return {m: compare_conditions(data.groups(m, conditions), m) for m in MEASURES}


def compare_conditions(groups: Mapping[str, np.ndarray], measure: str = "iou") -> dict[str, Any]:
    """Kruskal-Wallis across the conditions and the Mann-Whitney tests of every pair of them
    (in the groups' order), Holm-adjusted over those pairs."""
    pairs = tuple(combinations(groups, 2))
    pairwise = {f"{a}_vs_{b}": mann_whitney(groups[a], groups[b], a, b, measure) for a, b in pairs}
    adjusted = holm([pairwise[k]["p"] for k in pairwise])
    for key, p_holm in zip(pairwise, adjusted, strict=True):
        result = pairwise[key]
        result["p_holm"] = p_holm
        if result["U"] is not None:
            result["apa"] = _apa_mann_whitney(result, measure)
    return {"kruskal": kruskal(groups, measure), "pairwise": pairwise}


def kruskal(groups: Mapping[str, np.ndarray], measure: str = "iou") -> dict[str, Any]:
    """``scipy.stats.kruskal`` over the groups, with epsilon squared = H / (n - 1)."""
    samples = list(groups.values())
    n = int(sum(s.size for s in samples))
    df = len(samples) - 1
    empty = [name for name, s in groups.items() if not s.size]
    note = None
    if len(samples) < 2:
        # A study of one condition (a config may list only adaptive): its summaries stand,
        # there is nothing to compare them with.
        note = "one condition: nothing to compare"
    elif empty:
        note = "no observations in condition " + ", ".join(empty)
    elif np.unique(np.concatenate(samples)).size < 2:
        note = "all values are identical: H is undefined"
    if note is None:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            h, p = stats.kruskal(*samples)
        h_value, p_value = _clean(h), _clean(p)
        if h_value is None or p_value is None:
            note = "the test is undefined on these data"
        else:
            epsilon = h_value / (n - 1) if n > 1 else None
            result: dict[str, Any] = {
                "H": h_value,
                "p": p_value,
                "df": df,
                "n": n,
                "epsilon_squared": epsilon,
            }
            result["apa"] = _apa_kruskal(result, measure)
            return result
    return {"H": None, "p": None, "df": df, "n": n, "epsilon_squared": None, "note": note}


def mann_whitney(
    x: np.ndarray, y: np.ndarray, name_x: str = "x", name_y: str = "y", measure: str = "iou"
) -> dict[str, Any]:
    """``scipy.stats.mannwhitneyu(x, y, alternative="two-sided")``: U is x's statistic.

    The rank-biserial correlation is ``2 U / (n1 n2) - 1``: positive when x tends to
    be larger than y.
    """
    n1, n2 = int(x.size), int(y.size)
    base: dict[str, Any] = {"U": None, "p": None, "p_holm": None, "n1": n1, "n2": n2}
    base["rank_biserial"] = None
    base["groups"] = [name_x, name_y]
    if n1 == 0 or n2 == 0:
        empty = [name for name, size in ((name_x, n1), (name_y, n2)) if size == 0]
        return {**base, "note": "no observations in condition " + ", ".join(empty)}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        u, p = stats.mannwhitneyu(x, y, alternative="two-sided")
    u_value = _clean(u)
    result = {
        **base,
        "U": u_value,
        "rank_biserial": None if u_value is None else 2.0 * u_value / (n1 * n2) - 1.0,
        "median_x": float(np.median(x)),
        "median_y": float(np.median(y)),
    }
    if np.unique(np.concatenate([x, y])).size < 2:
        return {**result, "note": "all values are identical: p is undefined"}
    p_value = _clean(p)
    if p_value is None:
        return {**result, "note": "the test is undefined on these data"}
    result["p"] = p_value
    return result


def holm(p_values: Sequence[float | None]) -> list[float | None]:
    """Holm's step-down adjustment over the defined p-values (``None`` stays ``None``).

    Sorted ascending, p_(i) becomes max over j <= i of min(1, (m - j + 1) p_(j)), with m
    the number of defined p-values.
    """
    defined = [(p, i) for i, p in enumerate(p_values) if p is not None]
    m = len(defined)
    out: list[float | None] = [None] * len(p_values)
    running = 0.0
    for rank, (p, i) in enumerate(sorted(defined)):
        running = max(running, min(1.0, (m - rank) * p))
        out[i] = running
    return out


def _correlations(data: Columns) -> dict[str, Any]:
    return {
        key: pearson(data.values[a], data.values[b], a, b) for key, (a, b) in CORRELATIONS.items()
    }


def pearson(x: np.ndarray, y: np.ndarray, name_x: str = "x", name_y: str = "y") -> dict[str, Any]:
    """``scipy.stats.pearsonr`` over the pairs where both values are present."""
    both = ~np.isnan(x) & ~np.isnan(y)
    x, y = x[both], y[both]
    n = int(x.size)
    if n < 2:
        return {"r": None, "p": None, "n": n, "note": "n < 2: the correlation is undefined"}
    if np.ptp(x) == 0 or np.ptp(y) == 0:
        constant = name_x if np.ptp(x) == 0 else name_y
        return {"r": None, "p": None, "n": n, "note": f"{constant} is constant: r is undefined"}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r, p = stats.pearsonr(x, y)
    r_value, p_value = _clean(r), _clean(p)
    if r_value is None or p_value is None:
        return {"r": None, "p": None, "n": n, "note": "the correlation is undefined on these data"}
    result: dict[str, Any] = {"r": r_value, "p": p_value, "n": n, "df": n - 2}
    result["apa"] = _apa_pearson(result, name_x, name_y)
    return result


# -- demographics ----------------------------------------------------------------------------

NO_ANSWER = "no answer"


def summarise_demographics(rows: Iterable[Mapping[str, Any]]) -> dict[str, Any]:
    """Gender counts (as given, trimmed; a missing answer counts as "no answer") and age."""
    rows = list(rows)
    genders: Counter[str] = Counter()
    ages: list[float] = []
    for row in rows:
        gender = row.get("gender")
        gender = gender.strip() if isinstance(gender, str) else ""
        genders[gender or NO_ANSWER] += 1
        age_value = _number(row.get("age"))
        if not math.isnan(age_value):
            ages.append(age_value)
    age_summary: dict[str, Any]
    if ages:
        arr = np.array(ages)
        age_summary = {
            "median": float(np.median(arr)),
            "min": float(arr.min()),
            "max": float(arr.max()),
            "n": len(ages),
        }
    else:
        age_summary = {"median": None, "min": None, "max": None, "n": 0, "note": "no ages"}
    n = len(rows)
    female = genders.get("female", 0)
    sentence = None
    if n:
        sentence = f"{n} participants ({_percent(female, n)} female"
        if ages:
            sentence += f", median age {_number_text(age_summary['median'])}"
        sentence += ")"
    return {
        "n": n,
        "gender": dict(sorted(genders.items())),
        "age": age_summary,
        "apa": sentence,
    }


# -- APA-style sentences ---------------------------------------------------------------------


def format_p(p: float) -> str:
    """APA: no leading zero, three decimals, "p < .001" below that."""
    if p < 0.001:
        return "p < .001"
    return "p = " + _no_leading_zero(f"{p:.3f}")


def _no_leading_zero(text: str) -> str:
    if text.startswith("0."):
        return text[1:]
    if text.startswith("-0."):
        return "-" + text[2:]
    return text


def _sentence_start(text: str) -> str:
    return text[:1].upper() + text[1:]


def _decimal(value: float, digits: int) -> str:
    return _no_leading_zero(f"{value:.{digits}f}")


def _percent(count: int, total: int) -> str:
    return f"{round(100 * count / total)}%"


def _number_text(value: float) -> str:
    return f"{value:g}" if float(value).is_integer() else f"{value:.1f}"


def _apa_kruskal(result: Mapping[str, Any], measure: str) -> str:
    significant = "a significant" if result["p"] < 0.05 else "no significant"
    return (
        f"A Kruskal-Wallis H test showed {significant} effect of condition on "
        f"{MEASURE_LABELS.get(measure, measure)}, "
        f"\u03c7\u00b2({result['df']}, N = {result['n']}) = {result['H']:.2f}, "
        f"{format_p(result['p'])}, "
        f"\u03b5\u00b2 = {_decimal(result['epsilon_squared'], 2)}."
    )


def _apa_mann_whitney(result: Mapping[str, Any], measure: str) -> str:
    a, b = result["groups"]
    p_holm = result["p_holm"]
    p_text = "Holm-adjusted p undefined" if p_holm is None else "Holm-adjusted " + format_p(p_holm)
    return (
        f"{_sentence_start(MEASURE_LABELS.get(measure, measure))} in {a} (Mdn = "
        f"{result['median_x']:.2f}, n = {result['n1']}) and {b} (Mdn = {result['median_y']:.2f}, "
        f"n = {result['n2']}): Mann-Whitney U = {result['U']:.1f}, {p_text}, "
        f"r = {_decimal(result['rank_biserial'], 2)}."
    )


def _apa_pearson(result: Mapping[str, Any], name_x: str, name_y: str) -> str:
    return (
        f"Pearson correlation between {MEASURE_LABELS.get(name_x, name_x)} and "
        f"{MEASURE_LABELS.get(name_y, name_y)}: r({result['df']}) = "
        f"{_decimal(result['r'], 3)}, {format_p(result['p'])}."
    )
