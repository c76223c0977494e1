from __future__ import annotations

from typing import Any
from urllib.parse import urlsplit

from fastapi import APIRouter, Request
from fastapi.responses import HTMLResponse, RedirectResponse

from app.config import Settings
from app.deps import SettingsDep
from app.participant_deps import StudyConfigDep
from app.services.participant.debug_links import debug_token_condition, debug_token_expiry
from app.services.participant.schemas import PREVIEW_ASSIGNMENT
from app.templating import templates
from app.vocabulary import (
    BOARD_STEP_KINDS,
    LIKERT_ITEMS,
    LIKERT_STATEMENTS,
    STEP_KINDS,
    STEP_LABELS,
)
from planner.game import OBJECT_REWARD, ROUND_PENALTY

router = APIRouter(include_in_schema=False)


@router.get("/")
async def root() -> RedirectResponse:
    return RedirectResponse("/study")


def _entry(request: Request, settings: Settings) -> dict[str, Any]:
    """The recruiter's parameters: who the participant is and in which mode they run.

    The mode is only what the page will ask for; the API decides what it grants
    (``assignment.mode_allowed``)."""
    q = request.query_params
    turk_submit_to = q.get("turkSubmitTo", "")
    debug = q.get("debug", "")
    debug_link = debug if debug_token_expiry(settings.secret_key, debug) is not None else ""
    if q.get("PROLIFIC_PID"):
        source, worker, assignment, hit = (
            "prolific",
            q.get("PROLIFIC_PID", ""),
            q.get("SESSION_ID", ""),
            q.get("STUDY_ID", ""),
        )
    elif q.get("workerId") or q.get("assignmentId"):
        source, worker, assignment, hit = (
            "mturk",
            q.get("workerId", ""),
            q.get("assignmentId", ""),
            q.get("hitId", ""),
        )
    else:
        source, worker, assignment, hit = "direct", "", "", ""
    if debug_link or (debug == "1" and not settings.is_production):
        mode = "debug"
    elif source == "mturk" and urlsplit(turk_submit_to).hostname == "workersandbox.mturk.com":
        mode = "sandbox"
    else:
        mode = "live"
    return {
        "source": source,
        "worker_id": worker[:200],
        "assignment_id": assignment[:200],
        "hit_id": hit[:200],
        "turk_submit_to": turk_submit_to[:500] if source == "mturk" else "",
        "mode": mode,
        "debug_link": debug_link,
        # A preview link's condition (shown on the page; the API takes it from the link).
        "condition": debug_token_condition(settings.secret_key, debug_link) or "",
        "preview": assignment == PREVIEW_ASSIGNMENT,
    }


# What the page shows that the server owns: the Likert statements, the game's reward rule
# (planner/game.py) and the step kinds with their labels and layout, written once there
# and handed to the page's scripts.
PAGE_FACTS = {
    "likert": [[item, LIKERT_STATEMENTS[item]] for item in LIKERT_ITEMS],
    "game": {"object_reward": OBJECT_REWARD, "round_penalty": ROUND_PENALTY},
    "steps": {
        kind: {"label": STEP_LABELS[kind], "board": kind in BOARD_STEP_KINDS} for kind in STEP_KINDS
    },
}


@router.get("/study", response_class=HTMLResponse)
async def study(request: Request, settings: SettingsDep, config: StudyConfigDep) -> HTMLResponse:
    """The participant's page. A HIT preview shows the description only and stores nothing;
    everything else happens in the page's scripts, through the participant API.

    On the event loop like the participant API (a template render, no I/O): in the
    thread pool, a page asked for while the loop is busy waits for the GIL."""
    entry = _entry(request, settings)
    return templates.TemplateResponse(
        request,
        "study.html",
        {
            "title": config.data["title"],
            "config": config.data,
            "min_window": config.min_window,
            "entry": entry,
            "facts": PAGE_FACTS,
        },
    )


@router.get("/favicon.ico")
async def favicon() -> RedirectResponse:
    return RedirectResponse("/static/favicon.svg", status_code=301)
