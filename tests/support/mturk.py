"""A stand-in for MTurk's requester API: a real HTTP server on the loopback, in a thread,
speaking the AWS JSON protocol that boto3's ``mturk`` client speaks (``POST /`` with an
``X-Amz-Target`` header), so that a client pointed at it (``AWS_ENDPOINT_URL_MTURK`` or
``endpoint_url``) drives it as it would drive MTurk. It keeps assignments and bonuses as
MTurk does (a used ``UniqueRequestToken`` is refused) and records every request. Requests
are not signed-checked."""

from __future__ import annotations

import json
import threading
import time
from dataclasses import dataclass, field
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any

TARGET_PREFIX = "MTurkRequesterServiceV20170117."


@dataclass
class Operation:
    name: str  # ApproveAssignment, SendBonus, ...
    body: dict[str, Any]
    at: float  # time.monotonic() when it arrived


class RequestError(Exception):
    """What MTurk answers 400 ``RequestError`` with."""


@dataclass
class MTurkStandIn:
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
        self._server: ThreadingHTTPServer | None = None

    @property
    def url(self) -> str:
        assert self._server is not None
        host, port = self._server.server_address[:2]
        return f"http://{host!s}:{port}"

    def start(self) -> MTurkStandIn:
        stand_in = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *_args: Any) -> None:
                pass

            def _answer(self, status: int, body: Any) -> None:
                data = json.dumps(body).encode()
                self.send_response(status)
                self.send_header("Content-Type", "application/x-amz-json-1.1")
                self.send_header("Content-Length", str(len(data)))
                self.send_header("x-amzn-RequestId", "stand-in")
                self.end_headers()
                self.wfile.write(data)

            def do_POST(self) -> None:  # noqa: N802 (the http.server name)
                length = int(self.headers.get("Content-Length") or 0)
                body = json.loads(self.rfile.read(length) or b"{}")
                name = str(self.headers.get("X-Amz-Target", "")).removeprefix(TARGET_PREFIX)
                with stand_in._lock:
                    stand_in.operations.append(Operation(name, body, time.monotonic()))
                time.sleep(stand_in.delay)
                try:
                    with stand_in._lock:
                        answer = stand_in.operate(name, body)
                except RequestError as exc:
                    self._answer(400, {"__type": "RequestError", "Message": str(exc)})
                    return
                self._answer(200, answer)

        self._server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        threading.Thread(target=self._server.serve_forever, daemon=True).start()
        return self

    def stop(self) -> None:
        if self._server is not None:
            self._server.shutdown()
            self._server.server_close()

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
