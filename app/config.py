"""The server's settings: one pydantic-settings class, read nowhere else.

Every variable is prefixed ``CALIB_`` (see docs/configuration.md). In development
the secrets that are not given are generated once into ``var/secrets.json`` and
shared by every worker; in production a missing or weak secret stops the start.
"""

from __future__ import annotations

import json
import os
import secrets
from enum import StrEnum
from functools import lru_cache
from ipaddress import IPv4Network, IPv6Network, ip_network
from pathlib import Path
from typing import Any, Literal

from pydantic import Field, field_validator, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

PROJECT_ROOT = Path(__file__).resolve().parent.parent

# Values that must never guard a real study.
WEAK_SECRETS = frozenset(
    {"", "changeme", "change-me", "secret", "password", "admin", "test", "development", "dev"}
)
MIN_SECRET_LENGTH = {"admin_token": 32, "admin_password": 12, "secret_key": 32}
# Where MTurk shows a HIT's page in a frame: live workers, the sandbox, and the
# requester's own preview.
MTURK_FRAME_ANCESTORS = (
    "https://worker.mturk.com",
    "https://workersandbox.mturk.com",
    "https://www.mturk.com",
)
DEFAULT_PRODUCTION_RATE_LIMIT = 20


class Environment(StrEnum):
    development = "development"
    production = "production"


class SettingsError(RuntimeError):
    """The configuration cannot run a study; the message says which variable and why."""


class Settings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="CALIB_", extra="ignore")

    env: Environment = Environment.development
    var_dir: Path = Field(default=PROJECT_ROOT / "var")
    database_url: str = ""
    stimuli: Path | None = None
    # The planner's cache (ground truth, compiled NLP functions) for the server's solver
    # processes and the bundle it generates; given to the planner, never set in os.environ.
    cache_dir: Path | None = None
    admin_token: str = ""
    admin_password: str = ""
    secret_key: str = ""
    # Where the study's texts live (consent, comprehension check, completion links).
    study_config: Path | None = None
    # Minutes without a request after which an active participant is abandoned.
    abandon_after_minutes: float = 30.0
    # Minutes within which an active participant still counts for assignment.
    active_cutoff_minutes: float = 30.0
    # Minutes an arrival holds a condition slot before its first answer after consent.
    reservation_minutes: float = Field(default=5.0, gt=0)
    # Session creations per minute per client address; 0 turns the limit off. Unset, it
    # is 20 in production and off in development (see ``resolved_session_rate_limit``).
    session_rate_limit: int | None = Field(default=None, ge=0)
    # Addresses (or CIDR networks) of the reverse proxies whose X-Forwarded-For is
    # believed; from anyone else the header is ignored. Comma- or space-separated.
    trusted_proxies: str = ""
    # The server holds demo views to its own clock (``off`` only for load benchmarks).
    view_clock: bool = True
    # How the participant path's statements run: compiled once and run on the driver
    # (``prepared``), or through SQLAlchemy's Connection.execute (``core``, only to measure
    # the difference; see app.services.participant.participant_store).
    participant_statements: Literal["prepared", "core"] = "prepared"
    # Largest request body accepted, in bytes; a larger one is refused with 413 unread.
    max_body_bytes: int = Field(default=64 * 1024, ge=1024)
    # Extra origins allowed to frame the participant pages, space-separated (MTurk's
    # worker sites are always in; see ``MTURK_FRAME_ANCESTORS``).
    frame_ancestors: str = ""
    log_level: str = "info"
    # The adaptive condition's live planning (docs/protocol.md, section 9): processes of
    # warm solvers, the time a demonstration may take before the pre-generated one is
    # served instead, how many candidate pairs get a REMP solve (unset: the live planner's
    # own default, planner.live.LiveSettings, which the simulation runs with too), how long
    # after the probe a solve may still start once the plan has a candidate, and the
    # planner config (unset: the active bundle's own hyperparameters).
    adaptive_workers: int = Field(default=2, ge=1)
    adaptive_budget_s: float = Field(default=1.0, gt=0)
    adaptive_candidates: int | None = Field(default=None, ge=0)
    adaptive_search_s: float = Field(default=0.15, ge=0)
    adaptive_config: Path | None = None
    # Compile REMP's NLP functions to machine code in the solver processes' background
    # (cached under var/cache/planner/nlp; planner.compiled): the same plans, faster.
    adaptive_compile: bool = True
    # Recruiting platforms' credentials, for approving, rejecting and paying bonuses
    # (``python -m app payouts``) and expiring the HIT when recruitment closes. Unset, no
    # call is made to that platform.
    mturk_access_key_id: str = ""
    mturk_secret_access_key: str = ""
    # MTurk's sandbox endpoint (sandbox participants only) instead of the live one.
    mturk_sandbox: bool = False
    # HIT ids to expire when recruitment closes, besides those seen among participants.
    mturk_hit_id: str = ""
    # The server's address as participants reach it (``https://study.example.org``): a HIT's
    # ExternalQuestion points to its /study. Unset, ``hits create`` needs ``--url``.
    public_url: str = ""
    prolific_token: str = ""
    prolific_api_url: str = "https://api.prolific.com"
    # The Prolific study bonuses are paid in, for a participant without a STUDY_ID.
    prolific_study_id: str = ""

    @property
    def is_production(self) -> bool:
        return self.env is Environment.production

    @property
    def resolved_database_url(self) -> str:
        if self.database_url:
            return self.database_url
        return f"sqlite:///{(self.var_dir / 'calib.sqlite3').as_posix()}"

    @property
    def resolved_stimuli(self) -> Path:
        return self.stimuli or self.var_dir / "stimuli.json"

    @property
    def resolved_cache_dir(self) -> Path:
        return self.cache_dir or self.var_dir / "cache" / "planner"

    @property
    def resolved_frame_ancestors(self) -> str:
        """Every origin that may frame the participant pages, for the CSP."""
        extra = [origin for origin in self.frame_ancestors.split() if origin]
        return " ".join(dict.fromkeys([*MTURK_FRAME_ANCESTORS, *extra]))

    @property
    def resolved_session_rate_limit(self) -> int:
        if self.session_rate_limit is not None:
            return self.session_rate_limit
        return DEFAULT_PRODUCTION_RATE_LIMIT if self.is_production else 0

    @property
    def has_mturk(self) -> bool:
        return bool(self.mturk_access_key_id and self.mturk_secret_access_key)

    @property
    def has_prolific(self) -> bool:
        return bool(self.prolific_token)

    @property
    def mturk_hit_ids(self) -> list[str]:
        return [h for h in self.mturk_hit_id.replace(",", " ").split() if h]

    @property
    def trusted_proxy_networks(self) -> list[IPv4Network | IPv6Network]:
        return parse_networks(self.trusted_proxies)

    @field_validator("trusted_proxies")
    @classmethod
    def _check_proxies(cls, value: str) -> str:
        parse_networks(value)
        return value

    @field_validator("prolific_api_url")
    @classmethod
    def _check_prolific_url(cls, value: str) -> str:
        if not value.startswith(("https://", "http://")):
            raise ValueError(f"CALIB_PROLIFIC_API_URL: {value!r} is not an http(s) URL")
        return value.rstrip("/")

    @field_validator("public_url")
    @classmethod
    def _check_public_url(cls, value: str) -> str:
        if value and not value.startswith(("https://", "http://")):
            raise ValueError(f"CALIB_PUBLIC_URL: {value!r} is not an http(s) URL")
        return value.rstrip("/")

    @property
    def study_url(self) -> str | None:
        """The participants' link, ``CALIB_PUBLIC_URL`` + ``/study``; None if unset."""
        return f"{self.public_url}/study" if self.public_url else None

    @field_validator("frame_ancestors")
    @classmethod
    def _check_frame_ancestors(cls, value: str) -> str:
        for origin in value.split():
            if not origin.startswith(("https://", "http://")) or any(c in origin for c in ";,'"):
                raise ValueError(f"CALIB_FRAME_ANCESTORS: {origin!r} is not an origin")
        return value

    @model_validator(mode="after")
    def _check_secrets(self) -> Settings:
        if self.is_production:
            problems = [
                problem
                for name in ("admin_token", "admin_password", "secret_key")
                if (problem := _weakness(name, getattr(self, name)))
            ]
            if not problems:
                problems = _reused_secrets(self)
            if problems:
                raise SettingsError("refusing to start in production: " + "; ".join(problems))
        return self


def _reused_secrets(settings: Settings) -> list[str]:
    """Each secret guards something else; one value for two of them makes one leak two."""
    names = ("admin_token", "admin_password", "secret_key")
    return [
        f"CALIB_{a.upper()} and CALIB_{b.upper()} must differ"
        for i, a in enumerate(names)
        for b in names[i + 1 :]
        if getattr(settings, a) == getattr(settings, b)
    ]


def parse_networks(text: str) -> list[IPv4Network | IPv6Network]:
    """``"10.0.0.1, 192.168.0.0/16"`` as networks; a bad entry raises ``ValueError`` naming it."""
    networks = []
    for item in text.replace(",", " ").split():
        try:
            networks.append(ip_network(item, strict=False))
        except ValueError:
            raise ValueError(
                f"CALIB_TRUSTED_PROXIES: {item!r} is not an IP address or network"
            ) from None
    return networks


def _weakness(name: str, value: str) -> str | None:
    variable = f"CALIB_{name.upper()}"
    if not value:
        return f"{variable} is not set"
    if value.lower() in WEAK_SECRETS:
        return f"{variable} is a well-known default value"
    if len(value) < MIN_SECRET_LENGTH[name]:
        return f"{variable} must be at least {MIN_SECRET_LENGTH[name]} characters long"
    if len(set(value)) < 6:
        return f"{variable} has too few distinct characters"
    return None


def ensure_development_secrets(settings: Settings) -> dict[str, str]:
    """Fill in the development secrets that are not configured, from ``var/secrets.json``.

    The file is written once (atomically, so concurrent starts agree) before any
    worker starts; every later start and every worker reads the same values.
    Returns the secrets that came from the file, for printing.
    """
    if settings.is_production:
        return {}
    path = settings.var_dir / "secrets.json"
    stored: dict[str, Any] = {}
    if path.exists():
        stored = json.loads(path.read_text())
    missing = {
        name: secrets.token_urlsafe(32 if name != "admin_password" else 12)
        for name in ("admin_token", "admin_password", "secret_key")
        if name not in stored
    }
    if missing:
        stored.update(missing)
        settings.var_dir.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(f".tmp{os.getpid()}")
        tmp.write_text(json.dumps(stored, indent=2))
        tmp.chmod(0o600)
        try:
            # link() fails if another process won the race; then use its file.
            os.link(tmp, path)
        except FileExistsError:
            stored = json.loads(path.read_text())
        finally:
            tmp.unlink()
    used = {}
    for name in ("admin_token", "admin_password", "secret_key"):
        if not getattr(settings, name):
            setattr(settings, name, stored[name])
            used[name] = stored[name]
    return used


class ServeSettings(BaseSettings):
    """Where ``python -m app serve`` listens and with how many workers: ``HOST``, ``PORT``
    and ``WORKERS``, without the ``CALIB_`` prefix, as container platforms and the
    Makefile set them. The command line's ``--host``, ``--port`` and ``--workers`` win."""

    model_config = SettingsConfigDict(extra="ignore")

    host: str = "127.0.0.1"
    port: int = Field(default=8000, ge=1, le=65535)
    workers: int = Field(default=1, ge=1)


@lru_cache
def get_settings() -> Settings:
    settings = Settings()
    ensure_development_secrets(settings)
    return settings
