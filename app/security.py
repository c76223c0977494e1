"""Security headers on every response, as a plain ASGI middleware.

A pure ASGI middleware only rewrites the ``http.response.start`` message; Starlette's
BaseHTTPMiddleware would instead run every request through an extra task and a
streamed copy of the body, which costs more than most of our handlers themselves.
"""

from __future__ import annotations

from starlette.datastructures import MutableHeaders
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
