"""Fixtures for the planner tests: a ground-truth cache shared by the session."""

from __future__ import annotations

from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def planner_cache_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("planner-cache")


@pytest.fixture(autouse=True)
def planner_cache(planner_cache_dir: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """Every planner test reads and writes ground truth in one throwaway cache.

    Function-scoped so it runs after tests/conftest.py clears the CALIB_* variables.
    """
    monkeypatch.setenv("CALIB_CACHE_DIR", str(planner_cache_dir))
    return planner_cache_dir
