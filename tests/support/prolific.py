"""A stand-in for Prolific's REST API: a real HTTP server on the loopback, in a thread, that
keeps submissions and bulk bonus payments as Prolific would and records every request
(``delay`` makes it a slow one)."""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field
from typing import Any
from urllib.parse import parse_qs, urlencode, urlsplit

from tests.support.stand_in import JSONHandler, StandIn


@dataclass
class Recorded:
    method: str
    path: str
    headers: dict[str, str]
    body: Any


@dataclass
class ProlificStandIn(StandIn):
    token: str = "prolific-test-token"
    # submission id -> status (ACTIVE, RETURNED, TIMED-OUT, AWAITING REVIEW, APPROVED,
    # REJECTED)
    submissions: dict[str, str] = field(default_factory=dict)
    bulks: dict[str, dict[str, Any]] = field(default_factory=dict)
    # bulk id -> times it was paid
    paid: dict[str, int] = field(default_factory=dict)
    requests: list[Recorded] = field(default_factory=list)
    # What the next pay requests answer instead of paying: a list of HTTP statuses.
    pay_failures: list[int] = field(default_factory=list)
    # Seconds each request waits before Prolific acts on it and answers.
    delay: float = 0.0
    # submission id -> (Prolific participant id, study id), for the study's listing
    people: dict[str, tuple[str, str]] = field(default_factory=dict)
    # The listing answers every submission of the study, whatever status was asked for
    # (a filter Prolific ignored: the server must check each status itself).
    ignore_status_filter: bool = False
    # What the next listing requests answer instead: a list of HTTP statuses.
    list_failures: list[int] = field(default_factory=list)

    def __post_init__(self) -> None:
        self._lock = threading.Lock()

    def start(self) -> ProlificStandIn:
        stand_in = self

        class Handler(JSONHandler):
            def _handle(self) -> None:
                body = self.read_json()
                with stand_in._lock:
                    stand_in.requests.append(
                        Recorded(self.command, self.path, dict(self.headers.items()), body)
                    )
                time.sleep(stand_in.delay)
                with stand_in._lock:
                    if self.headers.get("Authorization") != f"Token {stand_in.token}":
                        self.answer(401, {"error": "invalid token"})
                        return
                    status, answer = stand_in.route(self.command, self.path, body)
                self.answer(status, answer)

            do_GET = _handle
            do_POST = _handle

        self.serve(Handler)
        return self

    def add_submission(self, submission: str, participant: str, study: str, status: str) -> None:
        with self._lock:
            self.submissions[submission] = status
            self.people[submission] = (participant, study)

    def route(self, method: str, path: str, body: Any) -> tuple[int, Any]:
        split = urlsplit(path)
        parts = [p for p in split.path.split("/") if p]
        if parts == ["api", "v1", "submissions"] and method == "GET":
            return self._list(parse_qs(split.query))
        # /api/v1/submissions/{id}/ and /api/v1/submissions/{id}/transition/
        if parts[:3] == ["api", "v1", "submissions"] and len(parts) >= 4:
            if parts[3] == "bonus-payments" and method == "POST":
                return self._create_bulk(body)
            submission = parts[3]
            if submission not in self.submissions:
                return 404, {"error": "not found"}
            if len(parts) == 4 and method == "GET":
                return 200, {"id": submission, "status": self.submissions[submission]}
            if parts[4:] == ["transition"] and method == "POST":
                wanted = {"APPROVE": "APPROVED", "REJECT": "REJECTED"}[body["action"]]
                if self.submissions[submission] != "AWAITING REVIEW":
                    return 400, {"error": {"detail": "submission is not awaiting review"}}
                self.submissions[submission] = wanted
                return 200, {"id": submission, "status": wanted}
        if parts[:3] == ["api", "v1", "bulk-bonus-payments"] and parts[4:] == ["pay"]:
            bulk = parts[3]
            if bulk not in self.bulks:
                return 404, {"error": "not found"}
            if self.pay_failures:
                return self.pay_failures.pop(0), {"error": "refused"}
            self.paid[bulk] = self.paid.get(bulk, 0) + 1
            return 202, {}
        return 404, {"error": f"no route {method} {path}"}

    def _list(self, query: dict[str, list[str]]) -> tuple[int, Any]:
        """GET /api/v1/submissions/?study=&status=&page=&page_size= as Prolific pages it."""
        if self.list_failures:
            return self.list_failures.pop(0), {"error": "unavailable"}
        study = query.get("study", [""])[0]
        wanted = query.get("status", [""])[0].upper()
        page, size = int(query.get("page", ["1"])[0]), int(query.get("page_size", ["20"])[0])
        found = [
            {"id": sub, "participant_id": who, "study_id": on, "status": self.submissions[sub]}
            for sub, (who, on) in sorted(self.people.items())
            if on == study and (self.ignore_status_filter or self.submissions[sub] == wanted)
        ]
        results = found[(page - 1) * size : page * size]
        more = page * size < len(found)
        query_next = {"study": study, "status": wanted, "page": page + 1, "page_size": size}
        following = f"{self.url}/api/v1/submissions/?{urlencode(query_next)}" if more else None
        return 200, {
            "results": results,
            "_links": {"next": {"href": following}},
            "meta": {"count": len(found)},
        }

    def _create_bulk(self, body: Any) -> tuple[int, Any]:
        lines = [line for line in body["csv_bonuses"].splitlines() if line]
        bulk = f"bulk{len(self.bulks) + 1}"
        self.bulks[bulk] = {"study": body["study_id"], "lines": lines}
        total = sum(round(float(line.split(",")[1]) * 100) for line in lines)
        return 201, {"id": bulk, "study": body["study_id"], "amount": total, "total_amount": total}

    def posts(self) -> list[Recorded]:
        return [r for r in self.requests if r.method == "POST"]
