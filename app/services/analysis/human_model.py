"""The human belief model fitted to the participants' reachability estimates
(docs/protocol.md, section 8): ``GET /api/admin/human-model`` and
``python -m app fit-human``.

Each participant's estimate of a robot is read from the stored estimate rows (one per
query point, selected or not) and paired with the demonstrations the participant saw:
their condition's in their own stimulus set, or, in the adaptive condition, the ones
planned live for them (``planned_demo``; the bundle's belief demonstration where a plan
fell back, as :func:`app.services.adaptive.adaptive.demos_shown` serves them). Participants who
watched the same demonstrations share one block of :mod:`planner.humanfit` (an adaptive
participant has a block of their own), which keeps each person's answers for the
participant-level intervals. The participants are the
analysis's selection (:class:`app.services.analysis.observations.Selection`: ``?mode=`` and
``?include=``, excluded participants never), optionally one robot and one condition.
The fit is memoised on the data's fingerprint, as the analysis is.
"""

from __future__ import annotations

import threading
from collections import defaultdict
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from typing import Any

import numpy as np
from sqlalchemy import select
from sqlalchemy.orm import Session

from app.models import Estimate, PlannedDemo
from app.services.adaptive import adaptive
from app.services.analysis.observations import (
    IN_CHUNK,
    Selection,
    data_fingerprint,
    ground_truth,
    selected_participants,
)
from app.services.analysis.simulated import SimulatedEstimate
from app.vocabulary import ADAPTIVE
from planner import humanfit
from planner.belief import BeliefModel
from planner.humanfit import Block, Fit, FitError
from planner.stimuli import Bundle, Demo, RobotStimuli

PARAMETERS = humanfit.PARAMETERS["mixture"]  # gamma, weight, d0, lapse, tau
METHOD = (
    "maximum likelihood: each query point selected with probability "
    "lapse / 2 + (1 - lapse) s(logit b(x) / tau) (tau = 1: with probability b(x); "
    "tau -> 0: where b(x) > 0.5); 95 % profile-likelihood intervals, the 1.92 drop widened "
    "by each parameter's participant-level sandwich factor (a person's answers are not "
    "independent draws)"
)


class NoDataError(Exception):
    """Nothing to fit in the selection (the message says what was looked for)."""


@dataclass(frozen=True)
class HumanModel:
    """A fit, its JSON report, and where its data came from."""

    fit: Fit
    report: dict[str, Any]
    stimulus_sets: tuple[dict[str, Any], ...]  # {"id", "content_hash", "planner_version"}
    planned_with: dict[str, Any]  # the latest stimulus set's planner config (hyperparameters)


# -- the data --------------------------------------------------------------------------------

_distances: dict[tuple[Any, ...], np.ndarray] = {}
_distances_lock = threading.Lock()
_DISTANCES_MAX = 4096  # entries of (T, M) floats: 4 x 36 for A and B


def _demo_distances(key: tuple[Any, ...], robot: RobotStimuli, demos: Sequence[Demo]) -> np.ndarray:
    """(T, M): the robot's query points to ``demos``, remembered under ``key`` (a stored
    set's demonstrations, and a completed participant's planned ones, never change)."""
    with _distances_lock:
        cached = _distances.get(key)
    if cached is None:
        paths = [d.path for d in demos]
        cached = humanfit.path_distances(paths, robot.query_array(), robot.workspace_width)
        with _distances_lock:
            if len(_distances) >= _DISTANCES_MAX:
                _distances.clear()
            _distances[key] = cached
    return cached


def _estimate_rows(
    session: Session, ids: Sequence[int], robot: str | None
) -> list[tuple[int, str, int, bool]]:
    connection = session.connection()
    rows: list[tuple[int, str, int, bool]] = []
    ordered = sorted(ids)
    for i in range(0, len(ordered), IN_CHUNK):
        query = select(
            Estimate.participant_id, Estimate.robot, Estimate.query_index, Estimate.selected
        ).where(Estimate.participant_id.in_(ordered[i : i + IN_CHUNK]))
        if robot is not None:
            query = query.where(Estimate.robot == robot)
        rows.extend((int(p), str(r), int(q), bool(s)) for p, r, q, s in connection.execute(query))
    return rows


def _planned_rows(session: Session, ids: Sequence[int]) -> dict[tuple[int, str], dict[int, Any]]:
    """The adaptive participants' planned-demonstration rows, by (participant, robot) and
    demonstration index."""
    out: dict[tuple[int, str], dict[int, Any]] = defaultdict(dict)
    ordered = sorted(ids)
    for i in range(0, len(ordered), IN_CHUNK):
        query = select(
            PlannedDemo.participant_id,
            PlannedDemo.robot,
            PlannedDemo.demo_index,
            PlannedDemo.status,
            PlannedDemo.demo,
        ).where(PlannedDemo.participant_id.in_(ordered[i : i + IN_CHUNK]))
        for row in session.execute(query):
            out[(int(row.participant_id), str(row.robot))][int(row.demo_index)] = row
    return out


@dataclass
class _Answers:
    """Answers of the people who watched the same demonstrations of one robot."""

    robot: RobotStimuli
    demos: Sequence[Demo]
    distances_key: tuple[Any, ...]
    given: dict[str, dict[int, bool]] = field(default_factory=dict)  # person: {index: selected}

    def block(self) -> Block:
        distances = _demo_distances(self.distances_key, self.robot, self.demos)
        m = distances.shape[1]
        table = np.full((len(self.given), m), np.nan)
        for row, chosen in enumerate(self.given.values()):
            for index, selected in chosen.items():
                if 0 <= index < m:
                    table[row, index] = float(selected)
        return humanfit.block_of(distances, table, list(self.given))


@dataclass(frozen=True)
class Blocks:
    """The selection's estimates as fitting blocks, what they came from, and what they say
    about themselves (:attr:`notes`)."""

    blocks: list[Block]
    truth: dict[int, Any]  # the stimulus sets' robots by set id
    notes: tuple[str, ...] = ()


def blocks_of(
    session: Session,
    selection: Selection,
    robot: str | None = None,
    condition: str | None = None,
) -> Blocks:
    """The selection's estimates as fitting blocks: one per stimulus set x robot x
    condition, each person with the demonstrations of their condition; an adaptive
    participant's block holds them alone, with the demonstrations shown to them (the
    planned ones, the bundle's belief demonstrations where a plan fell back)."""
    people = [
        p
        for p in selected_participants(session, selection)
        if condition is None or p.condition == condition
    ]
    if not people:
        return Blocks([], {})
    truth = ground_truth(session, {p.stimulus_set_id for p in people})
    # Groups, and the distances remembered for them across calls, are keyed by the set's
    # content: a set's id is the database's own, and another database (a reset study, a
    # second app in the process) gives the same id to other demonstrations.
    from app.services.study.stimuli import get_bundle

    content = {set_id: get_bundle(session, set_id).content_hash for set_id in truth}
    by_id = {p.id: p for p in people}
    adaptive_ids = [p.id for p in people if p.condition == ADAPTIVE]
    planned = _planned_rows(session, adaptive_ids) if adaptive_ids else {}
    groups: dict[tuple[Any, ...], _Answers] = {}
    n_adaptive: set[str] = set()
    fallbacks = shown_planned = 0
    for pid, robot_name, index, selected in _estimate_rows(session, list(by_id), robot):
        p = by_id[pid]
        stimuli = truth.get(p.stimulus_set_id, {}).get(robot_name)
        if stimuli is None:
            continue  # an estimate of a robot the set does not have: nothing to pair it with
        if p.condition == ADAPTIVE:
            key: tuple[Any, ...] = (
                content[p.stimulus_set_id],
                robot_name,
                p.condition,
                p.public_id,
            )
            if key not in groups:
                belief = stimuli.demos("belief")
                demos = adaptive.demos_shown(belief, planned.get((pid, robot_name), {}))
                n_adaptive.add(p.public_id)
                used = sum(1 for t in range(1, len(demos)) if demos[t] is not belief[t])
                shown_planned += used
                fallbacks += len(demos) - 1 - used
                groups[key] = _Answers(stimuli, demos, key)
        else:
            # a traversal participant saw their own draw of the robot's pool
            draw = (p.draws or {}).get(robot_name)
            shown = -1 if draw is None else draw
            key = (content[p.stimulus_set_id], robot_name, p.condition, shown)
            if key not in groups:
                groups[key] = _Answers(stimuli, stimuli.demos(p.condition, draw), key)
        groups[key].given.setdefault(p.public_id, {})[index] = selected
    notes = []
    if n_adaptive:
        notes.append(
            f"{len(n_adaptive)} adaptive participants, each fitted with the demonstrations "
            f"shown to them ({shown_planned} planned live, {fallbacks} the bundle's belief "
            "demonstration where the plan fell back)"
        )
    blocks = [groups[key].block() for key in sorted(groups)]
    return Blocks(blocks, truth, tuple(notes))


def blocks_of_simulated(bundle: Bundle, estimates: Iterable[SimulatedEstimate]) -> list[Block]:
    """Simulated participants' estimates
    (:func:`app.services.analysis.simulated.simulate_estimates`) as fitting blocks, paired
    with their condition's demonstrations as the stored ones are."""
    groups: dict[tuple[Any, ...], _Answers] = {}
    for e in estimates:
        robot = bundle.robots[e.robot]
        key = ("simulated", bundle.content_hash, e.robot, e.condition)
        if key not in groups:
            groups[key] = _Answers(robot, robot.demos(e.condition), key)
        chosen = set(e.selected)
        groups[key].given[e.participant_id] = {
            i: i in chosen for i in range(len(robot.query_points))
        }
    return [groups[key].block() for key in sorted(groups)]


# -- the fit ---------------------------------------------------------------------------------

# Fits by what they were fitted to (the selection and the data's fingerprint, which names
# the database): a memo of a pure computation, right for any app of the process, and
# shared by the dashboard and the commands; like _distances, it stays process-wide.
_cache: dict[tuple[Any, ...], HumanModel] = {}
_cache_lock = threading.Lock()


def _planner_values(planned_with: Mapping[str, Any]) -> dict[str, float | None]:
    belief = planned_with.get("belief") if isinstance(planned_with, Mapping) else None
    belief = belief if isinstance(belief, Mapping) else {}
    default = BeliefModel()
    out: dict[str, float | None] = {
        name: float(belief.get(name, getattr(default, name))) for name in ("gamma", "weight", "d0")
    }
    # The planner's simulated human marks {b > 0.5}: the threshold reader, tau = 0, who
    # has no lapse rate.
    out["lapse"] = None
    out["tau"] = 0.0
    return out


def fit_human_model(
    session: Session,
    selection: Selection,
    robot: str | None = None,
    condition: str | None = None,
) -> HumanModel:
    """The mixture model and the response model fitted to the selection's estimates (of
    one robot and one condition, if given); raises :class:`NoDataError` when there is
    nothing to fit."""
    key = (selection, robot, condition, data_fingerprint(session))
    with _cache_lock:
        cached = _cache.get(key)
    if cached is not None:
        return cached
    data = blocks_of(session, selection, robot, condition)
    stimulus_sets = _stimulus_sets(session, data.truth)
    prior = 0.5
    planned_with: dict[str, Any] = {}
    if stimulus_sets:
        from app.services.study.stimuli import get_bundle

        latest = get_bundle(session, stimulus_sets[-1]["id"])
        planned_with = dict(latest.hyperparameters)
        prior = float(latest.hyperparameter("belief").get("prior", prior))
    try:
        result = humanfit.fit(data.blocks, kind="mixture", prior=prior)
    except FitError as exc:
        raise NoDataError(_no_data_message(selection, robot, condition, str(exc))) from None
    model = HumanModel(
        fit=result,
        report=_report(
            result, selection, robot, condition, stimulus_sets, planned_with, data.notes
        ),
        stimulus_sets=tuple(stimulus_sets),
        planned_with=planned_with,
    )
    with _cache_lock:
        if len(_cache) > 16:
            _cache.clear()
        _cache[key] = model
    return model


def _stimulus_sets(session: Session, truth: Mapping[int, Any]) -> list[dict[str, Any]]:
    from app.services.study.stimuli import get_bundle

    out = []
    for set_id in sorted(truth):
        bundle = get_bundle(session, set_id)
        out.append(
            {
                "id": set_id,
                "content_hash": bundle.content_hash,
                "planner_version": bundle.planner_version,
            }
        )
    return out


def _no_data_message(
    selection: Selection, robot: str | None, condition: str | None, why: str
) -> str:
    which = [f"mode {selection.mode}"]
    which.append("completed and incomplete" if selection.include_partial else "completed only")
    if robot:
        which.append(f"robot {robot}")
    if condition:
        which.append(f"condition {condition}")
    return f"no reachability estimates to fit ({', '.join(which)}; excluded left out): {why}"


def _report(
    result: Fit,
    selection: Selection,
    robot: str | None,
    condition: str | None,
    stimulus_sets: Sequence[Mapping[str, Any]],
    planned_with: Mapping[str, Any],
    data_notes: Sequence[str] = (),
) -> dict[str, Any]:
    return {
        "parameters": {name: result.parameters[name].to_json() for name in PARAMETERS},
        "planner_config": _planner_values(planned_with),
        "n_participants": result.n_participants,
        "n_points": result.n_points,
        "log_likelihood": result.log_likelihood,
        "kind": result.kind,
        "prior": result.prior,
        "method": METHOD,
        "intervals": result.intervals,
        # per parameter, the factor on the profile's 1.92 drop for the participants' spread
        "interval_factors": dict(result.interval_factors),
        "converged": result.converged,
        "notes": [*data_notes, *result.notes],
        "robot": robot,
        "condition": condition,
        "planner_config_version": planned_with.get("version"),
        "stimulus_sets": [dict(s) for s in stimulus_sets],
        "selection": {
            "mode": selection.mode,
            "include_partial": selection.include_partial,
            "excluded": "left out",
        },
    }


def fitted_planner_config(
    model: HumanModel,
    version: str,
    base: Any | None = None,
    now: datetime | None = None,
) -> Any:
    """A new planner config (``planner.config.Config``) with the fitted belief: ``base``,
    else the config the latest stimulus set was planned with, else the planner's default;
    its ``fitted_from`` names the data (date, n, selection, stimulus sets and their
    content hashes)."""
    from planner.config import from_dict, load_config

    if base is None:
        base = from_dict(model.planned_with) if "version" in model.planned_with else load_config()
    report = model.report
    provenance = {
        "source": "python -m app fit-human",
        "date": (now or datetime.now(UTC)).isoformat(timespec="seconds"),
        "n_participants": report["n_participants"],
        "n_points": report["n_points"],
        "robot": report["robot"],
        "condition": report["condition"],
        "selection": report["selection"],
        "stimulus_sets": report["stimulus_sets"],
        "source_bundle_hash": model.stimulus_sets[-1]["content_hash"]
        if model.stimulus_sets
        else None,
    }
    return humanfit.fitted_config(base, model.fit, version, provenance)
