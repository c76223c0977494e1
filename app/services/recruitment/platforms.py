"""The recruiting platforms' APIs, as the payouts need them.

MTurk through boto3's ``mturk`` client (the maintained client of its API); Prolific, which
has no official Python client, through its REST API with httpx. Each call answers with an
:class:`Outcome`: ``sent`` (the platform did it, now or before), ``failed`` (the platform
refused it: sending it again as it is would be refused again) or ``unknown`` (no answer:
it may have been done, so it is retried only in ways that cannot do it twice).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from datetime import UTC, datetime
from typing import Any

import httpx

from app.config import Settings

MTURK_REGION = "us-east-1"
MTURK_LIVE_ENDPOINT = "https://mturk-requester.us-east-1.amazonaws.com"
MTURK_SANDBOX_ENDPOINT = "https://mturk-requester-sandbox.us-east-1.amazonaws.com"
# What UpdateExpirationForHIT is given to expire a HIT at once: a moment in the past.
HIT_EXPIRED_AT = datetime(2015, 1, 1, tzinfo=UTC)
PROLIFIC_TIMEOUT_S = 30.0
# One MTurk operation, retries included, ends within about two minutes (botocore's
# defaults allow ten), well inside a payout call's lease (app/services/review/leases.py).
MTURK_CONNECT_TIMEOUT_S = 10.0
MTURK_READ_TIMEOUT_S = 30.0
MTURK_ATTEMPTS = 3


@dataclass
class Outcome:
    status: str  # sent | failed | unknown
    response: dict[str, Any] | None = None
    error: str | None = None
    # The call did not leave this machine (a refused connection): safe to send again.
    not_sent: bool = False


def _jsonable(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items() if k != "ResponseMetadata"}
    if isinstance(value, list):
        return [_jsonable(v) for v in value]
    if isinstance(value, datetime):
        return value.isoformat()
    return value


# -- MTurk -----------------------------------------------------------------------------------


class MTurk:
    """MTurk's requester API. ``client`` is a boto3 ``mturk`` client (botocore's Stubber
    drives one in the tests); ``sandbox`` says which endpoint it talks to."""

    def __init__(self, client: Any, sandbox: bool) -> None:
        self.client = client
        self.sandbox = sandbox

    @classmethod
    def from_settings(cls, settings: Settings, sandbox: bool | None = None) -> MTurk | None:
        """The client of the settings' credentials, of the sandbox (``sandbox``, default
        ``CALIB_MTURK_SANDBOX``) or the live endpoint. An endpoint configured for boto3
        (``AWS_ENDPOINT_URL_MTURK``, or a profile's ``endpoint_url``) wins over both."""
        if not settings.has_mturk:
            return None
        import boto3
        from botocore.config import Config

        sandbox = settings.mturk_sandbox if sandbox is None else sandbox

        def client(endpoint_url: str | None) -> Any:
            return boto3.client(
                "mturk",
                region_name=MTURK_REGION,
                aws_access_key_id=settings.mturk_access_key_id,
                aws_secret_access_key=settings.mturk_secret_access_key,
                endpoint_url=endpoint_url,
                config=Config(
                    connect_timeout=MTURK_CONNECT_TIMEOUT_S,
                    read_timeout=MTURK_READ_TIMEOUT_S,
                    retries={"mode": "standard", "max_attempts": MTURK_ATTEMPTS},
                ),
            )

        made = client(None)
        if sandbox and made.meta.endpoint_url == MTURK_LIVE_ENDPOINT:
            made = client(MTURK_SANDBOX_ENDPOINT)
        return cls(made, sandbox)

    def _call(self, operation: str, params: dict[str, Any]) -> tuple[Outcome, str]:
        """The outcome, and the platform's error code ("" if none)."""
        from botocore.exceptions import BotoCoreError, ClientError

        try:
            response = getattr(self.client, operation)(**params)
        except ClientError as exc:
            error = exc.response.get("Error", {})
            code = str(error.get("Code", ""))
            message = f"{code}: {error.get('Message', '')}"
            # ServiceFault is MTurk's own failure: whether it acted is not known.
            return Outcome("unknown" if code == "ServiceFault" else "failed", error=message), code
        except BotoCoreError as exc:
            from botocore.exceptions import EndpointConnectionError

            not_sent = isinstance(exc, EndpointConnectionError)
            return Outcome("unknown", error=f"{type(exc).__name__}: {exc}", not_sent=not_sent), ""
        return Outcome("sent", response=_jsonable(response)), ""

    def call(self, operation: str, params: dict[str, Any]) -> tuple[Outcome, str]:
        """Any operation of the requester API (boto3's name, ``create_hit``): its outcome and
        MTurk's error code ("" if none)."""
        return self._call(operation, params)

    def _assignment_status(self, assignment_id: str) -> str | None:
        outcome, _code = self._call("get_assignment", {"AssignmentId": assignment_id})
        if outcome.status != "sent" or outcome.response is None:
            return None
        return str(outcome.response.get("Assignment", {}).get("AssignmentStatus", "")) or None

    def decide(self, action: str, request: dict[str, Any], recheck: bool = False) -> Outcome:
        """ApproveAssignment or RejectAssignment. ``recheck`` (the call may have been made
        before): the assignment is looked at first, and one that already has that status
        counts as sent without a call. Refused because the assignment already has that
        status (a retry of one that went through): sent."""
        operation = "approve_assignment" if action == "approve" else "reject_assignment"
        wanted = "Approved" if action == "approve" else "Rejected"
        if recheck and self._assignment_status(request["AssignmentId"]) == wanted:
            return Outcome("sent", response={"already": wanted})
        outcome, code = self._call(operation, request)
        if code == "RequestError" and self._assignment_status(request["AssignmentId"]) == wanted:
            return Outcome(
                "sent",
                response={"already": wanted},
                error=f"already {wanted.lower()} ({outcome.error})",
            )
        return outcome

    def bonus_paid(self, request: dict[str, Any]) -> bool:
        """Whether the assignment already has a bonus of this amount for this worker."""
        outcome, _code = self._call(
            "list_bonus_payments", {"AssignmentId": request["AssignmentId"]}
        )
        payments = (outcome.response or {}).get("BonusPayments", []) if outcome.response else []
        return any(
            p.get("WorkerId") == request["WorkerId"]
            and str(p.get("BonusAmount")) == request["BonusAmount"]
            for p in payments
        )

    def send_bonus(self, request: dict[str, Any]) -> Outcome:
        """SendBonus with the call's UniqueRequestToken: MTurk refuses a second bonus with a
        used token, and that refusal means the first one was paid."""
        outcome, code = self._call("send_bonus", request)
        if code == "RequestError" and "uniquerequesttoken" in (outcome.error or "").lower():
            return Outcome("sent", response={"duplicate": True}, error=outcome.error)
        return outcome

    def expire_hit(self, hit_id: str) -> Outcome:
        outcome, _code = self._call(
            "update_expiration_for_hit", {"HITId": hit_id, "ExpireAt": HIT_EXPIRED_AT}
        )
        return outcome


# -- Prolific --------------------------------------------------------------------------------


@dataclass
class Prolific:
    """Prolific's REST API (``Authorization: Token ...``)."""

    api_url: str
    token: str
    study_id: str = ""
    timeout: float = PROLIFIC_TIMEOUT_S
    transport: httpx.BaseTransport | None = field(default=None, repr=False)

    @classmethod
    def from_settings(cls, settings: Settings) -> Prolific | None:
        if not settings.has_prolific:
            return None
        return cls(settings.prolific_api_url, settings.prolific_token, settings.prolific_study_id)

    def _client(self) -> httpx.Client:
        return httpx.Client(
            base_url=self.api_url,
            headers={"Authorization": f"Token {self.token}", "Accept": "application/json"},
            timeout=self.timeout,
            transport=self.transport,
        )

    def _request(
        self,
        method: str,
        path: str,
        body: dict[str, Any] | None = None,
        params: dict[str, Any] | None = None,
    ) -> Outcome:
        try:
            with self._client() as client:
                response = client.request(method, path, json=body, params=params)
        except httpx.ConnectError as exc:
            return Outcome("unknown", error=f"cannot connect: {exc}", not_sent=True)
        except httpx.HTTPError as exc:
            return Outcome("unknown", error=f"{type(exc).__name__}: {exc}")
        try:
            data = response.json()
        except ValueError:
            data = {"text": response.text[:2000]}
        if not isinstance(data, dict):
            data = {"data": data}
        if response.is_success:
            return Outcome("sent", response=data)
        error = f"HTTP {response.status_code}: {str(data)[:2000]}"
        # Prolific's own failure: whether it acted is not known.
        return Outcome("unknown" if response.status_code >= 500 else "failed", data, error)

    def submission_status(self, submission_id: str) -> str | None:
        outcome = self._request("GET", f"/api/v1/submissions/{submission_id}/")
        if outcome.status != "sent" or outcome.response is None:
            return None
        status = outcome.response.get("status")
        return str(status) if status else None

    def list_submissions(self, study_id: str, status: str, page: int, page_size: int) -> Outcome:
        """One page of the study's submissions with that status (``results``)."""
        params = {"study": study_id, "status": status, "page": page, "page_size": page_size}
        return self._request("GET", "/api/v1/submissions/", params=params)

    def transition(
        self, submission_id: str, body: dict[str, Any], recheck: bool = False
    ) -> Outcome:
        """Approve or reject a submission. A submission that already has that status (a
        retry of one that went through) counts as sent; with ``recheck`` (the call may have
        been made before) it is looked at first, and then nothing is sent."""
        wanted = "APPROVED" if body["action"] == "APPROVE" else "REJECTED"
        if recheck and self.submission_status(submission_id) == wanted:
            return Outcome("sent", response={"already": wanted})
        outcome = self._request("POST", f"/api/v1/submissions/{submission_id}/transition/", body)
        if outcome.status != "sent" and self.submission_status(submission_id) == wanted:
            return Outcome(
                "sent",
                response={"already": wanted},
                error=f"already {wanted.lower()} ({outcome.error})",
            )
        return outcome

    def create_bonus(self, study_id: str, csv_bonuses: str) -> Outcome:
        """Sets up a bulk bonus payment (nothing is paid yet); its ``id`` pays it."""
        return self._request(
            "POST",
            "/api/v1/submissions/bonus-payments/",
            {"study_id": study_id, "csv_bonuses": csv_bonuses},
        )

    def pay_bonus(self, bulk_id: str) -> Outcome:
        """Pays a bulk bonus payment; Prolific pays again if asked again, so a bulk is paid
        at most once (see payouts)."""
        return self._request("POST", f"/api/v1/bulk-bonus-payments/{bulk_id}/pay/")


@dataclass
class Platforms:
    """The platforms this server may call, from the settings (``None``: not configured),
    and what decides where each participant's calls go."""

    mturk: MTurk | None = None
    prolific: Prolific | None = None
    # Without credentials, what a dry run assumes; with them, the client's own endpoint.
    mturk_sandbox: bool = False
    mturk_hit_ids: list[str] = field(default_factory=list)
    prolific_study_id: str = ""

    def __post_init__(self) -> None:
        if self.mturk is not None:
            self.mturk_sandbox = self.mturk.sandbox
        if self.prolific is not None and not self.prolific_study_id:
            self.prolific_study_id = self.prolific.study_id

    @classmethod
    def from_settings(cls, settings: Settings) -> Platforms:
        return cls(
            mturk=MTurk.from_settings(settings),
            prolific=Prolific.from_settings(settings),
            mturk_sandbox=settings.mturk_sandbox,
            mturk_hit_ids=settings.mturk_hit_ids,
            prolific_study_id=settings.prolific_study_id,
        )
