"""The server's logging: uvicorn's, with the access log's query values left out.

Participants arrive at ``/study?workerId=...&assignmentId=...`` (or Prolific's
``PROLIFIC_PID``); an access log with query strings would hold every worker ID. The
parameter names stay, so a log still shows which kind of link was opened.
"""

from __future__ import annotations

import copy
import logging
from typing import Any


class RedactQuery(logging.Filter):
    """Replaces each query value in uvicorn's access records by ``-``."""

    def filter(self, record: logging.LogRecord) -> bool:
        args = record.args
        # uvicorn.access: (client address, method, path with query, HTTP version, status)
        if isinstance(args, tuple) and len(args) >= 3 and isinstance(args[2], str):
            path, sep, query = args[2].partition("?")
            if sep:
                names = [part.partition("=")[0] for part in query.split("&") if part]
                redacted = "&".join(f"{name}=-" for name in names)
                record.args = (*args[:2], f"{path}?{redacted}", *args[3:])
        return True


def uvicorn_log_config() -> dict[str, Any]:
    """uvicorn's default logging configuration, with :class:`RedactQuery` on the access log
    and the ``calib`` loggers on uvicorn's default handler."""
    from uvicorn.config import LOGGING_CONFIG

    config = copy.deepcopy(LOGGING_CONFIG)
    config.setdefault("filters", {})["redact_query"] = {"()": "app.logs.RedactQuery"}
    config["handlers"]["access"].setdefault("filters", []).append("redact_query")
    # The server's own messages (the solvers' warm-up, HIT expiry, fallbacks) beside
    # uvicorn's, from INFO up.
    config["loggers"]["calib"] = {"handlers": ["default"], "level": "INFO", "propagate": False}
    return config
