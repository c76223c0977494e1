"""Signed debug links: how a researcher (or the pilot command) takes the study in mode
``debug`` on a production server, where the API refuses that mode from anyone else.

A link carries ``?debug=TOKEN``; the token is the link's expiry signed with
``CALIB_SECRET_KEY`` (itsdangerous), so it cannot be forged or extended, and a
changed secret key ends every link made before.
"""

from __future__ import annotations

import time

from itsdangerous import BadSignature, URLSafeSerializer

_SALT = "calib.debug-link"
# The longest a link may live: long enough for a pilot day, short enough to leak safely.
MAX_LINK_HOURS = 7 * 24


def make_debug_token(secret_key: str, hours: float, now: float | None = None) -> str:
    """A token valid for ``hours`` (at most :data:`MAX_LINK_HOURS`)."""
    if not 0 < hours <= MAX_LINK_HOURS:
        raise ValueError(f"a debug link lives between 0 and {MAX_LINK_HOURS} hours, got {hours}")
    now = time.time() if now is None else now
    return URLSafeSerializer(secret_key, salt=_SALT).dumps({"exp": int(now + hours * 3600)})


def debug_token_expiry(secret_key: str, token: str | None, now: float | None = None) -> int | None:
    """The token's expiry (Unix seconds) if it is genuine and not expired, else ``None``."""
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
    return expiry if expiry > now else None
