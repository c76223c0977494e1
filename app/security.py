"""Security headers on every response."""

from __future__ import annotations

from starlette.middleware.base import BaseHTTPMiddleware, RequestResponseEndpoint
from starlette.requests import Request
from starlette.responses import Response
from starlette.types import ASGIApp


class SecurityHeadersMiddleware(BaseHTTPMiddleware):
    """CSP without inline scripts; participant pages may be framed by MTurk, nothing else."""

    def __init__(self, app: ASGIApp, frame_ancestors: str) -> None:
        super().__init__(app)
        self.framed_csp = _csp(f"'self' {frame_ancestors}".strip())
        self.unframed_csp = _csp("'none'")

    async def dispatch(self, request: Request, call_next: RequestResponseEndpoint) -> Response:
        response = await call_next(request)
        framable = request.url.path.startswith("/study")
        response.headers.setdefault(
            "Content-Security-Policy", self.framed_csp if framable else self.unframed_csp
        )
        response.headers.setdefault("X-Content-Type-Options", "nosniff")
        response.headers.setdefault("Referrer-Policy", "same-origin")
        if not framable:
            response.headers.setdefault("X-Frame-Options", "DENY")
        return response


def _csp(frame_ancestors: str) -> str:
    return (
        "default-src 'self'; script-src 'self'; style-src 'self'; img-src 'self' data:; "
        "connect-src 'self'; object-src 'none'; base-uri 'self'; form-action 'self' https:; "
        f"frame-ancestors {frame_ancestors}"
    )
