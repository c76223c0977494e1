"""What to do when a test's outside requirement (a browser, a database server) is missing.

Outside CI such a test is skipped with the reason; in CI (CI=true) nothing may be
skipped, so the test fails and names what is missing.
"""

from __future__ import annotations

import importlib
import os
from typing import Any

import pytest


def in_ci() -> bool:
    return os.environ.get("CI", "").lower() in {"1", "true", "yes"}


def unavailable(reason: str) -> None:
    if in_ci():
        pytest.fail(f"required in CI but unavailable: {reason}", pytrace=False)
    pytest.skip(reason)


def require_module(name: str) -> Any:
    """``name`` imported; when it is not installed, as :func:`unavailable` says (a failure
    in CI, where ``make test`` installs it with the test extra; a skip elsewhere)."""
    try:
        return importlib.import_module(name)
    except ImportError:
        unavailable(f"Python package {name!r} is not installed (pip install -e '.[test]')")
        raise
