"""SIGTERM, as a process manager sends it (to the server's process alone, not its group),
stops the server and every process it started: the solver pool of the adaptive condition,
the forkserver and the resource tracker; once warm and during the warm-up too."""

from __future__ import annotations

import json
import signal
import time
from collections.abc import Callable
from pathlib import Path

import pytest

from app.services.study.study_config import DEFAULT_STUDY_CONFIG
from tests.support.server import LiveServer

LIVE_CONFIG = Path(__file__).resolve().parents[1] / "support" / "adaptive-config.json"


def adaptive_server(stimulus_bundle: Path, tmp_path: Path, workers: int) -> LiveServer:
    config = json.loads(DEFAULT_STUDY_CONFIG.read_text())
    config["conditions"] = ["belief", "adaptive"]
    study = tmp_path / "study.json"
    study.write_text(json.dumps(config))
    return LiveServer(
        var_dir=tmp_path / "var",
        env={
            "CALIB_STIMULI": str(stimulus_bundle),
            "CALIB_STUDY_CONFIG": str(study),
            "CALIB_ADAPTIVE_CONFIG": str(LIVE_CONFIG),
            "CALIB_ADAPTIVE_WORKERS": "2",
            "CALIB_LOG_LEVEL": "info",
        },
        workers=workers,
    )


def wait_for(condition: Callable[[], bool], timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        assert time.monotonic() < deadline, what
        time.sleep(0.1)


def terminate_and_check(server: LiveServer, within_s: float) -> None:
    """SIGTERM to the server's process only; it exits within ``within_s`` and leaves no
    process of its group behind."""
    assert server.process is not None
    started = [cmd for _, cmd in server.group()]
    t0 = time.monotonic()
    server.process.send_signal(signal.SIGTERM)
    try:
        server.process.wait(timeout=within_s)
    except Exception:
        left = server.group()
        server.kill()
        raise AssertionError(f"the server did not exit within {within_s} s: {left}") from None
    seconds = time.monotonic() - t0
    try:
        # (What the server stopped may take a moment to be reaped by its parent.)
        wait_for(lambda: not server.group(), 5.0, "processes left running")
    except AssertionError:
        left = server.group()
        server.kill()
        raise AssertionError(
            f"left running after the server exited in {seconds:.1f} s: {left}\n"
            f"(of those it had started: {started})"
        ) from None


@pytest.mark.parametrize("workers", [1, 2])
def test_sigterm_stops_every_process_the_warm_server_started(
    stimulus_bundle: Path, tmp_path: Path, workers: int
) -> None:
    server = adaptive_server(stimulus_bundle, tmp_path, workers)
    server.start(timeout=600)
    try:
        assert "live planners ready" in server.log()
        # the server (and its supervisor), the forkserver, the resource tracker, the pool
        assert len(server.group()) >= 3 + workers
        terminate_and_check(server, within_s=15)
    finally:
        server.kill()


def test_sigterm_during_the_warm_up_stops_the_server_at_once(
    stimulus_bundle: Path, tmp_path: Path
) -> None:
    server = adaptive_server(stimulus_bundle, tmp_path, 1)
    server.start(wait=False)
    try:
        wait_for(
            lambda: "building the live planners" in server.log(),
            120,
            f"the warm-up did not start:\n{server.log()}",
        )
        assert "live planners ready" not in server.log()
        terminate_and_check(server, within_s=5)
        assert "live planners ready" not in server.log()
    finally:
        server.kill()


def test_a_killed_servers_solver_processes_end_themselves(
    stimulus_bundle: Path, tmp_path: Path
) -> None:
    # SIGKILL (a crash, the kernel's OOM killer): the server cannot stop its pool, whose
    # processes see it gone and end, and the forkserver and resource tracker with them.
    server = adaptive_server(stimulus_bundle, tmp_path, 1)
    server.start(timeout=600)
    try:
        assert server.process is not None
        assert len(server.group()) >= 4
        server.process.send_signal(signal.SIGKILL)
        server.process.wait(timeout=5)
        wait_for(lambda: not server.group(), 10.0, f"left running: {server.group()}")
    finally:
        server.kill()
