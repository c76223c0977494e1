"""The Jinja templates, with a ``url_for`` that gives root-relative paths.

Starlette's own ``url_for`` builds absolute URLs from the request, so the Host header a
client sends (anything it likes) would appear in every asset URL of a page: a poisoned
cache or a page that loads its scripts from elsewhere. A path (``/static/...``) needs
no host at all.
"""

from __future__ import annotations

from typing import Any

from fastapi.templating import Jinja2Templates
from jinja2 import pass_context
from starlette.requests import Request

from app.config import PROJECT_ROOT


@pass_context
def url_for(context: dict[str, Any], name: str, /, **path_params: Any) -> str:
    """The root-relative path of the route or mount ``name`` (under the app's root path)."""
    request: Request = context["request"]
    path = request.app.url_path_for(name, **path_params)
    root_path = str(request.scope.get("root_path", "")).rstrip("/")
    return root_path + str(path)


templates = Jinja2Templates(directory=str(PROJECT_ROOT / "templates"))
templates.env.globals["url_for"] = url_for
