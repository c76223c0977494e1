"""Security headers on every response, as a plain ASGI middleware.

A pure ASGI middleware only rewrites the ``http.response.start`` message; Starlette's
BaseHTTPMiddleware would instead run every request through an extra task and a
streamed copy of the body, which costs more than most of our handlers themselves.

The middleware also answers an unhandled exception itself (a JSON 500, logged with its
traceback): Starlette's own 500 comes from a middleware outside this one, so it would
go out without the headers.
"""

from __future__ import annotations

import logging

from starlette.datastructures import MutableHeaders
from starlette.exceptions import HTTPException
from starlette.responses import JSONResponse
from starlette.types import ASGIApp, Message, Receive, Scope, Send

# uvicorn's error log: configured (format, level) wherever the server runs.
logger = logging.getLogger("uvicorn.error")

# The researcher's side: pages and API answers hold participant data (identified exports
# among them), which no browser or proxy cache may keep.
NO_STORE_PREFIXES = ("/admin", "/api/admin")


# The participant's pages, which MTurk's and Prolific's frames may show: /study and what
# lies under it, matched on the path's boundary (/studyXYZ is not one of them).
FRAMED_PREFIX = "/study"

# HTTPS only from here on, for a year, once a request came over HTTPS: uvicorn sets the
# scheme from X-Forwarded-Proto only for a trusted proxy (CALIB_TRUSTED_PROXIES), so a
# plain-HTTP request, or a header from anyone else, never gets it.
HSTS = ("strict-transport-security", "max-age=31536000; includeSubDomains")


def under(path: str, prefix: str) -> bool:
    """Whether ``path`` is ``prefix`` or below it, on a segment boundary."""
    return path == prefix or path.startswith(prefix + "/")


def is_admin_path(path: str) -> bool:
    return any(under(path, prefix) for prefix in NO_STORE_PREFIXES)


class SecurityHeadersMiddleware:
    """CSP without inline scripts; participant pages may be framed by MTurk, nothing else;
    ``Cache-Control: no-store`` on the researcher's side; HSTS over HTTPS; on every
    response, errors too."""

    def __init__(self, app: ASGIApp, frame_ancestors: str) -> None:
        self.app = app
        self.framed = _headers(_csp(f"'self' {frame_ancestors}".strip()), framable=True)
        self.unframed = _headers(_csp("'none'"), framable=False)

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        path = scope["path"]
        extra = self.framed if under(path, FRAMED_PREFIX) else self.unframed
        if scope.get("scheme") == "https":
            extra = [*extra, HSTS]
        no_store = is_admin_path(path)
        started = False

        async def send_with_headers(message: Message) -> None:
            nonlocal started
            if message["type"] == "http.response.start":
                started = True
                headers = MutableHeaders(scope=message)
                for name, value in extra:
                    if name not in headers:
                        headers.append(name, value)
                if no_store:
                    headers["cache-control"] = "no-store"
            await send(message)

        try:
            await self.app(scope, receive, send_with_headers)
        except Exception:
            if started:
                # Part of the answer is out (a streamed export): nothing to replace it
                # with; the server closes the connection and logs the error.
                raise
            # The path only: a query may hold worker IDs.
            logger.exception("Unhandled error answering %s %s", scope.get("method"), path)
            error = JSONResponse({"detail": "Internal server error"}, status_code=500)
            await error(scope, receive, send_with_headers)


def _headers(csp: str, framable: bool) -> list[tuple[str, str]]:
    headers = [
        ("content-security-policy", csp),
        ("x-content-type-options", "nosniff"),
        ("referrer-policy", "same-origin"),
    ]
    if not framable:
        headers.append(("x-frame-options", "DENY"))
    return headers


def _csp(frame_ancestors: str) -> str:
    return (
        "default-src 'self'; script-src 'self'; style-src 'self'; img-src 'self' data:; "
        "connect-src 'self'; object-src 'none'; base-uri 'self'; form-action 'self' https:; "
        f"frame-ancestors {frame_ancestors}"
    )


class BodyLimit:
    """Bodies over ``max_bytes`` get a JSON 413: at once when Content-Length says so, and
    while reading when there is none (chunked). FastAPI's own ``max_body_size`` would
    answer a declared length in plain text, not in the API's ``{"detail"}`` shape."""

    def __init__(self, app: ASGIApp, max_bytes: int) -> None:
        self.app = app
        self.max_bytes = max_bytes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        too_large = f"The request body is over {self.max_bytes} bytes."
        for name, value in scope["headers"]:
            if name == b"content-length":
                if value.isdigit() and int(value) <= self.max_bytes:
                    break
                status, detail = (
                    (413, too_large)
                    if value.isdigit()
                    else (400, "The Content-Length header is not a number.")
                )
                await JSONResponse({"detail": detail}, status)(scope, receive, send)
                return
        received = 0

        async def limited() -> Message:
            nonlocal received
            message = await receive()
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > self.max_bytes:
                    # An HTTPException reaches the app's exception handlers as it is.
                    raise HTTPException(413, too_large)
            return message

        await self.app(scope, limited, send)
