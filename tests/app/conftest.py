"""Fixtures of the server's tests."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from tests.app.admin_factory import session_for, settings_for, store_bundle
from tests.support.mturk import MTurkStandIn
from tests.support.prolific import ProlificStandIn


@pytest.fixture
def world(database_url: str, tmp_path: Path) -> Iterator[dict[str, Any]]:
    """A migrated database with the synthetic stimulus set stored, and a session on it."""
    settings = settings_for(database_url, tmp_path)
    session = session_for(settings)
    stimulus_set = store_bundle(session)
    yield {"settings": settings, "session": session, "set": stimulus_set}
    session.close()


@pytest.fixture
def prolific() -> Iterator[ProlificStandIn]:
    """The stand-in for Prolific's API, started."""
    server = ProlificStandIn().start()
    yield server
    server.stop()


@pytest.fixture
def mturk() -> Iterator[MTurkStandIn]:
    """The stand-in for MTurk's requester API, started."""
    server = MTurkStandIn().start()
    yield server
    server.stop()
