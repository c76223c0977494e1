"""Signed debug links: how a researcher (or the pilot command) takes the study in mode
``debug`` on a production server, where the API refuses that mode from anyone else.

A link carries ``?debug=TOKEN``; the token is the link's expiry signed with
``CALIB_SECRET_KEY`` (itsdangerous), so it cannot be forged or extended, and a
changed secret key ends every link made before.

A preview link is a debug link that also carries a condition (signed with the expiry):
its participant is given that condition, so a researcher sees the study as each
condition's participants do.
"""

from __future__ import annotations

import time
from typing import Any

from itsdangerous import BadSignature, URLSafeSerializer

_SALT = "calib.debug-link"
# The longest a link may live: long enough for a pilot day, short enough to leak safely.
MAX_LINK_HOURS = 7 * 24


def make_debug_token(
    secret_key: str, hours: float, now: float | None = None, condition: str | None = None
) -> str:
    """A token valid for ``hours`` (at most :data:`MAX_LINK_HOURS`); with ``condition``,
    a preview link's, whose participant is given that condition."""
    if not 0 < hours <= MAX_LINK_HOURS:
        raise ValueError(f"a debug link lives between 0 and {MAX_LINK_HOURS} hours, got {hours}")
    now = time.time() if now is None else now
    data: dict[str, Any] = {"exp": int(now + hours * 3600)}
    if condition is not None:
        data["condition"] = condition
    return URLSafeSerializer(secret_key, salt=_SALT).dumps(data)


def _genuine(secret_key: str, token: str | None, now: float | None) -> dict[str, Any] | None:
    """The token's data if it is genuine and not expired, else ``None``."""
    if not token or not secret_key:
        return None
    try:
        data = URLSafeSerializer(secret_key, salt=_SALT).loads(token)
    except BadSignature:
        return None
    expiry = data.get("exp") if isinstance(data, dict) else None
    if not isinstance(expiry, int):
        return None
    now = time.time() if now is None else now
    return data if expiry > now else None


def debug_token_expiry(secret_key: str, token: str | None, now: float | None = None) -> int | None:
    """The token's expiry (Unix seconds) if it is genuine and not expired, else ``None``."""
    data = _genuine(secret_key, token, now)
    return None if data is None else int(data["exp"])


def debug_token_condition(
    secret_key: str, token: str | None, now: float | None = None
) -> str | None:
    """The condition of a genuine, unexpired preview link's token; ``None`` for a plain
    debug link's or any other token."""
    data = _genuine(secret_key, token, now)
    condition = None if data is None else data.get("condition")
    return condition if isinstance(condition, str) else None
