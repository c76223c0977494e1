"""``python -m app serve`` as a researcher runs it: migrates, prints the links, answers."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import httpx
import pytest

from tests.support.server import PROJECT_ROOT, LiveServer


def test_serve_prints_links_and_answers(live_server: LiveServer) -> None:
    log = live_server.log()
    assert f"participant link: {live_server.base_url}/study" in log
    assert f"admin dashboard:  {live_server.base_url}/admin" in log
    if "CALIB_DATABASE_URL" not in live_server.env:
        assert (live_server.var_dir / "calib.sqlite3").exists()
    assert (live_server.var_dir / "secrets.json").exists()

    health = httpx.get(f"{live_server.base_url}/healthz")
    assert health.status_code == 200
    study = httpx.get(f"{live_server.base_url}/study")
    assert study.status_code == 200
    csp = study.headers["content-security-policy"]
    assert "script-src 'self'" in csp
    # Live workers see HITs in a frame of worker.mturk.com; the sandbox and the
    # requester's preview frame it from their own sites; nothing else may.
    ancestors = csp.split("frame-ancestors", 1)[1].split(";")[0].split()
    assert ancestors == [
        "'self'",
        "https://worker.mturk.com",
        "https://workersandbox.mturk.com",
        "https://www.mturk.com",
    ]
    css = httpx.get(f"{live_server.base_url}/static/css/study.css")
    assert css.status_code == 200 and "text/css" in css.headers["content-type"]


def test_the_access_log_holds_no_worker_id(tmp_path: Path, stimulus_bundle: Path) -> None:
    server = LiveServer(
        var_dir=tmp_path / "var",
        env={"CALIB_LOG_LEVEL": "info", "CALIB_STIMULI": str(stimulus_bundle)},
    )
    server.start()
    try:
        query = "workerId=AWORKER7731&assignmentId=ASSIGN5522&hitId=HIT9&turkSubmitTo=x"
        assert httpx.get(f"{server.base_url}/study?{query}").status_code == 200
        prolific = "PROLIFIC_PID=PPID4410&STUDY_ID=S1&SESSION_ID=SESS8"
        assert httpx.get(f"{server.base_url}/study?{prolific}").status_code == 200
        body = {
            "worker_id": "AWORKER7731",
            "assignment_id": "ASSIGN5522",
            "hit_id": "HIT9",
            "source": "mturk",
            "mode": "live",
            "consent": True,
        }
        assert httpx.post(f"{server.base_url}/api/sessions", json=body).status_code == 201
    finally:
        server.stop()
    log = server.log()
    # The requests were logged, without the values of their queries.
    assert '"GET /study?workerId=-&assignmentId=-&hitId=-&turkSubmitTo=- HTTP/1.1" 200' in log
    assert "POST /api/sessions" in log
    for value in ("AWORKER7731", "ASSIGN5522", "PPID4410", "SESS8"):
        assert value not in log
    secrets = json.loads((server.var_dir / "secrets.json").read_text())
    assert secrets["secret_key"] not in log


@pytest.mark.parametrize(
    ("env", "named"),
    [
        ({"PORT": "eighty"}, "port"),
        ({"PORT": "70000"}, "port"),
        ({"WORKERS": "0"}, "workers"),
    ],
)
def test_a_bad_listen_setting_is_refused_by_its_name_before_anything_runs(
    tmp_path: Path, env: dict[str, str], named: str
) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "app", "serve"],
        cwd=PROJECT_ROOT,
        env={**os.environ, "CALIB_VAR_DIR": str(tmp_path / "var"), **env},
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode != 0
    assert "calib: invalid settings" in proc.stderr and named in proc.stderr
    assert "Traceback" not in proc.stderr
    assert not (tmp_path / "var" / "calib.sqlite3").exists()  # nothing migrated


def test_the_command_line_refuses_a_port_out_of_range(tmp_path: Path) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "app", "serve", "--port", "0"],
        cwd=PROJECT_ROOT,
        env={**os.environ, "CALIB_VAR_DIR": str(tmp_path / "var")},
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode != 0 and "--port: expected 1-65535, got 0" in proc.stderr
    assert not (tmp_path / "var" / "calib.sqlite3").exists()
