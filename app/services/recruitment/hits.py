"""HITs on MTurk: create one for the study, list, extend and expire them.

``python -m app hits ...`` and the dashboard's HITs page both come here, with an
:class:`~app.services.recruitment.platforms.MTurk` client of the endpoint wanted (live or sandbox).
A HIT is an ExternalQuestion to the study's ``/study`` page, with the usual
qualifications (approval rate, locale) and, to keep out every worker who took part in an
earlier study of this server, a qualification of our own that each of them is given and
the HIT requires ``DoesNotExist``.

Nothing is created twice: a HIT is stored (``mturk_hit``, status ``pending``) before
CreateHIT is sent with the row's UniqueRequestToken. botocore's own retries send the same
token; a create that got no answer at all stays pending, and the next create with the same
parameters within MTurk's 24 hours sends that token again. MTurk refuses a used token
with an error that names the HIT it made, which is then recorded as created.

What a HIT costs (MTurk's pricing): the reward times the assignments, plus MTurk's fee on
each assignment's reward, 20 %, or 40 % for a HIT of 10 or more assignments, at least
$0.01 an assignment, rounded half up to the cent. Bonuses pay the 20 % fee again, later.
"""

from __future__ import annotations

import concurrent.futures
import re
import uuid
from dataclasses import dataclass, field
from datetime import UTC, datetime, timedelta
from decimal import ROUND_HALF_UP, Decimal
from typing import Any
from xml.sax.saxutils import escape

from sqlalchemy import select
from sqlalchemy.orm import Session

from app.config import Settings
from app.models import MTurkHit, MTurkQualification, Participant
from app.services.recruitment.platforms import MTurk, Platforms

# MTurk's limits and fees.
MIN_REWARD = Decimal("0.01")
MAX_REWARD = Decimal("1000.00")
MAX_LIFETIME_HOURS = 365 * 24  # LifetimeInSeconds is at most a year
MAX_DURATION_MINUTES = 365 * 24 * 60
MAX_AUTO_APPROVAL_HOURS = 30 * 24
FEE_RATE = Decimal("0.20")
LARGE_BATCH_FEE_RATE = Decimal("0.40")
LARGE_BATCH = 10
MIN_FEE = Decimal("0.01")
CENT = Decimal("0.01")
# A UniqueRequestToken is remembered by MTurk this long.
TOKEN_LIFETIME = timedelta(hours=24)
# MTurk's system qualification types.
APPROVAL_RATE_QUALIFICATION = "000000000000000000L0"
LOCALE_QUALIFICATION = "00000000000000000071"
EXTERNAL_QUESTION_SCHEMA = (
    "http://mechanicalturk.amazonaws.com/AWSMechanicalTurkDataSchemas/2006-07-14/"
    "ExternalQuestion.xsd"
)
# The frame MTurk shows the study in (docs/deploy.md: 700 pixels or more).
FRAME_HEIGHT = 800
DEFAULT_TITLE = "Watch a robot arm and guess where it can reach"
DEFAULT_DESCRIPTION = (
    "A study of how people judge a robot's reach: watch short demonstrations, mark where "
    "the arm can reach, and play a short game with it. Needs a desktop or laptop."
)
DEFAULT_KEYWORDS = "research, study, robot, survey"
LIST_PAGE = 100


class HitError(Exception):
    """A HIT operation that did not happen (or may not have). ``kind``: ``config`` (this
    server cannot make the call: no credentials, no URL), ``refused`` (MTurk said no),
    ``unknown`` (no answer: it may have happened)."""

    def __init__(self, message: str, kind: str = "refused") -> None:
        super().__init__(message)
        self.kind = kind


@dataclass(frozen=True)
class HitSpec:
    """What a researcher asks for (checked by ``app.services.recruitment.schemas.HitCreateIn``)."""

    sandbox: bool
    reward: Decimal
    assignments: int
    lifetime_hours: float
    exclude_previous: bool = False
    url: str | None = None
    title: str = DEFAULT_TITLE
    description: str = DEFAULT_DESCRIPTION
    keywords: str = DEFAULT_KEYWORDS
    duration_minutes: int = 60
    auto_approve_hours: float = 72.0
    min_approval_rate: int = 95
    locales: tuple[str, ...] = ("US",)


@dataclass(frozen=True)
class Cost:
    reward: Decimal  # per assignment
    assignments: int
    fee_rate: Decimal
    fee_per_assignment: Decimal
    rewards: Decimal  # reward x assignments
    fees: Decimal
    total: Decimal

    def as_dict(self) -> dict[str, Any]:
        return {
            "reward": str(self.reward),
            "assignments": self.assignments,
            "fee_rate": str(self.fee_rate),
            "fee_per_assignment": str(self.fee_per_assignment),
            "rewards": str(self.rewards),
            "fees": str(self.fees),
            "total": str(self.total),
        }


def fee_rule() -> str:
    """MTurk's fee in words, for the page and the command's help."""
    return (
        f"{FEE_RATE * 100:.0f} %, {LARGE_BATCH_FEE_RATE * 100:.0f} % for {LARGE_BATCH} or more "
        f"assignments, at least {MIN_FEE} USD an assignment"
    )


def cost(reward: Decimal, assignments: int) -> Cost:
    """What MTurk charges for the assignments' rewards (see the module's docstring)."""
    rate = LARGE_BATCH_FEE_RATE if assignments >= LARGE_BATCH else FEE_RATE
    fee = max(MIN_FEE, (reward * rate).quantize(CENT, rounding=ROUND_HALF_UP))
    rewards = reward * assignments
    fees = fee * assignments
    return Cost(reward, assignments, rate, fee, rewards, fees, rewards + fees)


def external_question(url: str) -> str:
    return (
        f'<ExternalQuestion xmlns="{EXTERNAL_QUESTION_SCHEMA}">'
        f"<ExternalURL>{escape(url)}</ExternalURL>"
        f"<FrameHeight>{FRAME_HEIGHT}</FrameHeight>"
        "</ExternalQuestion>"
    )


def study_url(spec: HitSpec, settings: Settings) -> str:
    """The ExternalQuestion's URL: the one given, or the server's ``CALIB_PUBLIC_URL``'s
    ``/study``. MTurk frames only HTTPS pages."""
    url = spec.url or settings.study_url
    if not url:
        raise HitError(
            "the study's URL is not known: set CALIB_PUBLIC_URL to the server's public "
            "address (https://study.example.org) or give the URL (--url)",
            kind="config",
        )
    if not url.startswith("https://"):
        raise HitError(f"MTurk frames HTTPS pages only, and {url} is not one", kind="config")
    return url


def qualification_requirements(spec: HitSpec, exclusion: str | None) -> list[dict[str, Any]]:
    guarded = "DiscoverPreviewAndAccept"
    requirements: list[dict[str, Any]] = []
    if spec.min_approval_rate > 0:
        requirements.append(
            {
                "QualificationTypeId": APPROVAL_RATE_QUALIFICATION,
                "Comparator": "GreaterThanOrEqualTo",
                "IntegerValues": [spec.min_approval_rate],
                "ActionsGuarded": guarded,
            }
        )
    if spec.locales:
        requirements.append(
            {
                "QualificationTypeId": LOCALE_QUALIFICATION,
                "Comparator": "In",
                "LocaleValues": [{"Country": c} for c in spec.locales],
                "ActionsGuarded": guarded,
            }
        )
    if exclusion is not None:
        requirements.append(
            {
                "QualificationTypeId": exclusion,
                "Comparator": "DoesNotExist",
                "ActionsGuarded": guarded,
            }
        )
    return requirements


def create_request(spec: HitSpec, url: str, exclusion: str | None) -> dict[str, Any]:
    """CreateHIT's parameters, without the UniqueRequestToken."""
    return {
        "MaxAssignments": spec.assignments,
        "AutoApprovalDelayInSeconds": round(spec.auto_approve_hours * 3600),
        "LifetimeInSeconds": round(spec.lifetime_hours * 3600),
        "AssignmentDurationInSeconds": spec.duration_minutes * 60,
        "Reward": str(spec.reward.quantize(CENT)),
        "Title": spec.title,
        "Keywords": spec.keywords,
        "Description": spec.description,
        "Question": external_question(url),
        "QualificationRequirements": qualification_requirements(spec, exclusion),
    }


# -- the workers of earlier studies ----------------------------------------------------------


def previous_workers(session: Session, sandbox: bool) -> list[str]:
    """Every MTurk worker id among this server's participants of that endpoint's mode."""
    mode = "sandbox" if sandbox else "live"
    return list(
        session.scalars(
            select(Participant.worker_id)
            .where(Participant.source == "mturk", Participant.mode == mode)
            .distinct()
            .order_by(Participant.worker_id)
        )
    )


def exclusion_qualification(session: Session, mturk: MTurk) -> str:
    """The id of the qualification that marks earlier participants, created on the first
    call for this endpoint and stored."""
    stored = session.scalars(
        select(MTurkQualification).where(MTurkQualification.sandbox == mturk.sandbox)
    ).first()
    if stored is not None:
        return stored.qualification_type_id
    # MTurk wants the name unique in the requester's account (two servers may share one).
    name = f"calib: took part in an earlier study ({uuid.uuid4().hex[:8]})"
    outcome, _code = mturk.call(
        "create_qualification_type",
        {
            "Name": name,
            "Description": "Given to every worker who took part in an earlier study of this "
            "research server, so that they are not asked to take part again.",
            "Keywords": "calib, earlier participant",
            "QualificationTypeStatus": "Active",
        },
    )
    if outcome.status != "sent" or outcome.response is None:
        raise HitError(
            f"the exclusion qualification could not be created ({outcome.error}); "
            "no HIT was created",
            kind=outcome.status if outcome.status == "unknown" else "refused",
        )
    type_id = str(outcome.response["QualificationType"]["QualificationTypeId"])
    session.add(MTurkQualification(sandbox=mturk.sandbox, qualification_type_id=type_id, name=name))
    session.commit()
    return type_id


# AssociateQualificationWithWorker calls under way at once: one call per earlier worker,
# so a server with a thousand of them would otherwise make a HIT's create wait minutes.
# Few enough to stay within MTurk's request rate (botocore retries a throttled call).
ASSOCIATE_AT_ONCE = 8


def exclude_previous_workers(session: Session, mturk: MTurk, type_id: str) -> int:
    """Give every earlier participant the qualification (again: MTurk keeps one value per
    worker, so repeating it is harmless), :data:`ASSOCIATE_AT_ONCE` calls at a time.
    Returns how many; any refusal stops the create."""
    workers = previous_workers(session, mturk.sandbox)

    def associate(worker: str) -> str | None:
        outcome, _code = mturk.call(
            "associate_qualification_with_worker",
            {
                "QualificationTypeId": type_id,
                "WorkerId": worker,
                "IntegerValue": 1,
                "SendNotification": False,
            },
        )
        return None if outcome.status == "sent" else f"{worker}: {outcome.error}"

    with concurrent.futures.ThreadPoolExecutor(
        max_workers=ASSOCIATE_AT_ONCE, thread_name_prefix="mturk-qualify"
    ) as calls:
        failed = [error for error in calls.map(associate, workers) if error]
    if failed:
        raise HitError(
            f"{len(failed)} of {len(workers)} earlier workers could not be given the exclusion "
            f"qualification ({'; '.join(failed[:3])}); no HIT was created"
        )
    return len(workers)


# -- create ----------------------------------------------------------------------------------


@dataclass
class Created:
    record: MTurkHit
    hit: dict[str, Any]
    # How the HIT was made: "" (this request), or why an earlier attempt's HIT is it.
    note: str = ""
    cost: Cost | None = field(default=None)


def _token_used(message: str, token: str) -> bool:
    """Whether MTurk's refusal is that of a used UniqueRequestToken (HitAlreadyExists)."""
    return token in message or "alreadyexists" in message.lower().replace(" ", "")


def _hit_id_in(message: str, token: str) -> str | None:
    """The HIT id MTurk's refusal of a used token names (MTurk's ids: 30 capitals and
    digits)."""
    ids = [m for m in re.findall(r"\b[A-Z0-9]{20,64}\b", message) if m != token]
    return ids[-1] if ids else None


def _pending_with(session: Session, sandbox: bool, request: dict[str, Any]) -> MTurkHit | None:
    """A create of these very parameters that got no answer, recent enough that MTurk still
    knows its token."""
    since = datetime.now(UTC) - TOKEN_LIFETIME
    rows = session.scalars(
        select(MTurkHit).where(
            MTurkHit.status == "pending", MTurkHit.sandbox == sandbox, MTurkHit.created_at > since
        )
    )
    return next((r for r in rows if r.request == request), None)


def _record_hit(record: MTurkHit, hit: dict[str, Any]) -> None:
    record.status = "created"
    record.hit_id = str(hit["HITId"])
    record.hit_type_id = hit.get("HITTypeId")
    record.max_assignments = int(hit.get("MaxAssignments", record.max_assignments))
    record.error = None
    if hit.get("Expiration"):
        record.expires_at = datetime.fromisoformat(str(hit["Expiration"]))


def create(session: Session, mturk: MTurk, spec: HitSpec, url: str) -> Created:
    """Create the HIT (see the module's docstring). Raises :class:`HitError`."""
    exclusion = None
    excluded = 0
    if spec.exclude_previous:
        exclusion = exclusion_qualification(session, mturk)
        excluded = exclude_previous_workers(session, mturk, exclusion)
    request = create_request(spec, url, exclusion)
    record = _pending_with(session, mturk.sandbox, request)
    if record is None:
        record = MTurkHit(
            sandbox=mturk.sandbox,
            status="pending",
            title=spec.title,
            url=url,
            reward=request["Reward"],
            max_assignments=spec.assignments,
            exclude_previous=spec.exclude_previous,
            request=request,
            unique_token=uuid.uuid4().hex,
        )
        session.add(record)
    record.excluded_workers = excluded
    session.commit()

    outcome, code = mturk.call("create_hit", {**request, "UniqueRequestToken": record.unique_token})
    note = ""
    if outcome.status == "sent" and outcome.response is not None:
        hit = outcome.response["HIT"]
    elif code == "RequestError" and _token_used(outcome.error or "", record.unique_token):
        made = _hit_id_in(outcome.error or "", record.unique_token)
        if made is None:
            record.error = outcome.error
            session.commit()
            raise HitError(
                f"MTurk says a HIT already exists for this request ({outcome.error}): an "
                "earlier attempt made it, and it is not created twice; python -m app hits "
                "list shows it"
            )
        found, _code = mturk.call("get_hit", {"HITId": made})
        hit = (found.response or {}).get("HIT") or {"HITId": made}
        note = (
            f"MTurk had already created HIT {made} for this request (an earlier attempt "
            f"whose answer was lost; its UniqueRequestToken was used): it is not created twice"
        )
    else:
        record.error = outcome.error
        if outcome.status == "failed":
            record.status = "failed"
            session.commit()
            raise HitError(f"MTurk refused the HIT: {outcome.error}")
        session.commit()
        raise HitError(
            f"no answer from MTurk ({outcome.error}): the HIT may exist. Creating it again "
            "with the same options within 24 hours sends the same UniqueRequestToken, so "
            "MTurk cannot make it twice",
            kind="unknown",
        )
    _record_hit(record, hit)
    session.commit()
    return Created(record, hit, note, cost(spec.reward, spec.assignments))


# -- list, extend, expire --------------------------------------------------------------------


def hit_view(hit: dict[str, Any], sandbox: bool, recorded: bool) -> dict[str, Any]:
    """A HIT as ListHITs or GetHIT describe it, in the form the CLI and the API show."""
    return {
        "hit_id": str(hit["HITId"]),
        "title": str(hit.get("Title", "")),
        "status": str(hit.get("HITStatus", "")),
        "reward": hit.get("Reward"),
        "max_assignments": hit.get("MaxAssignments"),
        "available": hit.get("NumberOfAssignmentsAvailable"),
        "pending": hit.get("NumberOfAssignmentsPending"),
        "completed": hit.get("NumberOfAssignmentsCompleted"),
        "expiration": hit.get("Expiration"),
        "created_at": hit.get("CreationTime"),
        "sandbox": sandbox,
        "recorded": recorded,
        "error": None,
    }


def record_view(record: MTurkHit) -> dict[str, Any]:
    """A stored HIT that MTurk did not list (pending, failed, or gone from MTurk)."""
    return {
        "hit_id": record.hit_id or "",
        "title": record.title,
        "status": record.status if record.status != "created" else "not listed by MTurk",
        "reward": record.reward,
        "max_assignments": record.max_assignments,
        "available": None,
        "pending": None,
        "completed": None,
        "expiration": record.expires_at.isoformat() if record.expires_at else None,
        "created_at": record.created_at.isoformat(),
        "sandbox": record.sandbox,
        "recorded": True,
        "error": record.error,
    }


def list_hits(session: Session, mturk: MTurk | None, sandbox: bool) -> dict[str, Any]:
    """The HITs of an endpoint: every one MTurk lists (newest first) and then those this
    server stored that MTurk does not list. Without a client, the stored ones only."""
    records = list(
        session.scalars(
            select(MTurkHit).where(MTurkHit.sandbox == sandbox).order_by(MTurkHit.id.desc())
        )
    )
    recorded = {r.hit_id for r in records if r.hit_id}
    hits: list[dict[str, Any]] = []
    error = None
    if mturk is not None:
        params: dict[str, Any] = {"MaxResults": LIST_PAGE}
        while True:
            outcome, _code = mturk.call("list_hits", params)
            if outcome.status != "sent" or outcome.response is None:
                error = f"MTurk did not list the HITs: {outcome.error}"
                break
            hits += [hit_view(h, sandbox, h["HITId"] in recorded) for h in outcome.response["HITs"]]
            token = outcome.response.get("NextToken")
            if not token or not outcome.response["HITs"]:
                break
            params = {**params, "NextToken": token}
    listed = {h["hit_id"] for h in hits}
    hits += [record_view(r) for r in records if r.hit_id not in listed or not r.hit_id]
    return {"sandbox": sandbox, "credentials": mturk is not None, "error": error, "hits": hits}


def sandbox_of(session: Session, hit_id: str) -> bool | None:
    """The endpoint of a HIT this server created (None: not one of ours)."""
    return session.scalars(select(MTurkHit.sandbox).where(MTurkHit.hit_id == hit_id)).first()


def _get_hit(mturk: MTurk, hit_id: str) -> dict[str, Any]:
    outcome, _code = mturk.call("get_hit", {"HITId": hit_id})
    if outcome.status != "sent" or outcome.response is None:
        raise HitError(f"MTurk did not find HIT {hit_id}: {outcome.error}", kind=outcome.status)
    hit: dict[str, Any] = outcome.response["HIT"]
    return hit


def _refresh(session: Session, hit: dict[str, Any], sandbox: bool) -> dict[str, Any]:
    record = session.scalars(select(MTurkHit).where(MTurkHit.hit_id == hit["HITId"])).first()
    if record is not None:
        _record_hit(record, hit)
        session.commit()
    return hit_view(hit, sandbox, record is not None)


def extend(
    session: Session, mturk: MTurk, hit_id: str, add_assignments: int, extend_hours: float
) -> dict[str, Any]:
    """More assignments (CreateAdditionalAssignmentsForHIT, with a UniqueRequestToken) and/or
    a later expiration (UpdateExpirationForHIT: ``extend_hours`` after the current
    expiration, or after now for an expired HIT)."""
    hit = _get_hit(mturk, hit_id)
    if add_assignments:
        outcome, _code = mturk.call(
            "create_additional_assignments_for_hit",
            {
                "HITId": hit_id,
                "NumberOfAdditionalAssignments": add_assignments,
                "UniqueRequestToken": uuid.uuid4().hex,
            },
        )
        if outcome.status != "sent":
            raise HitError(f"MTurk did not add the assignments: {outcome.error}", outcome.status)
    if extend_hours:
        current = datetime.fromisoformat(str(hit["Expiration"]))
        expire_at = max(current, datetime.now(UTC)) + timedelta(hours=extend_hours)
        outcome, _code = mturk.call(
            "update_expiration_for_hit", {"HITId": hit_id, "ExpireAt": expire_at}
        )
        if outcome.status != "sent":
            what = "added the assignments but did not " if add_assignments else "did not "
            raise HitError(f"MTurk {what}extend the expiration: {outcome.error}", outcome.status)
    return _refresh(session, _get_hit(mturk, hit_id), mturk.sandbox)


def expire(session: Session, mturk: MTurk, hit_id: str) -> dict[str, Any]:
    """Expire now: UpdateExpirationForHIT with a moment in the past, as MTurk documents.
    Workers already at work keep their assignments."""
    outcome = mturk.expire_hit(hit_id)
    if outcome.status != "sent":
        raise HitError(f"MTurk did not expire HIT {hit_id}: {outcome.error}", outcome.status)
    return _refresh(session, _get_hit(mturk, hit_id), mturk.sandbox)


def client_for(platforms: Platforms, settings: Settings, sandbox: bool) -> MTurk | None:
    """The client of an endpoint: the app's own if it is of that endpoint, else one from the
    settings' credentials (None without credentials)."""
    if platforms.mturk is not None and platforms.mturk.sandbox == sandbox:
        return platforms.mturk
    return MTurk.from_settings(settings, sandbox)


def require(mturk: MTurk | None) -> MTurk:
    if mturk is None:
        raise HitError(
            "no MTurk credentials: set CALIB_MTURK_ACCESS_KEY_ID and CALIB_MTURK_SECRET_ACCESS_KEY",
            kind="config",
        )
    return mturk
