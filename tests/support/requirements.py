"""What to do when a test's outside requirement (a browser, a database server) is missing.

Outside CI such a test is skipped with the reason; in CI (CI=true) nothing may be
skipped, so the test fails and names what is missing.
"""

from __future__ import annotations

import os

import pytest


def in_ci() -> bool:
    return os.environ.get("CI", "").lower() in {"1", "true", "yes"}


def unavailable(reason: str) -> None:
    if in_ci():
        pytest.fail(f"required in CI but unavailable: {reason}", pytrace=False)
    pytest.skip(reason)
