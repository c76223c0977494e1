"""A stand-in for MTurk's requester API: a real HTTP server on the loopback, in a thread,
speaking the AWS JSON protocol that boto3's ``mturk`` client speaks (``POST /`` with an
``X-Amz-Target`` header), so that a client pointed at it (``AWS_ENDPOINT_URL_MTURK`` or
``endpoint_url``) drives it as it would drive MTurk. It keeps assignments and bonuses as
MTurk does (a used ``UniqueRequestToken`` is refused) and records every request; it does
not check request signatures."""

from __future__ import annotations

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


@dataclass
class MTurkStandIn(StandIn):
    # assignment id -> Submitted | Approved | Rejected
    assignments: dict[str, str] = field(default_factory=dict)
    # every bonus paid: {WorkerId, BonusAmount, AssignmentId, Reason, GrantTime}
    bonuses: list[dict[str, Any]] = field(default_factory=list)
    operations: list[Operation] = field(default_factory=list)
    # Seconds each request waits before MTurk acts on it and answers (a slow platform).
    delay: float = 0.0

    def __post_init__(self) -> None:
        self._lock = threading.Lock()
        self._tokens: set[str] = set()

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
                try:
                    with stand_in._lock:
                        answer = stand_in.operate(name, body)
                except RequestError as exc:
                    self.answer(400, {"__type": "RequestError", "Message": str(exc)})
                    return
                self.answer(200, answer)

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
            return {}
        raise RequestError(f"{name} is not an operation of this stand-in")

    def _assignment(self, body: dict[str, Any]) -> str:
        assignment = str(body.get("AssignmentId", ""))
        if assignment not in self.assignments:
            raise RequestError(f"Assignment {assignment} does not exist.")
        return assignment

    def calls(self, name: str) -> list[dict[str, Any]]:
        """The bodies of the requests of one operation, in the order they arrived."""
        with self._lock:
            return [op.body for op in self.operations if op.name == name]
