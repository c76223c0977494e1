"""Security headers on every response, as a plain ASGI middleware.

A pure ASGI middleware only rewrites the ``http.response.start`` message; Starlette's
BaseHTTPMiddleware would instead run every request through an extra task and a
streamed copy of the body, which costs more than most of our handlers themselves.
"""

from __future__ import annotations

from starlette.datastructures import MutableHeaders
from starlette.exceptions import HTTPException
from starlette.responses import JSONResponse
from starlette.types import ASGIApp, Message, Receive, Scope, Send


class SecurityHeadersMiddleware:
    """CSP without inline scripts; participant pages may be framed by MTurk, nothing else."""

    def __init__(self, app: ASGIApp, frame_ancestors: str) -> None:
        self.app = app
        self.framed = _headers(_csp(f"'self' {frame_ancestors}".strip()), framable=True)
        self.unframed = _headers(_csp("'none'"), framable=False)

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        extra = self.framed if scope["path"].startswith("/study") else self.unframed

        async def send_with_headers(message: Message) -> None:
            if message["type"] == "http.response.start":
                headers = MutableHeaders(scope=message)
                for name, value in extra:
                    if name not in headers:
                        headers.append(name, value)
            await send(message)

        await self.app(scope, receive, send_with_headers)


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
