"""Fixtures for the planner tests: a ground-truth cache shared by the session."""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import pytest


@pytest.fixture(scope="session", autouse=True)
def planner_cache(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    """Every planner test reads and writes ground truth in one throwaway cache."""
    path = tmp_path_factory.mktemp("planner-cache")
    old = os.environ.get("CALIB_CACHE_DIR")
    os.environ["CALIB_CACHE_DIR"] = str(path)
    yield path
    if old is None:
        os.environ.pop("CALIB_CACHE_DIR", None)
    else:
        os.environ["CALIB_CACHE_DIR"] = old
