"""A stand-in for MTurk's requester API: a real HTTP server on the loopback, in a thread,
speaking the AWS JSON protocol that boto3's ``mturk`` client speaks (``POST /`` with an
``X-Amz-Target`` header), so that a client pointed at it (``AWS_ENDPOINT_URL_MTURK`` or
``endpoint_url``) drives it as it would drive MTurk. It keeps assignments and bonuses as
MTurk does (a used ``UniqueRequestToken`` is refused), HITs (CreateHIT, ListHITs, GetHIT,
UpdateExpirationForHIT, CreateAdditionalAssignmentsForHIT) and qualifications
(CreateQualificationType, AssociateQualificationWithWorker) with MTurk's rules and answers,
and records every request; it does not check request signatures."""

from __future__ import annotations

import re
import secrets
import string
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import boto3

from tests.support.stand_in import JSONHandler, StandIn

TARGET_PREFIX = "MTurkRequesterServiceV20170117."
# Keys for a boto3 client of the tests (never checked: the Stubber or a stand-in answers).
TEST_KEYS = {"aws_access_key_id": "AKIATESTTESTTESTTEST", "aws_secret_access_key": "test-secret"}


def mturk_client(endpoint_url: str | None = None) -> Any:
    """A boto3 ``mturk`` client with the test keys, of MTurk's live endpoint unless given
    another (a stand-in's)."""
    return boto3.client("mturk", region_name="us-east-1", endpoint_url=endpoint_url, **TEST_KEYS)


@dataclass
class Operation:
    name: str  # ApproveAssignment, SendBonus, ...
    body: dict[str, Any]
    at: float  # time.monotonic() when it arrived


class RequestError(Exception):
    """What MTurk answers 400 ``RequestError`` with."""


# MTurk's limits on CreateHIT (its API reference).
MAX_LIFETIME_S = 31_536_000  # a year
MIN_DURATION_S, MAX_DURATION_S = 30, 31_536_000
MAX_AUTO_APPROVAL_S = 2_592_000  # 30 days
# A HIT made with fewer assignments than this cannot be extended to this many or more.
LARGE_BATCH = 10


def mturk_id(prefix: str = "3") -> str:
    """An id shaped like MTurk's (30 upper-case letters and digits)."""
    alphabet = string.ascii_uppercase + string.digits
    return prefix + "".join(secrets.choice(alphabet) for _ in range(29))


@dataclass
class MTurkStandIn(StandIn):
    # assignment id -> Submitted | Approved | Rejected
    assignments: dict[str, str] = field(default_factory=dict)
    # every bonus paid: {WorkerId, BonusAmount, AssignmentId, Reason, GrantTime}
    bonuses: list[dict[str, Any]] = field(default_factory=list)
    operations: list[Operation] = field(default_factory=list)
    # Seconds each request waits before MTurk acts on it and answers (a slow platform).
    delay: float = 0.0
    # HIT id -> the HIT as GetHIT answers it (timestamps as epoch seconds)
    hits: dict[str, dict[str, Any]] = field(default_factory=dict)
    # qualification type id -> the type as CreateQualificationType answers it
    qualification_types: dict[str, dict[str, Any]] = field(default_factory=dict)
    # (qualification type id, worker id) -> the integer value given
    worker_qualifications: dict[tuple[str, str], int] = field(default_factory=dict)
    # Operations whose next answer (success or refusal) is lost, one per entry: the request
    # is acted on and the connection closed without an answer, as a network that loses the
    # answer does; the client sees no answer and, with botocore's retries, sends the same
    # request again.
    lose_answers: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        self._lock = threading.Lock()
        self._tokens: set[str] = set()
        # UniqueRequestToken of CreateHIT -> the HIT it made
        self._hit_tokens: dict[str, str] = {}

    def start(self) -> MTurkStandIn:
        stand_in = self

        class Handler(JSONHandler):
            content_type = "application/x-amz-json-1.1"

            def do_POST(self) -> None:  # noqa: N802 (the http.server name)
                body = self.read_json() or {}
                name = str(self.headers.get("X-Amz-Target", "")).removeprefix(TARGET_PREFIX)
                with stand_in._lock:
                    stand_in.operations.append(Operation(name, body, time.monotonic()))
                time.sleep(stand_in.delay)
                status = 200
                try:
                    with stand_in._lock:
                        answer = stand_in.operate(name, body)
                except RequestError as exc:
                    status, answer = 400, {"__type": "RequestError", "Message": str(exc)}
                with stand_in._lock:
                    lost = name in stand_in.lose_answers
                    if lost:
                        stand_in.lose_answers.remove(name)
                if lost:
                    self.close_connection = True
                    return
                self.answer(status, answer)

        self.serve(Handler)
        return self

    def operate(self, name: str, body: dict[str, Any]) -> dict[str, Any]:
        if name in ("ApproveAssignment", "RejectAssignment"):
            assignment = self._assignment(body)
            if self.assignments[assignment] != "Submitted":
                raise RequestError("This operation can be called with a status of: Submitted")
            wanted = "Approved" if name == "ApproveAssignment" else "Rejected"
            self.assignments[assignment] = wanted
            return {}
        if name == "GetAssignment":
            assignment = self._assignment(body)
            return {
                "Assignment": {
                    "AssignmentId": assignment,
                    "AssignmentStatus": self.assignments[assignment],
                }
            }
        if name == "SendBonus":
            self._assignment(body)
            token = body.get("UniqueRequestToken")
            if token in self._tokens:
                raise RequestError(f"The UniqueRequestToken {token} has already been used.")
            if token:
                self._tokens.add(token)
            keys = ("WorkerId", "BonusAmount", "AssignmentId", "Reason")
            self.bonuses.append({**{k: body[k] for k in keys}, "GrantTime": time.time()})
            return {}
        if name == "ListBonusPayments":
            paid = [b for b in self.bonuses if b["AssignmentId"] == body.get("AssignmentId")]
            return {"NumResults": len(paid), "BonusPayments": paid}
        if name == "UpdateExpirationForHIT":
            # A HIT of this stand-in's own expires (or lives longer); any other id is
            # accepted unchanged, as the payouts' tests expect.
            if body.get("HITId") in self.hits:
                self._update_expiration(self.hits[body["HITId"]], float(body["ExpireAt"]))
            return {}
        if name == "CreateHIT":
            return {"HIT": self._create_hit(body)}
        if name == "GetHIT":
            return {"HIT": self._hit(body)}
        if name == "ListHITs":
            return self._list_hits(body)
        if name == "CreateAdditionalAssignmentsForHIT":
            self._add_assignments(body)
            return {}
        if name == "CreateQualificationType":
            return {"QualificationType": self._create_qualification_type(body)}
        if name == "AssociateQualificationWithWorker":
            type_id = str(body.get("QualificationTypeId", ""))
            if type_id not in self.qualification_types:
                raise RequestError(f"QualificationType {type_id} does not exist.")
            worker = str(body.get("WorkerId", ""))
            if not re.fullmatch(r"[A-Za-z0-9_-]{1,64}", worker):
                raise RequestError(f"WorkerId {worker!r} is invalid.")
            self.worker_qualifications[(type_id, worker)] = int(body.get("IntegerValue", 1))
            return {}
        raise RequestError(f"{name} is not an operation of this stand-in")

    # -- HITs --------------------------------------------------------------------------------

    def _create_hit(self, body: dict[str, Any]) -> dict[str, Any]:
        token = body.get("UniqueRequestToken")
        if token and token in self._hit_tokens:
            # As MTurk documents it: an error whose message holds the HIT's id.
            raise RequestError(
                "AWS.MechanicalTurk.HitAlreadyExists: There is already a HIT with this "
                f"UniqueRequestToken ({token}). HITId: {self._hit_tokens[token]}"
            )
        for key in ("Title", "Description", "Reward", "LifetimeInSeconds"):
            if key not in body:
                raise RequestError(f"Value null at '{key}' failed to satisfy constraint.")
        reward = str(body["Reward"])
        if not re.fullmatch(r"\d+\.\d{2}", reward) or float(reward) < 0.01:
            raise RequestError(f"The value {reward} is invalid for Reward.")
        lifetime = int(body["LifetimeInSeconds"])
        if not 30 <= lifetime <= MAX_LIFETIME_S:
            raise RequestError(f"The value {lifetime} is invalid for LifetimeInSeconds.")
        duration = int(body.get("AssignmentDurationInSeconds", 0))
        if not MIN_DURATION_S <= duration <= MAX_DURATION_S:
            raise RequestError(f"The value {duration} is invalid for AssignmentDurationInSeconds.")
        if not 0 <= int(body.get("AutoApprovalDelayInSeconds", 0)) <= MAX_AUTO_APPROVAL_S:
            raise RequestError("The value is invalid for AutoApprovalDelayInSeconds.")
        assignments = int(body.get("MaxAssignments", 1))
        if assignments < 1:
            raise RequestError(f"The value {assignments} is invalid for MaxAssignments.")
        question = str(body.get("Question", ""))
        url = re.search(r"<ExternalURL>(.*?)</ExternalURL>", question, re.S)
        if "ExternalQuestion" not in question or url is None:
            raise RequestError("The Question is not valid XML of a known schema.")
        if not url.group(1).strip().startswith("https://"):
            raise RequestError("The ExternalURL must use the HTTPS protocol.")
        for requirement in body.get("QualificationRequirements", []):
            type_id = requirement.get("QualificationTypeId", "")
            if type_id.startswith("3") and type_id not in self.qualification_types:
                raise RequestError(f"QualificationType {type_id} does not exist.")
        now = time.time()
        hit_id = mturk_id()
        hit = {
            "HITId": hit_id,
            "HITTypeId": mturk_id(),
            "HITGroupId": mturk_id(),
            "CreationTime": now,
            "Title": body["Title"],
            "Description": body["Description"],
            "Question": question,
            "Keywords": body.get("Keywords", ""),
            "HITStatus": "Assignable",
            "MaxAssignments": assignments,
            "Reward": reward,
            "AutoApprovalDelayInSeconds": int(body.get("AutoApprovalDelayInSeconds", 0)),
            "Expiration": now + lifetime,
            "AssignmentDurationInSeconds": duration,
            "QualificationRequirements": body.get("QualificationRequirements", []),
            "HITReviewStatus": "NotReviewed",
            "NumberOfAssignmentsPending": 0,
            "NumberOfAssignmentsAvailable": assignments,
            "NumberOfAssignmentsCompleted": 0,
        }
        self.hits[hit_id] = hit
        if token:
            self._hit_tokens[token] = hit_id
        return hit

    def _hit(self, body: dict[str, Any]) -> dict[str, Any]:
        hit_id = str(body.get("HITId", ""))
        if hit_id not in self.hits:
            raise RequestError(f"Hit {hit_id} does not exist. (1600000000000)")
        return self.hits[hit_id]

    def _list_hits(self, body: dict[str, Any]) -> dict[str, Any]:
        """Newest first, ``MaxResults`` (at most 100) a page, ``NextToken`` the offset."""
        size = min(int(body.get("MaxResults", 10)), 100)
        start = int(body.get("NextToken") or 0)
        ordered = sorted(self.hits.values(), key=lambda h: -h["CreationTime"])
        page = ordered[start : start + size]
        answer: dict[str, Any] = {"NumResults": len(page), "HITs": page}
        if start + size < len(ordered):
            answer["NextToken"] = str(start + size)
        return answer

    def _update_expiration(self, hit: dict[str, Any], expire_at: float) -> None:
        now = time.time()
        if expire_at <= now:
            hit["Expiration"] = now
            if hit["HITStatus"] == "Assignable":
                hit["HITStatus"] = (
                    "Unassignable" if hit["NumberOfAssignmentsPending"] else "Reviewable"
                )
        else:
            hit["Expiration"] = expire_at
            if hit["HITStatus"] == "Reviewable" and hit["NumberOfAssignmentsAvailable"]:
                hit["HITStatus"] = "Assignable"

    def _add_assignments(self, body: dict[str, Any]) -> None:
        hit = self._hit(body)
        token = body.get("UniqueRequestToken")
        if token and token in self._tokens:
            raise RequestError(f"The UniqueRequestToken {token} has already been used.")
        extra = int(body.get("NumberOfAdditionalAssignments", 0))
        if extra < 1:
            raise RequestError(f"The value {extra} is invalid for NumberOfAdditionalAssignments.")
        total = hit["MaxAssignments"] + extra
        if hit["MaxAssignments"] < LARGE_BATCH <= total:
            raise RequestError(
                "HITs created with fewer than 10 assignments cannot be extended to have 10 "
                "or more assignments."
            )
        if token:
            self._tokens.add(token)
        hit["MaxAssignments"] = total
        hit["NumberOfAssignmentsAvailable"] += extra
        if hit["Expiration"] > time.time() and hit["HITStatus"] == "Reviewable":
            hit["HITStatus"] = "Assignable"

    def _create_qualification_type(self, body: dict[str, Any]) -> dict[str, Any]:
        name = str(body.get("Name", ""))
        if any(q["Name"] == name for q in self.qualification_types.values()):
            raise RequestError(
                f"You have already created a QualificationType with this name: {name}"
            )
        if body.get("QualificationTypeStatus") not in ("Active", "Inactive"):
            raise RequestError("The value is invalid for QualificationTypeStatus.")
        type_id = mturk_id()
        qualification = {
            "QualificationTypeId": type_id,
            "CreationTime": time.time(),
            "Name": name,
            "Description": str(body.get("Description", "")),
            "Keywords": str(body.get("Keywords", "")),
            "QualificationTypeStatus": body["QualificationTypeStatus"],
            "IsRequestable": False,
            "AutoGranted": bool(body.get("AutoGranted", False)),
        }
        self.qualification_types[type_id] = qualification
        return qualification

    def _assignment(self, body: dict[str, Any]) -> str:
        assignment = str(body.get("AssignmentId", ""))
        if assignment not in self.assignments:
            raise RequestError(f"Assignment {assignment} does not exist.")
        return assignment

    def calls(self, name: str) -> list[dict[str, Any]]:
        """The bodies of the requests of one operation, in the order they arrived."""
        with self._lock:
            return [op.body for op in self.operations if op.name == name]
