"""The researchers' REST API (docs/protocol.md, section 3): ``/api/admin/*``, Bearer token or the
dashboard's session (with its CSRF header for changes)."""

from __future__ import annotations

import time
from collections.abc import Iterator
from datetime import UTC, datetime
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Depends, FastAPI, HTTPException, Path, Query, Request
from fastapi.responses import JSONResponse, Response, StreamingResponse

from app.config import Settings
from app.deps import (
    AdminUser,
    CurrentBundle,
    KnownParticipant,
    SessionDep,
    SettingsDep,
    current_bundle,
    require_admin_api,
)
from app.services.analysis import figures, observations, pilot
from app.services.analysis import human_model as human_model_service
from app.services.analysis import power as power_service
from app.services.analysis.schemas import (
    AnalysisOut,
    AnalysisQuery,
    HumanModelOut,
    HumanModelQuery,
    PilotIn,
    PilotStartedOut,
    PilotStatusOut,
    PowerOut,
)
from app.services.participant import debug_links
from app.services.recruitment import hits, prolific_returns
from app.services.recruitment.platforms import MTurk
from app.services.recruitment.schemas import (
    HitCost,
    HitCreatedOut,
    HitCreateIn,
    HitExpireIn,
    HitExtendIn,
    HitListOut,
    HitOut,
    HitQuoteOut,
    ProlificReturnsOut,
    Qualification,
)
from app.services.review import dashboard, deletion, exports, payouts, review
from app.services.review import monitor as monitor_service
from app.services.review.schemas import (
    BulkReviewIn,
    BulkReviewOut,
    DebugLinkIn,
    DebugLinkOut,
    DeletedOut,
    DeletionIn,
    DeletionsOut,
    DictionaryOut,
    ExclusionOut,
    MonitorOut,
    OverviewOut,
    ParticipantDetailOut,
    ParticipantSort,
    ParticipantsOut,
    PayoutsIn,
    PayoutsOut,
    PreviewLinkOut,
    PreviewLinksOut,
    ReasonIn,
    RecruitmentIn,
    RecruitmentOut,
    ReviewIn,
    ReviewSetOut,
    SortOrder,
    StimuliOut,
)
from app.services.study.study_config import stored_study_config
from app.vocabulary import Category, Mode, StudyCondition

router = APIRouter(prefix="/api/admin", tags=["admin"], dependencies=[Depends(require_admin_api)])


FILE: dict[str, Any] = {"type": "string", "format": "binary"}
# An exported table as JSON: one object per row, the table's columns (its dictionary's).
ROWS: dict[str, Any] = {
    "type": "array",
    "items": {
        "type": "object",
        "description": "A row: the table's columns (GET /api/admin/export/dictionary).",
    },
}


def _content(status: int, *media_types: str) -> dict[int | str, dict[str, Any]]:
    """The OpenAPI description of a response that is not JSON (``application/json``: an
    exported table's rows)."""
    return {
        status: {
            "content": {
                media: {"schema": ROWS if media == "application/json" else FILE}
                for media in media_types
            }
        }
    }


def install_error_handlers(app: FastAPI) -> None:
    @app.exception_handler(dashboard.NotFound)
    async def _participant_gone(_request: Request, _exc: dashboard.NotFound) -> JSONResponse:
        # The participant's row was there when the route's dependency looked and is gone
        # now (deleted meanwhile): the same 404 as an unknown id, never a 500.
        return JSONResponse({"detail": "unknown participant"}, 404)


@router.get("/overview", response_model=OverviewOut, response_model_exclude_unset=True)
def overview(
    _admin: AdminUser, session: SessionDep, settings: SettingsDep, mode: Mode = "live"
) -> dict[str, Any]:
    result = dashboard.overview(
        session, settings.abandon_after_minutes, settings.active_cutoff_minutes, mode=mode
    )
    result["modes"] = dashboard.mode_counts(session)
    return result


@router.get("/participants", response_model=ParticipantsOut, response_model_exclude_unset=True)
def participants(
    _admin: AdminUser,
    session: SessionDep,
    settings: SettingsDep,
    status: Category | None = None,
    condition: StudyCondition | None = None,
    mode: Mode | None = None,
    q: Annotated[str | None, Query(max_length=200)] = None,
    flagged: bool | None = None,
    sort: ParticipantSort = "created",
    order: SortOrder = "desc",
    page: Annotated[int, Query(ge=1, le=dashboard.MAX_PAGE)] = 1,
    per_page: Annotated[int, Query(ge=1, le=dashboard.MAX_PER_PAGE)] = 50,
) -> dict[str, Any]:
    return dashboard.list_participants(
        session,
        abandon_after_minutes=settings.abandon_after_minutes,
        status=status,
        condition=condition,
        mode=mode,
        search=q,
        flagged=flagged,
        sort=sort,
        order=order,
        page=page,
        per_page=per_page,
    )


@router.get("/monitor", response_model=MonitorOut, response_model_exclude_unset=True)
def monitor(_admin: AdminUser, session: SessionDep, settings: SettingsDep) -> dict[str, Any]:
    """The active participants, their step and time on it; ``stalled`` after 10 minutes
    without a request."""
    return monitor_service.monitor(session, settings.abandon_after_minutes)


@router.get(
    "/participants/{participant_id}",
    response_model=ParticipantDetailOut,
    response_model_exclude_unset=True,
)
def participant(
    participant_id: KnownParticipant, _admin: AdminUser, session: SessionDep, settings: SettingsDep
) -> dict[str, Any]:
    detail = dashboard.participant_detail(session, participant_id, settings.abandon_after_minutes)
    detail["exclusions"] = dashboard.exclusion_history(session, participant_id)
    detail["review"] = review.review_of(session, participant_id)
    return detail


def _set_excluded(
    session: SessionDep, participant_id: str, excluded: bool, reason: str, by: str
) -> dict[str, Any]:
    result = dashboard.set_excluded(session, participant_id, excluded, reason, by=by)
    result["history"] = dashboard.exclusion_history(session, participant_id)
    return result


@router.post(
    "/participants/{participant_id}/exclude",
    response_model=ExclusionOut,
    response_model_exclude_unset=True,
)
def exclude(
    participant_id: KnownParticipant, body: ReasonIn, admin: AdminUser, session: SessionDep
) -> dict[str, Any]:
    return _set_excluded(session, participant_id, True, body.reason, admin)


@router.post(
    "/participants/{participant_id}/include",
    response_model=ExclusionOut,
    response_model_exclude_unset=True,
)
def include(
    participant_id: KnownParticipant, body: ReasonIn, admin: AdminUser, session: SessionDep
) -> dict[str, Any]:
    return _set_excluded(session, participant_id, False, body.reason, admin)


@router.post(
    "/participants/{participant_id}/review",
    response_model=ReviewSetOut,
    response_model_exclude_unset=True,
)
def review_participant(
    participant_id: KnownParticipant, body: ReviewIn, admin: AdminUser, session: SessionDep
) -> dict[str, Any]:
    """Approve or reject a finished participant; 409 once the decision was sent."""
    try:
        return review.set_review(
            session, participant_id, body.decision, body.reason, body.bonus, by=admin
        )
    except review.ReviewConflict as exc:
        raise HTTPException(409, str(exc)) from None
    except review.ReviewRefused as exc:
        raise HTTPException(
            422, [{"loc": ["body", exc.field], "msg": exc.message, "type": "value_error"}]
        ) from None


@router.delete(
    "/participants/{participant_id}",
    response_model=DeletedOut,
    response_model_exclude_unset=True,
)
def delete_participant(
    participant_id: KnownParticipant, admin: AdminUser, session: SessionDep, settings: SettingsDep
) -> dict[str, Any]:
    """Delete the participant's rows at their request (docs/admin.md, "Deletion on
    request"); the audit row keeps when and a keyed hash of the worker ID. 409 while one
    of their payout calls is being sent."""
    try:
        removed = deletion.delete_participant(session, participant_id, settings.secret_key, admin)
    except deletion.DeletionConflict as exc:
        raise HTTPException(409, str(exc)) from None
    return {"deleted": [removed]}


@router.post("/deletions", response_model=DeletedOut, response_model_exclude_unset=True)
def delete_worker(
    body: DeletionIn, admin: AdminUser, session: SessionDep, settings: SettingsDep
) -> dict[str, Any]:
    """Delete every run of the worker ID (compared casefolded); 404 naming it when no
    participant took part with it, and nothing is deleted."""
    try:
        removed = deletion.delete_worker(session, body.worker_id, settings.secret_key, admin)
    except deletion.UnknownWorker:
        raise HTTPException(
            404, f"no participant took part with worker ID {body.worker_id!r}"
        ) from None
    except deletion.DeletionConflict as exc:
        raise HTTPException(409, str(exc)) from None
    return {"deleted": removed}


@router.get("/deletions", response_model=DeletionsOut, response_model_exclude_unset=True)
def deletions(_admin: AdminUser, session: SessionDep) -> dict[str, Any]:
    """The deletions' audit, latest first (when, the run's mode, source, condition and
    status, and how many rows went; never a worker ID)."""
    return deletion.recent(session)


@router.post("/review", response_model=BulkReviewOut, response_model_exclude_unset=True)
def review_many(
    body: BulkReviewIn, admin: AdminUser, request: Request, session: SessionDep
) -> dict[str, Any]:
    """The same decision on many finished participants, by the single review's rules, all
    or none: 422 naming every id that cannot take it, and nothing stored. With ``send``
    the batch's calls go out through the payouts' machinery once every decision is
    stored; each id's ``calls`` say how each went (a call that failed is sent again by
    the next run)."""
    try:
        items = review.set_reviews(
            session,
            body.participant_ids,
            body.decision,
            body.reason,
            body.bonus,
            by=admin,
            dry_run=body.dry_run,
        )
    except review.ReviewRefused as exc:
        raise HTTPException(
            422, [{"loc": ["body", exc.field], "msg": exc.message, "type": "value_error"}]
        ) from None
    except review.BulkRefused as exc:
        raise HTTPException(
            422,
            [
                {
                    "loc": ["body", "participant_ids", index],
                    "msg": why,
                    "type": "unknown_participant" if why == "unknown participant" else "review",
                    "input": public_id,
                }
                for index, public_id, why in exc.problems
            ],
        ) from None
    platforms = request.app.state.platforms
    rule = review.study_bonus_rule(session)
    results = [item.result for item in items]
    answer: dict[str, Any] = {
        "results": results,
        "totals": review.bulk_totals(items, rule),
        "dry_run": body.dry_run,
        "sent": False,
    }
    by_id: dict[str, list[dict[str, Any]]] = {}
    if not body.dry_run:
        by_id = payouts.batch_calls(
            session, platforms, [item.participant_id for item in items], send_now=body.send
        )
        answer["sent"] = body.send
    for result in results:
        result["calls"] = by_id.get(result["id"], [])
    return answer


@router.get("/payouts", response_model=PayoutsOut, response_model_exclude_unset=True)
def payouts_plan(_admin: AdminUser, request: Request, session: SessionDep) -> dict[str, Any]:
    """What a run would send, and what was sent so far."""
    result = payouts.summary(payouts.plan(session, request.app.state.platforms))
    result["status"] = payouts.status(session)
    return result


@router.post("/payouts", response_model=PayoutsOut, response_model_exclude_unset=True)
def payouts_run(
    body: PayoutsIn, _admin: AdminUser, request: Request, session: SessionDep
) -> dict[str, Any]:
    """``{"send": true}`` approves, rejects and pays through the platforms; without it, the
    plan only. A call that another run (in this process or another) is sending is
    answered ``in_progress`` and left to it."""
    platforms = request.app.state.platforms
    if not body.send:
        result = payouts.summary(payouts.plan(session, platforms))
    else:
        result = payouts.send(session, platforms, repay_unconfirmed=body.repay_unconfirmed)
    result["sent"] = body.send
    result["status"] = payouts.status(session)
    return result


@router.get("/recruitment", response_model=RecruitmentOut, response_model_exclude_unset=True)
def get_recruitment(_admin: AdminUser, session: SessionDep) -> dict[str, Any]:
    dashboard.close_if_targets_reached(session)
    return dashboard.recruitment(session)


@router.post("/recruitment", response_model=RecruitmentOut, response_model_exclude_unset=True)
def post_recruitment(body: RecruitmentIn, _admin: AdminUser, session: SessionDep) -> dict[str, Any]:
    return dashboard.set_recruitment(
        session,
        body.open,
        body.target_per_condition,
        set_target="target_per_condition" in body.model_fields_set,
    )


@router.get("/analysis", response_model=AnalysisOut, response_model_exclude_unset=True)
def analysis(
    _admin: AdminUser, session: SessionDep, query: Annotated[AnalysisQuery, Query()]
) -> dict[str, Any]:
    """The analysis over the study's conditions, with the design it runs (``design``: the
    conditions and whether probes are on, from the study config stored with the study);
    ``?by=draw`` adds traversal grouped by the draw each participant saw."""
    report = observations.analysis_report(session, query.selection(), query.analysis_unit())
    if query.by == "draw":
        report = {**report, "by_draw": observations.draw_report(session, query.selection())}
    return report


@router.get(
    "/analysis/figures/{name}.{fmt}",
    response_class=Response,
    responses=_content(200, "image/png", "image/svg+xml"),
)
def figure(
    name: str,
    fmt: str,
    _admin: AdminUser,
    session: SessionDep,
    query: Annotated[AnalysisQuery, Query()],
) -> Response:
    if name not in figures.FIGURES or fmt not in figures.FORMATS:
        raise HTTPException(404, "unknown figure")
    result = observations.analysis_report(session, query.selection(), query.analysis_unit())
    body = figures.render(result, name, fmt)
    media = "image/png" if fmt == "png" else "image/svg+xml"
    return Response(
        body,
        media_type=media,
        headers={"Content-Disposition": f'inline; filename="{name}.{fmt}"'},
    )


@router.get("/human-model", response_model=HumanModelOut, response_model_exclude_unset=True)
def human_model(
    _admin: AdminUser, session: SessionDep, query: Annotated[HumanModelQuery, Query()]
) -> dict[str, Any]:
    """The belief model and a lapse rate fitted to the selection's reachability estimates
    (docs/protocol.md, section 8); 409 when the selection has none."""
    try:
        model = human_model_service.fit_human_model(
            session, query.selection(), query.robot_name(), query.condition_name()
        )
    except human_model_service.NoDataError as exc:
        raise HTTPException(409, str(exc)) from None
    return model.report


ExportMode = Literal["live", "sandbox", "debug", "all"]


def _export_options(secret_key: str, identify: bool, mode: ExportMode) -> exports.ExportOptions:
    return exports.ExportOptions(
        secret_key=secret_key, identify=identify, mode=None if mode == "all" else mode
    )


@router.get(
    "/export",
    response_class=StreamingResponse,
    responses=_content(200, "text/csv", "application/json"),
)
def export(
    request: Request,
    _admin: AdminUser,
    settings: SettingsDep,
    table: Literal[
        "participants",
        "observations",
        "estimates",
        "probes",
        "planned_demos",
        "moves",
        "ratings",
        "views",
        "events",
        "demographics",
        "steps",
        "mturk_review",
        "bonuses",
    ],
    format: Literal["csv", "json"] = "csv",
    identify: bool = False,
    mode: ExportMode = "live",
) -> StreamingResponse:
    options = _export_options(settings.secret_key, identify, mode)
    maker = request.app.state.sessionmaker

    def body() -> Iterator[bytes]:
        # Streamed from a session of its own: the table may be a million rows.
        with maker() as session:
            for piece in exports.chunks(table, format, exports.iter_rows(session, table, options)):
                yield piece.encode()

    media = "text/csv; charset=utf-8" if format == "csv" else "application/json"
    return StreamingResponse(
        body(),
        media_type=media,
        headers={"Content-Disposition": f'attachment; filename="{table}-{mode}.{format}"'},
    )


@router.get(
    "/export/archive",
    response_class=StreamingResponse,
    responses=_content(200, "application/zip"),
)
def export_archive(
    _admin: AdminUser,
    session: SessionDep,
    settings: SettingsDep,
    identify: bool = False,
    mode: ExportMode = "live",
) -> StreamingResponse:
    options = _export_options(settings.secret_key, identify, mode)
    spool = exports.archive_file(session, options)

    def body() -> Iterator[bytes]:
        with spool:
            while piece := spool.read(2**20):
                yield piece

    return StreamingResponse(
        body(),
        media_type="application/zip",
        headers={"Content-Disposition": f'attachment; filename="calib-{mode}.zip"'},
    )


@router.get("/export/dictionary", response_model=DictionaryOut, response_model_exclude_unset=True)
def export_dictionary(_admin: AdminUser, session: SessionDep) -> dict[str, Any]:
    return exports.dictionary_json(dashboard.study_conditions(session))


@router.get("/stimuli", response_model=StimuliOut, response_model_exclude_unset=True)
def stimuli(_admin: AdminUser, session: SessionDep, current: CurrentBundle) -> dict[str, Any]:
    result = dashboard.stimuli_overview(current.bundle, dashboard.study_conditions(session))
    result["stimulus_set_id"] = current.stimulus_set_id
    return result


@router.post(
    "/pilot",
    status_code=202,
    response_model=PilotStartedOut,
    response_model_exclude_unset=True,
)
def start_pilot(
    body: PilotIn,
    request: Request,
    _admin: AdminUser,
    session: SessionDep,
    settings: SettingsDep,
    current: CurrentBundle,
) -> dict[str, Any]:
    started = pilot.start_pilot(
        request.app.state.sessionmaker,
        str(request.base_url).rstrip("/"),
        current.bundle,
        body.n,
        body.seed,
        settings.secret_key,
        body.response,
    )
    return {"started": started, **pilot.RUNS.status(session)}


@router.get("/pilot", response_model=PilotStatusOut, response_model_exclude_unset=True)
def pilot_status(_admin: AdminUser, session: SessionDep) -> dict[str, Any]:
    return pilot.RUNS.status(session)


@router.post("/debug-links")
async def make_debug_link(
    body: DebugLinkIn, _admin: AdminUser, settings: SettingsDep
) -> DebugLinkOut:
    """A signed link that opens the study in mode ``debug`` (kept apart from live data)
    until it expires; whoever holds it may use it until then."""
    token = debug_links.make_debug_token(settings.secret_key, body.hours)
    # The expiry as the token carries it (``now=0``: read it, whatever the time).
    expiry = debug_links.debug_token_expiry(settings.secret_key, token, now=0)
    assert expiry is not None
    return DebugLinkOut(url=f"/study?debug={token}", expires_at=datetime.fromtimestamp(expiry, UTC))


@router.post("/preview-links")
def make_preview_links(
    body: DebugLinkIn, _admin: AdminUser, settings: SettingsDep, session: SessionDep
) -> PreviewLinksOut:
    """One signed preview link per condition of the study: each opens the study in mode
    ``debug`` (never counted among live data, a ``TEST-`` code) directly in its condition,
    also in production, until it expires."""
    now = time.time()
    links = [
        PreviewLinkOut(
            condition=condition,
            url="/study?debug="
            + debug_links.make_debug_token(settings.secret_key, body.hours, now, condition),
        )
        for condition in stored_study_config(session).conditions
    ]
    expiry = int(now + body.hours * 3600)
    return PreviewLinksOut(links=links, expires_at=datetime.fromtimestamp(expiry, UTC))


@router.get("/power", response_model=PowerOut, response_model_exclude_unset=True)
def power(
    _admin: AdminUser,
    session: SessionDep,
    n_per_condition: Annotated[
        int | None, Query(ge=2, le=power_service.MAX_N_PER_CONDITION)
    ] = None,
    runs: Annotated[int | None, Query(ge=1, le=100)] = None,
    seed: Annotated[int, Query(ge=0, lt=2**32)] = 0,
) -> dict[str, Any]:
    """Power by simulation of the study's conditions at N per condition (default: the
    study's target), with 20 runs or as many as fit in a request; for more runs,
    ``python -m app power``."""
    target = dashboard.get_study(session).target_per_condition
    try:
        n, planned_runs = power_service.plan_request(n_per_condition, runs, target)
    except power_service.PowerRequestError as exc:
        raise HTTPException(
            422, [{"loc": ["query", exc.field], "msg": exc.message, "type": exc.kind}]
        ) from None
    current = current_bundle(session)
    return power_service.estimate_power(
        current.bundle,
        n,
        runs=planned_runs,
        seed=seed,
        conditions=dashboard.study_conditions(session),
    )


# -- HITs ------------------------------------------------------------------------------------

# What each kind of HitError answers: this server cannot call (409), MTurk refused (502),
# MTurk did not answer (504: it may have acted).
HIT_ERROR_STATUS = {"config": 409, "refused": 502, "failed": 502, "unknown": 504}
HitId = Annotated[str, Path(pattern=r"^[A-Za-z0-9]{1,64}$")]


def _hit_error(exc: hits.HitError) -> HTTPException:
    return HTTPException(HIT_ERROR_STATUS.get(exc.kind, 502), str(exc))


@router.get("/hits")
def list_hits(
    _admin: AdminUser,
    request: Request,
    session: SessionDep,
    settings: SettingsDep,
    sandbox: bool | None = None,
) -> HitListOut:
    """The HITs of an endpoint (default: ``CALIB_MTURK_SANDBOX``'s), MTurk's and this
    server's own."""
    wanted = settings.mturk_sandbox if sandbox is None else sandbox
    mturk = hits.client_for(request.app.state.platforms, settings, wanted)
    return HitListOut.model_validate(hits.list_hits(session, mturk, wanted))


@router.post("/hits/quote", response_model_exclude_unset=True)
def quote_hit(
    body: HitCreateIn, _admin: AdminUser, session: SessionDep, settings: SettingsDep
) -> HitQuoteOut:
    """What creating this HIT would cost and send; nothing is sent."""
    spec = body.spec()
    try:
        url, url_error = hits.study_url(spec, settings), None
    except hits.HitError as exc:
        url, url_error = None, str(exc)
    return HitQuoteOut(
        cost=HitCost.model_validate(hits.cost(spec.reward, spec.assignments).as_dict()),
        url=url,
        url_error=url_error,
        sandbox=spec.sandbox,
        exclude_previous=spec.exclude_previous,
        excluded_workers=len(hits.previous_workers(session, spec.sandbox))
        if spec.exclude_previous
        else 0,
        qualifications=[
            Qualification.model_validate(q)
            for q in hits.qualification_requirements(
                spec, "(earlier participants)" if spec.exclude_previous else None
            )
        ],
    )


@router.post(
    "/prolific/returns",
    response_model=ProlificReturnsOut,
    response_model_exclude_unset=True,
)
def check_prolific_returns(_admin: AdminUser, request: Request) -> dict[str, Any]:
    """Ask Prolific now for the study's returned and timed-out submissions and free their
    participants' slots (what live arrivals start at most once a minute): the studies
    asked about, what Prolific listed, the participants marked and any error. 409 without
    Prolific credentials."""
    platforms = request.app.state.platforms
    if platforms.prolific is None:
        raise HTTPException(
            409, "Prolific is not configured: set CALIB_PROLIFIC_TOKEN to check submissions"
        )
    return prolific_returns.check(request.app.state.engine, platforms).as_dict()


@router.post("/hits")
def create_hit(
    body: HitCreateIn,
    _admin: AdminUser,
    request: Request,
    session: SessionDep,
    settings: SettingsDep,
) -> HitCreatedOut:
    """Create the HIT on MTurk (with a UniqueRequestToken; stored first). 422 names a value
    out of MTurk's bounds, before any call; 409 without credentials or a study URL."""
    spec = body.spec()
    try:
        url = hits.study_url(spec, settings)
        mturk = hits.require(hits.client_for(request.app.state.platforms, settings, spec.sandbox))
        created = hits.create(session, mturk, spec, url)
    except hits.HitError as exc:
        raise _hit_error(exc) from None
    return HitCreatedOut(
        hit=HitOut.model_validate(hits.hit_view(created.hit, spec.sandbox, recorded=True)),
        cost=HitCost.model_validate(hits.cost(spec.reward, spec.assignments).as_dict()),
        note=created.note,
        excluded_workers=created.record.excluded_workers,
    )


def _hit_client(
    request: Request, session: SessionDep, settings: Settings, hit_id: str, sandbox: bool | None
) -> MTurk:
    """The client of a HIT's endpoint: a HIT this server created knows its own; another is on
    the one asked for, else ``CALIB_MTURK_SANDBOX``'s."""
    stored = hits.sandbox_of(session, hit_id)
    wanted = stored if stored is not None and sandbox is None else sandbox
    if wanted is None:
        wanted = settings.mturk_sandbox
    return hits.require(hits.client_for(request.app.state.platforms, settings, wanted))


@router.post("/hits/{hit_id}/extend")
def extend_hit(
    hit_id: HitId,
    body: HitExtendIn,
    _admin: AdminUser,
    request: Request,
    session: SessionDep,
    settings: SettingsDep,
) -> HitOut:
    """Add assignments and/or push the expiration back by some hours."""
    try:
        mturk = _hit_client(request, session, settings, hit_id, body.sandbox)
        view = hits.extend(session, mturk, hit_id, body.add_assignments, body.extend_hours)
    except hits.HitError as exc:
        raise _hit_error(exc) from None
    return HitOut.model_validate(view)


@router.post("/hits/{hit_id}/expire")
def expire_hit(
    hit_id: HitId,
    body: HitExpireIn,
    _admin: AdminUser,
    request: Request,
    session: SessionDep,
    settings: SettingsDep,
) -> HitOut:
    """Expire the HIT now (workers already at work may still submit)."""
    try:
        mturk = _hit_client(request, session, settings, hit_id, body.sandbox)
        view = hits.expire(session, mturk, hit_id)
    except hits.HitError as exc:
        raise _hit_error(exc) from None
    return HitOut.model_validate(view)
