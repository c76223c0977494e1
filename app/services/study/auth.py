"""Researcher authentication: the API's Bearer token, the dashboard's password, its signed
session cookie and CSRF tokens. Functions over the settings and the database; no FastAPI here.

The session cookie holds ``{"sid", "csrf"}`` signed (and timestamped) with
``CALIB_SECRET_KEY`` by itsdangerous; it expires after ``SESSION_MAX_AGE_S``. Each
login also stores an ``admin_session`` row under the cookie's ``sid``: a cookie counts
only while its row exists, has not ended (logging out ends it) and has not expired, so
a copied cookie stops working at logout. The CSRF token of a session is its ``csrf``
value: forms carry it in a hidden field and the dashboard's scripts in the
``X-CSRF-Token`` header. Before login, the login form is protected by a double-submit
cookie (a random value both in a cookie and in the form).
"""

from __future__ import annotations

import hmac
import secrets
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta

from itsdangerous import BadSignature, URLSafeTimedSerializer
from sqlalchemy import select, update
from sqlalchemy.orm import Session

from app.db import write_transaction
from app.models import AdminSession as AdminSessionRow

SESSION_COOKIE = "calib_admin"
LOGIN_CSRF_COOKIE = "calib_admin_login"
CSRF_HEADER = "X-CSRF-Token"
SESSION_MAX_AGE_S = 8 * 3600
_SALT = "calib.admin.session"


@dataclass(frozen=True)
class AdminSession:
    sid: str
    csrf: str


def _serializer(secret_key: str) -> URLSafeTimedSerializer:
    return URLSafeTimedSerializer(secret_key, salt=_SALT)


def same_secret(given: str | None, expected: str) -> bool:
    """Constant-time comparison; an empty expected secret never matches."""
    if not given or not expected:
        return False
    return hmac.compare_digest(given.encode(), expected.encode())


def bearer_token(authorization: str | None) -> str | None:
    """The token of an ``Authorization: Bearer TOKEN`` header, or ``None``."""
    if not authorization:
        return None
    scheme, _, token = authorization.partition(" ")
    if scheme.lower() != "bearer" or not token.strip():
        return None
    return token.strip()


def new_session(secret_key: str) -> tuple[AdminSession, str]:
    """A fresh session and its signed cookie value."""
    session = AdminSession(sid=secrets.token_urlsafe(16), csrf=secrets.token_urlsafe(24))
    cookie = _serializer(secret_key).dumps({"sid": session.sid, "csrf": session.csrf})
    return session, cookie


def read_session(
    secret_key: str, cookie: str | None, max_age_s: int = SESSION_MAX_AGE_S
) -> AdminSession | None:
    """The session of a signed cookie, or ``None`` if it is missing, forged or expired."""
    if not cookie or not secret_key:
        return None
    try:
        data = _serializer(secret_key).loads(cookie, max_age=max_age_s)
    except BadSignature:
        return None
    if not isinstance(data, dict):
        return None
    sid, csrf = data.get("sid"), data.get("csrf")
    if not isinstance(sid, str) or not isinstance(csrf, str):
        return None
    return AdminSession(sid=sid, csrf=csrf)


def new_login_csrf() -> str:
    return secrets.token_urlsafe(24)


# -- sessions stored in the database ---------------------------------------------------------


def start_session(
    db: Session, secret_key: str, client: str, now: datetime | None = None
) -> tuple[AdminSession, str]:
    """Log in: a fresh session, stored (expiring with its cookie), and its signed cookie."""
    now = now or datetime.now(UTC)
    session, cookie = new_session(secret_key)
    with write_transaction(db):
        db.add(
            AdminSessionRow(
                sid=session.sid,
                client=client[:64],
                created_at=now,
                expires_at=now + timedelta(seconds=SESSION_MAX_AGE_S),
            )
        )
    return session, cookie


def session_is_live(db: Session, sid: str, now: datetime | None = None) -> bool:
    """The stored session exists, has not ended and has not expired."""
    now = now or datetime.now(UTC)
    found = db.execute(
        select(AdminSessionRow.id).where(
            AdminSessionRow.sid == sid,
            AdminSessionRow.ended_at.is_(None),
            AdminSessionRow.expires_at > now,
        )
    ).first()
    return found is not None


def end_session(db: Session, sid: str, now: datetime | None = None) -> None:
    """Log out: the session's cookie no longer counts anywhere, even if copied."""
    now = now or datetime.now(UTC)
    with write_transaction(db):
        db.execute(
            update(AdminSessionRow)
            .where(AdminSessionRow.sid == sid, AdminSessionRow.ended_at.is_(None))
            .values(ended_at=now)
        )


# -- the login throttle ------------------------------------------------------------------------


class LoginThrottle:
    """At most ``max_failures`` wrong passwords per client address in ``window_s`` (per
    process): a guessing script is slowed to a crawl, a researcher's typo is not.

    At most ``max_clients`` addresses are remembered. Past that, the addresses without a
    failure in the window go first, then those that are not blocked, least recently failed
    first, and blocked addresses only last: cycling through fresh addresses never
    unblocks one."""

    def __init__(
        self, max_failures: int = 10, window_s: float = 900.0, max_clients: int = 10_000
    ) -> None:
        self.max_failures = max_failures
        self.window_s = window_s
        self.max_clients = max_clients
        # Least recently failed first.
        self._failures: OrderedDict[str, list[float]] = OrderedDict()
        self._lock = threading.Lock()

    def __len__(self) -> int:
        return len(self._failures)

    def _recent(self, client: str, now: float) -> list[float]:
        kept = [t for t in self._failures.get(client, []) if now - t < self.window_s]
        if kept:
            self._failures[client] = kept
        else:
            self._failures.pop(client, None)
        return kept

    def retry_after(self, client: str, now: float | None = None) -> float | None:
        """Seconds to wait if the address is blocked, else None."""
        now = time.monotonic() if now is None else now
        with self._lock:
            recent = self._recent(client, now)
            if len(recent) < self.max_failures:
                return None
            return max(1.0, self.window_s - (now - recent[0]))

    def failed(self, client: str, now: float | None = None) -> None:
        now = time.monotonic() if now is None else now
        with self._lock:
            recent = self._recent(client, now)
            recent.append(now)
            self._failures[client] = recent
            self._failures.move_to_end(client)
            if len(self._failures) > self.max_clients:
                self._evict(now)

    def _evict(self, now: float) -> None:
        """Down to 90 % of ``max_clients`` (so that eviction runs once per many failures):
        idle entries, then unblocked ones, then (only if every entry is blocked) the
        least recently failed."""
        goal = int(self.max_clients * 0.9)
        for name in list(self._failures):
            self._recent(name, now)  # drops the entry if it is idle
        for name in list(self._failures):
            if len(self._failures) <= goal:
                return
            if len(self._failures[name]) < self.max_failures:
                del self._failures[name]
        while len(self._failures) > goal:
            self._failures.popitem(last=False)

    def succeeded(self, client: str) -> None:
        with self._lock:
            self._failures.pop(client, None)
