"""A limit on session creations per client address (``CALIB_SESSION_RATE_LIMIT`` a minute).

The count is kept per worker process, in a sliding window: a cap on abuse, not a
measure anything depends on, so losing it at a restart is harmless. With N workers
a client can reach at most N times the limit; set it with that in mind. 20 a minute in
production and off in development unless set (``Settings.resolved_session_rate_limit``);
a lab or a household behind one address may need it higher.
"""

from __future__ import annotations

import threading
import time
from collections import deque


class RateLimiter:
    def __init__(self, per_minute: int, window_s: float = 60.0) -> None:
        self.per_minute = per_minute
        self.window_s = window_s
        self._hits: dict[str, deque[float]] = {}
        self._lock = threading.Lock()

    @property
    def enabled(self) -> bool:
        return self.per_minute > 0

    def allow(self, key: str, now: float | None = None) -> tuple[bool, float]:
        """Count a hit for ``key``; returns (allowed, seconds until the next one would be)."""
        if not self.enabled:
            return True, 0.0
        now = time.monotonic() if now is None else now
        with self._lock:
            hits = self._hits.setdefault(key, deque())
            while hits and hits[0] <= now - self.window_s:
                hits.popleft()
            if len(hits) >= self.per_minute:
                return False, hits[0] + self.window_s - now
            hits.append(now)
            if len(self._hits) > 50_000:
                self._forget_idle(now)
            return True, 0.0

    def _forget_idle(self, now: float) -> None:
        for key in [k for k, v in self._hits.items() if not v or v[-1] <= now - self.window_s]:
            del self._hits[key]
