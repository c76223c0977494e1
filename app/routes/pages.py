from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Request
from fastapi.responses import HTMLResponse, RedirectResponse

from app.deps import SettingsDep
from app.participant_deps import StudyConfigDep
from app.participant_schemas import PREVIEW_ASSIGNMENT
from app.templating import templates

router = APIRouter(include_in_schema=False)


@router.get("/")
async def root() -> RedirectResponse:
    return RedirectResponse("/study")


def _entry(request: Request, debug_allowed: bool) -> dict[str, Any]:
    """The recruiter's parameters: who the participant is and in which mode they run."""
    q = request.query_params
    turk_submit_to = q.get("turkSubmitTo", "")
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
    if debug_allowed and q.get("debug") == "1":
        mode = "debug"
    elif "sandbox" in turk_submit_to:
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
        "preview": assignment == PREVIEW_ASSIGNMENT,
    }


@router.get("/study", response_class=HTMLResponse)
async def study(request: Request, settings: SettingsDep, config: StudyConfigDep) -> HTMLResponse:
    """The participant's page. A HIT preview shows the description only and stores nothing;
    everything else happens in the page's scripts, through the participant API.

    On the event loop like the participant API (a template render, no I/O): in the
    thread pool, a page asked for while the loop is busy waits for the GIL."""
    entry = _entry(request, debug_allowed=not settings.is_production)
    return templates.TemplateResponse(
        request,
        "study.html",
        {
            "title": config.data["title"],
            "config": config.data,
            "min_window": config.min_window,
            "entry": entry,
        },
    )


@router.get("/favicon.ico")
async def favicon() -> RedirectResponse:
    return RedirectResponse("/static/favicon.svg", status_code=301)
