"""The FastAPI application factory."""

from __future__ import annotations

from fastapi import FastAPI
from fastapi.staticfiles import StaticFiles

from app import __version__
from app.config import PROJECT_ROOT, Settings, get_settings
from app.db import get_sessionmaker
from app.routes import health, pages
from app.security import SecurityHeadersMiddleware


def create_app(settings: Settings | None = None) -> FastAPI:
    settings = settings or get_settings()
    app = FastAPI(title="calib study server", version=__version__)
    app.state.settings = settings
    app.state.sessionmaker = get_sessionmaker(settings.resolved_database_url)
    app.add_middleware(SecurityHeadersMiddleware, frame_ancestors=settings.frame_ancestors)
    app.mount("/static", StaticFiles(directory=PROJECT_ROOT / "static"), name="static")
    app.include_router(health.router)
    app.include_router(pages.router)
    return app
