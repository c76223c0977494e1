"""Participant session tokens.

A token is ``base64url(HMAC-SHA256(secret_key, "calib-participant:" + public_id))``:
unguessable without the server's secret key, and derivable again from the participant's
public id, so a resume (same worker, assignment and mode) gets the very same token and
the participant's other open tabs keep working. Only the token's sha256 is stored
(``participant.token_hash``), so the database alone does not give a session away.

A deleted worker is remembered by ``HMAC-SHA256(secret_key, "calib-deleted-worker:" +
worker ID casefolded)`` (:func:`deleted_worker_hash`), in hex: the same worker arriving
again is recognised, and the database alone does not name them.
"""

from __future__ import annotations

import base64
import hashlib
import hmac


def derive_token(secret_key: str, public_id: str) -> str:
    digest = hmac.new(
        secret_key.encode(), f"calib-participant:{public_id}".encode(), hashlib.sha256
    ).digest()
    return base64.urlsafe_b64encode(digest).rstrip(b"=").decode()


def hash_token(token: str) -> str:
    return hashlib.sha256(token.encode()).hexdigest()


def deleted_worker_hash(secret_key: str, worker_id: str) -> str:
    """The keyed hash a deletion keeps of a worker ID, casefolded as workers are compared."""
    message = f"calib-deleted-worker:{worker_id.casefold()}".encode()
    return hmac.new(secret_key.encode(), message, hashlib.sha256).hexdigest()
