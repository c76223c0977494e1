"""The researchers' dashboard: server-rendered pages under ``/admin``, a password login with a
signed session cookie, CSRF tokens on every form."""

from __future__ import annotations

import json
from typing import Annotated, Any
from urllib.parse import quote

from fastapi import APIRouter, FastAPI, Form, HTTPException, Request
from fastapi.responses import HTMLResponse, RedirectResponse, Response
from pydantic import ValidationError

from app.config import Settings
from app.deps import (
    AdminLoginRequired,
    AdminPage,
    CurrentBundle,
    KnownParticipant,
    SessionDep,
    SettingsDep,
)
from app.runtime import RuntimeDep
from app.services.analysis import analysis as analysis_service
from app.services.analysis import observations, pilot
from app.services.analysis import power as power_service
from app.services.analysis.schemas import AnalysisQuery, PilotIn
from app.services.recruitment import hits
from app.services.review import dashboard, deletion, exports, payouts, quality, review
from app.services.review import monitor as monitor_service
from app.services.review.schemas import ReasonIn, RecruitmentIn
from app.services.study import auth
from app.services.study.stimuli import get_bundle
from app.templating import templates
from app.vocabulary import CATEGORIES, MODES

router = APIRouter(prefix="/admin", include_in_schema=False)

PUBLIC_PATHS = frozenset({"/admin/login"})


def _page(
    request: Request, name: str, session: auth.AdminSession | None, **context: Any
) -> HTMLResponse:
    return templates.TemplateResponse(
        request,
        f"admin/{name}",
        {"csrf": session.csrf if session else "", "nav": name, **context},
    )


def _secure(request: Request) -> bool:
    """Whether the admin cookies carry ``Secure``: always in production (TLS usually ends at
    a proxy, so the scheme the server sees says nothing), and over HTTPS."""
    settings: Settings = request.app.state.settings
    return settings.is_production or request.url.scheme == "https"


def _check_csrf(session: auth.AdminSession, token: str) -> None:
    if not auth.same_secret(token, session.csrf):
        raise HTTPException(403, "missing or invalid CSRF token")


def _form_error(exc: ValidationError, fields: dict[str, str] | None = None) -> str:
    """A form's refusal in words: the field (by its form name) and what is wrong."""
    error = exc.errors()[0]
    name = str(error["loc"][0]) if error["loc"] else "form"
    return f"{(fields or {}).get(name, name)}: {error['msg']}"


def _safe_next(target: str | None) -> str:
    if target and target.startswith("/admin") and not target.startswith("//"):
        return target
    return "/admin"


# -- login -----------------------------------------------------------------------------------


def _login_page(request: Request, next_path: str, error: str | None, status: int) -> Response:
    token = auth.new_login_csrf()
    response = templates.TemplateResponse(
        request,
        "admin/login.html",
        {"login_csrf": token, "next": next_path, "error": error, "csrf": "", "nav": "login"},
        status_code=status,
    )
    response.set_cookie(
        auth.LOGIN_CSRF_COOKIE,
        token,
        max_age=3600,
        httponly=True,
        samesite="lax",
        secure=_secure(request),
        path="/admin",
    )
    return response


@router.get("/login")
def login_form(request: Request, next: str | None = None) -> Response:
    return _login_page(request, _safe_next(next), None, 200)


@router.post("/login")
def login(
    request: Request,
    settings: SettingsDep,
    session: SessionDep,
    runtime: RuntimeDep,
    password: Annotated[str, Form()] = "",
    csrf: Annotated[str, Form()] = "",
    next: Annotated[str, Form()] = "/admin",
) -> Response:
    target = _safe_next(next)
    client = request.client.host if request.client else "unknown"
    throttle = runtime.login_throttle
    wait = throttle.retry_after(client)
    if wait is not None:
        response = _login_page(
            request, target, f"Too many wrong passwords; try again in {wait:.0f} s.", 429
        )
        response.headers["Retry-After"] = str(int(wait))
        return response
    if not auth.same_secret(csrf, request.cookies.get(auth.LOGIN_CSRF_COOKIE, "")):
        return _login_page(request, target, "The form expired; please try again.", 403)
    if not auth.same_secret(password, settings.admin_password):
        throttle.failed(client)
        return _login_page(request, target, "Wrong password.", 401)
    throttle.succeeded(client)
    _session, cookie = auth.start_session(session, settings.secret_key, client)
    response = RedirectResponse(target, status_code=303)
    response.set_cookie(
        auth.SESSION_COOKIE,
        cookie,
        max_age=auth.SESSION_MAX_AGE_S,
        httponly=True,
        samesite="lax",
        secure=_secure(request),
        path="/",
    )
    response.delete_cookie(
        auth.LOGIN_CSRF_COOKIE, path="/admin", secure=_secure(request), httponly=True
    )
    return response


@router.post("/logout")
def logout(
    request: Request, admin: AdminPage, session: SessionDep, csrf: Annotated[str, Form()] = ""
) -> Response:
    _check_csrf(admin, csrf)
    # Ended on the server: the cookie, wherever a copy of it is, no longer counts.
    auth.end_session(session, admin.sid)
    response = RedirectResponse("/admin/login", status_code=303)
    response.delete_cookie(
        auth.SESSION_COOKIE, path="/", secure=_secure(request), httponly=True, samesite="lax"
    )
    return response


# -- overview and recruitment ----------------------------------------------------------------


@router.get("")
def overview(
    request: Request, admin: AdminPage, session: SessionDep, settings: SettingsDep
) -> HTMLResponse:
    data = dashboard.overview(
        session, settings.abandon_after_minutes, settings.active_cutoff_minutes
    )
    pilot_data = dashboard.overview(
        session, settings.abandon_after_minutes, settings.active_cutoff_minutes, mode="debug"
    )
    return _page(
        request,
        "overview.html",
        admin,
        title="Overview",
        data=data,
        pilot=pilot_data,
        pilot_run=pilot.RUNS.status(session),
        monitor=monitor_service.monitor(session, settings.abandon_after_minutes),
        stalled_after=monitor_service.STALLED_AFTER_MINUTES,
        categories=CATEGORIES,
        payouts=payouts.status(session),
        payout_plan=payouts.summary(payouts.plan(session, request.app.state.platforms)),
        platforms=request.app.state.platforms,
    )


@router.post("/recruitment")
def recruitment(
    admin: AdminPage,
    session: SessionDep,
    csrf: Annotated[str, Form()] = "",
    open: Annotated[str, Form()] = "",
    target: Annotated[str, Form()] = "",
) -> Response:
    _check_csrf(admin, csrf)
    try:
        body = RecruitmentIn.model_validate(
            {"open": open == "on", "target_per_condition": target.strip() or None}
        )
    except ValidationError as exc:
        raise HTTPException(422, _form_error(exc, {"target_per_condition": "target"})) from None
    dashboard.set_recruitment(session, body.open, body.target_per_condition)
    return RedirectResponse("/admin", status_code=303)


@router.post("/pilot")
def start_pilot(
    request: Request,
    admin: AdminPage,
    settings: SettingsDep,
    current: CurrentBundle,
    csrf: Annotated[str, Form()] = "",
    n: Annotated[str, Form()] = "30",
    response: Annotated[str, Form()] = "threshold",
) -> Response:
    _check_csrf(admin, csrf)
    try:
        body = PilotIn.model_validate({"n": n, "response": response})
    except ValidationError as exc:
        raise HTTPException(422, _form_error(exc)) from None
    pilot.start_pilot(
        request.app.state.sessionmaker,
        str(request.base_url).rstrip("/"),
        current.bundle,
        body.n,
        None,
        settings.secret_key,
        body.response,
    )
    return RedirectResponse("/admin", status_code=303)


# -- participants ----------------------------------------------------------------------------


@router.get("/participants")
def participants(
    request: Request,
    admin: AdminPage,
    session: SessionDep,
    settings: SettingsDep,
    status: str | None = None,
    condition: str | None = None,
    mode: str | None = None,
    q: str | None = None,
    flagged: str | None = None,
    sort: str | None = None,
    order: str | None = None,
    page: int = 1,
    per_page: int = 50,
) -> HTMLResponse:
    conditions = dashboard.study_conditions(session)
    filters = {
        "status": status if status in CATEGORIES else None,
        "condition": condition if condition in conditions else None,
        "mode": mode if mode in MODES else None,
        "q": (q or "").strip()[:200] or None,
        "flagged": flagged if flagged in ("true", "false") else None,
    }
    # A value edited into the URL falls back to the default order.
    sort = sort if sort in dashboard.SORTS else "created"
    order = order if order in ("asc", "desc") else "desc"
    data = dashboard.list_participants(
        session,
        abandon_after_minutes=settings.abandon_after_minutes,
        status=filters["status"],
        condition=filters["condition"],
        mode=filters["mode"],
        search=filters["q"],
        flagged=None if filters["flagged"] is None else filters["flagged"] == "true",
        sort=sort,
        order=order,
        # A page number edited into the URL is clamped, never handed to the database as is.
        page=max(1, min(page, dashboard.MAX_PAGE)),
        per_page=max(1, min(per_page, dashboard.MAX_PER_PAGE)),
    )
    query = {k: v for k, v in filters.items() if v}
    return _page(
        request,
        "participants.html",
        admin,
        title="Participants",
        data=data,
        filters=filters,
        query=query,
        sort=sort,
        order=order,
        sorts=dashboard.SORTS,
        categories=CATEGORIES,
        conditions=conditions,
        modes=MODES,
        rule=review.study_bonus_rule(session).to_dict(),
        max_bulk=review.MAX_BULK,
        deletions=deletion.recent(session, limit=0),
        deleted=request.query_params.get("deleted"),
    )


@router.get("/participants/{participant_id}")
def participant(
    # The login first: an unknown id must not answer before the credentials are checked.
    admin: AdminPage,
    participant_id: KnownParticipant,
    request: Request,
    session: SessionDep,
    settings: SettingsDep,
) -> HTMLResponse:
    detail = dashboard.participant_detail(session, participant_id, settings.abandon_after_minutes)
    history = dashboard.exclusion_history(session, participant_id)
    replay = {r["robot"]: r["game"] for r in detail["robots"]}
    # Each estimate over the true reachable workspace (researcher-only ground truth).
    estimates = {
        r["robot"]: {
            "geometry": r["game"]["geometry"],
            "demos": r["game"]["demos"],
            "selected": r["selected"],
            "iou": r["iou"],
            **(r["truth"] or {"query_points": [], "grid": None}),
        }
        for r in detail["robots"]
    }
    # An adaptive participant's planned demonstrations, each with the belief it was planned
    # from and the probe it followed (drawn over the robot's query points).
    planned = {
        r["robot"]: {
            "geometry": r["game"]["geometry"],
            "demos": r["game"]["demos"],
            "query_points": (r["truth"] or {}).get("query_points", []),
            "planned_demos": r["planned_demos"],
        }
        for r in detail["robots"]
        if r["planned_demos"]
    }
    return _page(
        request,
        "participant.html",
        admin,
        title=f"Participant {participant_id}",
        detail=detail,
        history=history,
        review=review.review_of(session, participant_id),
        replay_json=json.dumps(replay),
        estimates_json=json.dumps(estimates),
        planned_json=json.dumps(planned) if planned else "",
        flag_meanings=quality.FLAGS,
        longest_step=max((s["seconds"] or 0.0 for s in detail["steps"]), default=0.0),
    )


@router.post("/participants/{participant_id}/{action}")
def exclusion(
    admin: AdminPage,
    participant_id: KnownParticipant,
    action: str,
    session: SessionDep,
    csrf: Annotated[str, Form()] = "",
    reason: Annotated[str, Form()] = "",
) -> Response:
    _check_csrf(admin, csrf)
    if action not in ("exclude", "include"):
        raise HTTPException(404, "unknown action")
    try:
        body = ReasonIn(reason=reason)
    except ValidationError as exc:
        raise HTTPException(422, _form_error(exc)) from None
    dashboard.set_excluded(session, participant_id, action == "exclude", body.reason)
    return RedirectResponse(f"/admin/participants/{participant_id}", status_code=303)


# -- analysis, stimuli, exports --------------------------------------------------------------


@router.get("/analysis")
def analysis(
    request: Request,
    admin: AdminPage,
    session: SessionDep,
    include: str | None = None,
    mode: str | None = None,
    unit: str | None = None,
) -> HTMLResponse:
    try:
        query_in = AnalysisQuery.model_validate({"include": include, "mode": mode, "unit": unit})
    except ValidationError:
        query_in = AnalysisQuery()  # a value edited into the URL: the default selection
    selection = query_in.selection()
    analysis_unit = query_in.analysis_unit()
    result = observations.analysis_report(session, selection, analysis_unit)

    def query_for(u: str) -> str:
        return "&".join(
            part
            for part in (
                "include=partial" if selection.include_partial else "",
                f"mode={selection.mode}" if selection.mode != "live" else "",
                f"unit={u}" if u != "pooled" else "",
            )
            if part
        )

    query = query_for(analysis_unit)
    # The toggle's links: the same selection under each unit.
    unit_links = {
        u: "/admin/analysis" + (f"?{q}" if (q := query_for(u)) else "")
        for u in analysis_service.UNITS
    }
    return _page(
        request,
        "analysis.html",
        admin,
        title="Analysis",
        result=result,
        selection=selection,
        unit=analysis_unit,
        unit_links=unit_links,
        query=query,
        measures=analysis_service.MEASURES,
        items=analysis_service.LIKERT_ITEMS,
        # The conditions compared (the study's own) and every pair of them, as tested.
        conditions=result["conditions"],
        robots=analysis_service.ROBOTS,
        pairs=list(result["tests"]["iou"]["pairwise"]),
    )


@router.get("/stimuli")
def stimuli(request: Request, admin: AdminPage, session: SessionDep) -> HTMLResponse:
    return _page(
        request,
        "stimuli.html",
        admin,
        title="Stimuli",
        conditions=dashboard.study_conditions(session),
    )


@router.get("/exports")
def exports_page(request: Request, admin: AdminPage, session: SessionDep) -> HTMLResponse:
    return _page(
        request,
        "exports.html",
        admin,
        title="Exports",
        tables=exports.dictionary(dashboard.study_conditions(session)),
    )


@router.get("/hits")
def hits_page(request: Request, admin: AdminPage, settings: SettingsDep) -> HTMLResponse:
    """The HITs and the create form; the list is read from the API by the page's script."""
    return _page(
        request,
        "hits.html",
        admin,
        title="HITs",
        sandbox=settings.mturk_sandbox,
        has_mturk=settings.has_mturk,
        study_url=settings.study_url,
        default_title=hits.DEFAULT_TITLE,
        fee_rule=hits.fee_rule(),
    )


def install_error_handlers(app: FastAPI) -> None:
    @app.exception_handler(AdminLoginRequired)
    async def _login_required(_request: Request, exc: AdminLoginRequired) -> Response:
        return RedirectResponse(f"/admin/login?next={quote(exc.next_path)}", status_code=303)


@router.get("/power")
def power_page(
    request: Request,
    admin: AdminPage,
    session: SessionDep,
    n: int | None = None,
    runs: int = 20,
) -> HTMLResponse:
    target = dashboard.get_study(session).target_per_condition
    result = None
    error = None
    if n is not None:
        stimulus_set = dashboard.current_stimulus_set(session)
        try:
            planned_n, planned_runs = power_service.plan_request(n, runs, target)
        except power_service.PowerRequestError as exc:
            error = exc.message[0].upper() + exc.message[1:] + "."
        else:
            if stimulus_set is None:
                error = "No stimulus set is stored yet."
            else:
                bundle = get_bundle(session, stimulus_set.id)
                result = power_service.estimate_power(
                    bundle,
                    planned_n,
                    runs=planned_runs,
                    conditions=dashboard.study_conditions(session),
                )
    return _page(
        request,
        "power.html",
        admin,
        title="Power",
        target=target,
        n=n or target or 70,
        runs=runs,
        result=result,
        error=error,
    )
