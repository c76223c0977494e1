"""The human belief model fitted to the participants' reachability estimates
(docs/protocol.md, section 8): ``GET /api/admin/human-model`` and
``python -m app fit-human``.

Each participant's estimate of a robot is read from the stored estimate rows (one per
query point, selected or not) and paired with the demonstrations of the participant's
condition in the participant's own stimulus set; participants who watched the same
demonstrations share one block of :mod:`planner.humanfit`. The participants are the
analysis's selection (:class:`app.services.observations.Selection`: ``?mode=`` and
``?include=``, excluded participants never), optionally one robot and one condition.
The fit is memoised on the data's fingerprint, as the analysis is.
"""

from __future__ import annotations

import threading
from collections import defaultdict
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Any

import numpy as np
from sqlalchemy import select
from sqlalchemy.orm import Session

from app.models import Estimate
from app.services.observations import (
    IN_CHUNK,
    Selection,
    data_fingerprint,
    ground_truth,
    selected_participants,
)
from planner import humanfit
from planner.belief import BeliefModel
from planner.humanfit import Block, Fit, FitError
from planner.stimuli import RobotStimuli

PARAMETERS = humanfit.PARAMETERS["mixture"]  # gamma, weight, d0, lapse
METHOD = (
    "maximum likelihood: each query point selected with probability "
    "(1 - lapse) b(x) + lapse / 2; 95 % profile-likelihood intervals (a 1.92 drop)"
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

_distances: dict[tuple[int, str, str], np.ndarray] = {}
_distances_lock = threading.Lock()


def _demo_distances(set_id: int, robot: RobotStimuli, condition: str) -> np.ndarray:
    """(T, M): the robot's query points to the condition's demos (a stored set never
    changes, so once per process)."""
    key = (set_id, robot.name, condition)
    with _distances_lock:
        cached = _distances.get(key)
    if cached is None:
        paths = [d.path for d in robot.demos(condition)]
        cached = humanfit.path_distances(paths, robot.query_array(), robot.workspace_width)
        with _distances_lock:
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


def blocks_of(
    session: Session,
    selection: Selection,
    robot: str | None = None,
    condition: str | None = None,
) -> tuple[list[Block], dict[int, Any]]:
    """The selection's estimates as fitting blocks (one per stimulus set x robot x
    condition), and the stimulus sets' robots by set id."""
    people = [
        p
        for p in selected_participants(session, selection)
        if condition is None or p.condition == condition
    ]
    if not people:
        return [], {}
    truth = ground_truth(session, {p.stimulus_set_id for p in people})
    by_id = {p.id: p for p in people}
    # answers[(set, robot, condition)][participant] = {query index: selected}
    answers: dict[tuple[int, str, str], dict[str, dict[int, bool]]] = defaultdict(dict)
    for pid, robot_name, index, selected in _estimate_rows(session, list(by_id), robot):
        p = by_id[pid]
        key = (p.stimulus_set_id, robot_name, p.condition)
        answers[key].setdefault(p.public_id, {})[index] = selected
    blocks = []
    for (set_id, robot_name, cond), given in sorted(answers.items()):
        stimuli = truth.get(set_id, {}).get(robot_name)
        if stimuli is None:
            continue  # an estimate of a robot the set does not have: nothing to pair it with
        distances = _demo_distances(set_id, stimuli, cond)
        m = distances.shape[1]
        table = np.full((len(given), m), np.nan)
        for row, chosen in enumerate(given.values()):
            for index, selected in chosen.items():
                if 0 <= index < m:
                    table[row, index] = float(selected)
        present = ~np.isnan(table)
        blocks.append(
            Block(
                distances=distances,
                selected=np.where(present, table, 0.0).sum(axis=0),
                answered=present.sum(axis=0).astype(float),
                participants=frozenset(given),
            )
        )
    return blocks, truth


# -- the fit ---------------------------------------------------------------------------------

_cache: dict[tuple[Any, ...], HumanModel] = {}
_cache_lock = threading.Lock()


def _planner_values(planned_with: Mapping[str, Any]) -> dict[str, float | None]:
    belief = planned_with.get("belief") if isinstance(planned_with, Mapping) else None
    belief = belief if isinstance(belief, Mapping) else {}
    default = BeliefModel()
    out: dict[str, float | None] = {
        name: float(belief.get(name, getattr(default, name))) for name in ("gamma", "weight", "d0")
    }
    out["lapse"] = None  # the planner's simulated human answers b > 0.5: no lapse
    return out


def fit_human_model(
    session: Session,
    selection: Selection,
    robot: str | None = None,
    condition: str | None = None,
) -> HumanModel:
    """The mixture model fitted to the selection's estimates (of one robot and one
    condition, if given); raises :class:`NoDataError` when there is nothing to fit."""
    key = (selection, robot, condition, data_fingerprint(session))
    with _cache_lock:
        cached = _cache.get(key)
    if cached is not None:
        return cached
    blocks, truth = blocks_of(session, selection, robot, condition)
    stimulus_sets = _stimulus_sets(session, truth)
    prior = 0.5
    planned_with: dict[str, Any] = {}
    if stimulus_sets:
        from app.services.stimuli import get_bundle

        latest = get_bundle(session, stimulus_sets[-1]["id"])
        planned_with = dict(latest.hyperparameters)
        prior = float(latest.hyperparameter("belief").get("prior", prior))
    try:
        result = humanfit.fit(blocks, kind="mixture", prior=prior)
    except FitError as exc:
        raise NoDataError(_no_data_message(selection, robot, condition, str(exc))) from None
    model = HumanModel(
        fit=result,
        report=_report(result, selection, robot, condition, stimulus_sets, planned_with),
        stimulus_sets=tuple(stimulus_sets),
        planned_with=planned_with,
    )
    with _cache_lock:
        if len(_cache) > 16:
            _cache.clear()
        _cache[key] = model
    return model


def _stimulus_sets(session: Session, truth: Mapping[int, Any]) -> list[dict[str, Any]]:
    from app.services.stimuli import get_bundle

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
        "converged": result.converged,
        "notes": list(result.notes),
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
