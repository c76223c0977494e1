"""The participant API (docs/protocol.md, section 3). Thin: each route hands over to a service.

The routes are ``async def`` and do their database work on the event loop itself. Each
takes a millisecond or two of CPU and a few short queries; in FastAPI's thread pool the
hops between loop and threads, and dozens of threads taking turns at the GIL, cost more
than the work (and a writer holding SQLite's lock waited for the GIL behind readers).
Run inline, a worker answers participants one after another at the speed of its core.
Long work (exports, analysis, the dashboard) stays in the thread pool: admin routes are
plain ``def``.
"""

from __future__ import annotations

import json
from datetime import UTC, datetime, timedelta
from typing import Any

from fastapi import APIRouter, FastAPI, Request, Response
from fastapi.encoders import jsonable_encoder
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse

from app.deps import SettingsDep
from app.participant_deps import (
    SESSION_COOKIE,
    ParticipantRequest,
    ParticipantRoute,
    SessionRateLimit,
    StudyConfigDep,
    current,
)
from app.services.adaptive import adaptive
from app.services.participant import answers
from app.services.participant.answers import (
    AnswerConflict,
    HasStep,
    InvalidAnswer,
    StepConflict,
    TooManyAnswers,
    TooSoon,
    current_step,
)
from app.services.participant.assignment import (
    Arrival,
    ModeNotAllowed,
    RecruitmentClosed,
    RepeatWorker,
    StudyNotReady,
    arrive,
    mode_allowed,
)
from app.services.participant.debug_links import debug_token_condition
from app.services.participant.schemas import (
    ClientEvent,
    DemographicsAnswer,
    EstimateAnswer,
    InstructionsAnswer,
    MoveRequest,
    SessionCreate,
    SurveyAnswer,
    ViewReport,
)
from app.services.participant.tokens import derive_token
from app.services.study.stimuli import get_bundle
from app.services.study.study_config import StudyConfig
from app.vocabulary import ADAPTIVE

# Arrivals: a new session (or the resumed one of a returning worker).
arrivals = APIRouter(prefix="/api", tags=["participant"])
# The routes of a participant's session: each gets its participant from ParticipantRoute.
# (Two routers side by side, not one inside the other: every level of nesting is matched
# again on every request.)
router = APIRouter(prefix="/api", tags=["participant"], route_class=ParticipantRoute)


def _now() -> datetime:
    return datetime.now(UTC)


def _step(participant: HasStep) -> dict[str, Any]:
    return current_step(participant).to_dict()


@arrivals.post("/sessions", status_code=201, dependencies=[SessionRateLimit])
async def create_session(
    body: SessionCreate,
    request: Request,
    response: Response,
    settings: SettingsDep,
    config: StudyConfigDep,
) -> dict[str, Any]:
    if not mode_allowed(
        body.mode,
        turk_submit_to=body.turk_submit_to,
        debug_link=body.debug_link,
        secret_key=settings.secret_key,
        production=settings.is_production,
    ):
        raise ModeNotAllowed()
    condition = _preview_condition(body, settings.secret_key, config) or body.condition
    arrival = Arrival(
        worker_id=body.worker_id,
        assignment_id=body.assignment_id,
        hit_id=body.hit_id,
        source=body.source,
        mode=body.mode,
        user_agent=request.headers.get("user-agent", ""),
        turk_submit_to=body.turk_submit_to,
        condition=condition,
    )
    # A Core connection, as the session's own requests have (see app.participant_deps).
    with request.app.state.participant_engine.connect() as db:
        participant, created = arrive(
            db,
            arrival,
            now=_now(),
            active_cutoff=timedelta(minutes=settings.active_cutoff_minutes),
            abandon_after=timedelta(minutes=settings.abandon_after_minutes),
            secret_key=settings.secret_key,
            study_config_hash=config.hash,
            reservation=timedelta(minutes=settings.reservation_minutes),
            conditions=config.conditions,
            probes=config.probes,
            traversal_draws=config.traversal_draws,
        )
    token = derive_token(settings.secret_key, participant.public_id)
    if not created:
        response.status_code = 200
    secure = request.url.scheme == "https"
    response.set_cookie(
        SESSION_COOKIE,
        token,
        httponly=True,
        secure=secure,
        samesite="none" if secure else "lax",
        path="/",
        max_age=7 * 24 * 3600,
    )
    return {
        "token": token,
        "participant_id": participant.public_id,
        "condition": participant.condition,
        "robot_order": participant.robot_order,
        "step": _step(participant),
    }


def _preview_condition(body: SessionCreate, secret_key: str, config: StudyConfig) -> str | None:
    """The condition a preview link gives its debug participant (None: not a preview
    link); 422 when the body asks for another or the study no longer runs it."""
    if body.mode != "debug":
        return None
    condition = debug_token_condition(secret_key, body.debug_link)
    if condition is None:
        return None
    if body.condition is not None and body.condition != condition:
        raise InvalidAnswer(
            ("body", "condition"), f"the preview link is for condition {condition!r}"
        )
    if condition not in config.conditions:
        raise InvalidAnswer(
            ("body", "debug_link"),
            f"the preview link's condition {condition!r} is not one of this study's "
            f"conditions {list(config.conditions)}",
        )
    return condition


@router.get("/session")
async def get_session(request: Request) -> dict[str, Any]:
    call = current(request)
    participant = call.participant
    step = current_step(participant)
    return {
        "participant_id": participant.public_id,
        "condition": participant.condition,
        "robot_order": participant.robot_order,
        "status": participant.status,
        "step": step.to_dict(),
        "completion_code": participant.completion_code if step.kind == "done" else None,
    }


@router.get("/instructions")
async def get_instructions(request: Request) -> dict[str, Any]:
    call = current(request)
    return {"questions": call.study_config.questions, "screened_out": _screen_out(call)}


def _screen_out(call: ParticipantRequest) -> dict[str, Any] | None:
    """The screen-out of a participant who failed the comprehension check as often as it
    is offered (``{"code", "url"}``), else None."""
    if not answers.screened_out(call.db, call.participant):
        return None
    return answers.screen_out(call.participant, call.study_config)


@router.post("/instructions")
async def post_instructions(body: InstructionsAnswer, request: Request) -> dict[str, Any]:
    call = current(request)
    passed, wrong = answers.submit_instructions(
        call.db, call.participant, call.study_config, body.answers, _now()
    )
    return {
        "passed": passed,
        "wrong": wrong,
        "step": _step(call.participant),
        "screened_out": None if passed else _screen_out(call),
    }


# Answered from JSON serialised once per robot (most of a participant's download); the
# schema says what the body holds.
_OBJECT: dict[int | str, dict[str, Any]] = {
    200: {"content": {"application/json": {"schema": {"type": "object"}}}}
}


@router.get("/robots/{robot}/demonstrations", response_model=None, responses=_OBJECT)
async def get_demonstrations(robot: str, request: Request) -> Response:
    call = current(request)
    participant = call.participant
    answers.require_unlocked(participant, robot)
    if participant.probe_steps:
        demos_json = json.dumps(
            await _probed_demos(call, _planning(request)), separators=(",", ":")
        ).encode()
    else:
        demos_json = call.robot.public_demos_json(participant.condition, participant.draw(robot))
    viewed = answers.viewed_demos(call.db, participant, robot)
    body = b"".join(
        (
            b'{"robot":',
            call.robot.geometry_json,
            b',"demos":',
            demos_json,
            b',"viewed":',
            json.dumps(viewed).encode(),
            b"}",
        )
    )
    return Response(body, media_type="application/json")


def _planning(request: Request) -> adaptive.Planning:
    planning: adaptive.Planning = request.app.state.runtime.planning
    return planning


async def _probed_demos(
    call: ParticipantRequest, planning: adaptive.Planning
) -> list[dict[str, Any]]:
    """With probes, the demonstrations reached so far; for the adaptive condition each
    one resolved first (planned, or fallen back: never missing)."""
    participant, robot = call.participant, call.robot
    n = answers.revealed_demos(participant, robot.name, len(robot.stimuli.demos("belief")))
    if participant.condition != ADAPTIVE:
        return robot.public_demos(participant.condition, participant.draw(robot.name))[:n]
    bundle = get_bundle(call.db, participant.stimulus_set_id)
    call.release()  # no connection held while a plan is awaited
    await adaptive.ensure(
        planning, call.engine.connect, participant, robot, n, call.settings, bundle
    )
    return [d.public(i) for i, d in enumerate(adaptive.demos(call.db, participant, robot)[:n])]


@router.post("/robots/{robot}/views", status_code=204)
async def post_view(robot: str, body: ViewReport, request: Request) -> Response:
    call = current(request)
    demos = None
    if call.participant.condition == ADAPTIVE:
        demos = adaptive.demos(call.db, call.participant, call.robot)
    answers.record_view(
        call.db,
        call.participant,
        call.robot,
        body.demo_index,
        body.duration_ms,
        _now(),
        clock=call.settings.view_clock,
        demos=demos,
    )
    return Response(status_code=204)


@router.post("/robots/{robot}/probe")
async def post_probe(robot: str, body: EstimateAnswer, request: Request) -> dict[str, Any]:
    """A probe: where the hand can reach now (section 9). For the adaptive condition the
    next demonstration is planned before the answer returns (or falls back)."""
    call = current(request)
    participant = call.participant
    planning = _planning(request)
    t, new = await planning.off_loop(
        answers.submit_probe, call.db, participant, call.robot, body.selected, _now()
    )
    if participant.condition == ADAPTIVE:
        bundle = get_bundle(call.db, participant.stimulus_set_id)
        call.release()  # no connection held while a plan is awaited
        await adaptive.ensure(
            planning,
            call.engine.connect,
            participant,
            call.robot,
            t + 1,
            call.settings,
            bundle,
            mine=t if new else None,
        )
    return {"step": _step(participant)}


@router.get("/robots/{robot}/queries", response_model=None, responses=_OBJECT)
async def get_queries(robot: str, request: Request) -> Response:
    call = current(request)
    answers.require_unlocked(call.participant, robot)
    body = b'{"points":' + call.robot.queries_json + b"}"
    return Response(body, media_type="application/json")


@router.post("/robots/{robot}/estimate")
async def post_estimate(robot: str, body: EstimateAnswer, request: Request) -> dict[str, Any]:
    call = current(request)
    answers.submit_estimate(call.db, call.participant, call.robot, body.selected, _now())
    return {"step": _step(call.participant)}


@router.get("/robots/{robot}/game")
async def get_game(robot: str, request: Request) -> dict[str, Any]:
    call = current(request)
    answers.require_unlocked(call.participant, robot)
    return answers.game_state(call.db, call.participant, call.robot).to_dict()


@router.post("/robots/{robot}/game/moves")
async def post_move(robot: str, body: MoveRequest, request: Request) -> dict[str, Any]:
    call = current(request)
    answer = answers.play_move(call.db, call.participant, call.robot, body.object_id, _now())
    return {**answer, "step": _step(call.participant)}


@router.post("/robots/{robot}/survey")
async def post_survey(robot: str, body: SurveyAnswer, request: Request) -> dict[str, Any]:
    call = current(request)
    ratings = body.ratings.model_dump()
    answers.submit_survey(call.db, call.participant, call.robot, ratings, _now())
    return {"step": _step(call.participant)}


@router.post("/demographics")
async def post_demographics(body: DemographicsAnswer, request: Request) -> dict[str, Any]:
    call = current(request)
    answers.submit_demographics(
        call.db,
        call.participant,
        call.study_config,
        body.age,
        body.gender,
        body.feedback,
        _now(),
    )
    return {"step": _step(call.participant)}


@router.post("/events", status_code=204)
async def post_event(body: ClientEvent, request: Request) -> Response:
    """What the page observed (tab hidden or shown, window resized, an error shown)."""
    call = current(request)
    answers.record_client_event(call.db, call.participant, body.kind, body.data, _now())
    return Response(status_code=204)


@router.post("/complete")
async def post_complete(request: Request) -> dict[str, Any]:
    call = current(request)
    completion = answers.completion(call.participant, call.study_config)
    return {**completion, "step": _step(call.participant)}


def install_error_handlers(app: FastAPI) -> None:
    """Map the services' refusals onto the error shapes of docs/protocol.md, section 3."""

    @app.exception_handler(RequestValidationError)
    async def _validation(_request: Request, exc: RequestValidationError) -> Response:
        # FastAPI's own shape, but ASCII-escaped: an input holding a lone surrogate
        # (valid JSON, not valid UTF-8) would otherwise fail to encode and answer 500.
        body = json.dumps({"detail": jsonable_encoder(exc.errors())}, ensure_ascii=True)
        return Response(body, status_code=422, media_type="application/json")

    @app.exception_handler(StepConflict)
    async def _step_conflict(_request: Request, exc: StepConflict) -> JSONResponse:
        detail: dict[str, Any] = {"message": exc.message, "expected": exc.expected.to_dict()}
        if isinstance(exc, TooSoon):
            detail["retry_after_ms"] = exc.retry_after_ms
        return JSONResponse({"detail": detail}, 409)

    @app.exception_handler(TooManyAnswers)
    async def _too_many(_request: Request, exc: TooManyAnswers) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, 429)

    @app.exception_handler(ModeNotAllowed)
    async def _mode(_request: Request, _exc: ModeNotAllowed) -> JSONResponse:
        return JSONResponse({"detail": "mode_not_allowed"}, 403)

    @app.exception_handler(AnswerConflict)
    async def _answer_conflict(_request: Request, exc: AnswerConflict) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, 409)

    @app.exception_handler(RepeatWorker)
    async def _repeat_worker(_request: Request, exc: RepeatWorker) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, 409)

    @app.exception_handler(InvalidAnswer)
    async def _invalid(_request: Request, exc: InvalidAnswer) -> JSONResponse:
        error = {"loc": list(exc.loc), "msg": exc.message, "type": "value_error"}
        return JSONResponse({"detail": [error]}, 422)

    @app.exception_handler(RecruitmentClosed)
    async def _closed(_request: Request, _exc: RecruitmentClosed) -> JSONResponse:
        return JSONResponse({"detail": "recruitment_closed"}, 403)

    @app.exception_handler(StudyNotReady)
    async def _not_ready(_request: Request, _exc: StudyNotReady) -> JSONResponse:
        return JSONResponse({"detail": "The study is not ready yet; please try again later."}, 503)
