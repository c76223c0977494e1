"""The adaptive condition (docs/protocol.md, section 9): probe steps, demonstrations
planned live by the real solver from each participant's own probes, the fallback, and
the step rules for the probe steps; on SQLite and PostgreSQL."""

from __future__ import annotations

import json
from collections.abc import Iterator
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import select, update
from sqlalchemy.orm import Session

from app.db import build_engine
from app.models import PlannedDemo, Probe
from app.participant_client import Identity, RobotContext, drive, take_study
from app.services.study.study_config import DEFAULT_STUDY_CONFIG
from tests.support.participant import BotPolicy, client_for, prepared_settings

LIVE_CONFIG = Path(__file__).resolve().parents[1] / "support" / "adaptive-config.json"
PLANNED_ROBOTS = ("A", "B")  # the live config plans these; C always falls back


def study_config(tmp_path: Path, **changes: Any) -> Path:
    data = json.loads(DEFAULT_STUDY_CONFIG.read_text())
    data.update(changes)
    path = tmp_path / "study_config.json"
    path.write_text(json.dumps(data))
    return path


@pytest.fixture
def adaptive_settings(database_url: str, tmp_path: Path, stimulus_bundle: Path) -> Any:
    def make(**overrides: Any) -> Any:
        conditions = overrides.pop("conditions", ["adaptive"])
        probes = overrides.pop("probes", False)
        return prepared_settings(
            database_url,
            tmp_path / "var",
            stimulus_bundle,
            study_config=study_config(tmp_path, conditions=conditions, probes=probes),
            adaptive_config=LIVE_CONFIG,
            adaptive_budget_s=overrides.pop("adaptive_budget_s", 20.0),
            **overrides,
        )

    return make


@pytest.fixture
def client(adaptive_settings: Any) -> Iterator[TestClient]:
    with client_for(adaptive_settings()) as client:
        yield client


class Prober(BotPolicy):
    """A bot whose probes mark a fixed share of the points (its estimate as the base's)."""

    def __init__(self, share: float) -> None:
        super().__init__()
        self.share = share

    def probe(self, robot: RobotContext, t: int) -> list[int]:
        points = robot.points
        return [p["index"] for p in points[: round(self.share * len(points))]]


def walk(client: TestClient, worker: str, policy: Any, until: str = "done") -> Any:
    identity = Identity(worker, f"{worker}-A", source="direct", mode="live")
    return drive(take_study(identity, policy, until=until), client)


def rows(database_url: str, model: Any) -> list[Any]:
    engine = build_engine(database_url)
    try:
        with Session(engine) as session:
            return list(session.scalars(select(model).order_by(model.id)))
    finally:
        engine.dispose()


def test_an_adaptive_participant_gets_probes_and_demos_planned_from_them(
    client: TestClient, database_url: str
) -> None:
    few, many = walk(client, "W-few", Prober(0.0)), walk(client, "W-many", Prober(1.0))
    for done in (few, many):
        assert done.session["condition"] == "adaptive"
        assert done.completion is not None
        assert done.session["step"]["total"] == 1 + 3 * 10 + 2  # T = 4: 2T + 2 per robot
    planned = rows(database_url, PlannedDemo)
    probes = rows(database_url, Probe)
    n_points = sum(len(r.points) for r in few.robots.values() if r.name)
    assert len(probes) == 2 * 3 * n_points  # 2 people x 3 probes per robot
    assert len(planned) == 2 * 3 * 3
    by = {(p.participant_id, p.robot, p.demo_index): p for p in planned}
    first, second = sorted({p.participant_id for p in planned})
    for robot in PLANNED_ROBOTS:
        for t in (1, 2, 3):
            for pid in (first, second):
                row = by[(pid, robot, t)]
                assert row.status in ("planned", "fallback")
                assert row.config_hash and row.belief and row.belief["fitted"]
                if row.status == "planned":
                    assert row.checks["passed"] and row.demo["frames"]
                    assert row.solver_status and row.seconds > 0
    for t in (1, 2, 3):
        assert by[(first, "C", t)].fallback and "no live planner" in by[(first, "C", t)].reason
    # One probe after one demonstration cannot tell gamma apart (the thresholded belief is
    # {d < d0} whatever gamma is): both fits are the planner's. After three probes the
    # two probers' fitted beliefs differ, and so do the demonstrations they were shown.
    for pid in (first, second):
        assert by[(pid, "A", 1)].belief["parameters"]["gamma"] == pytest.approx(300.0)
    gammas = {pid: by[(pid, "A", 3)].belief["parameters"]["gamma"] for pid in (first, second)}
    assert gammas[first] != pytest.approx(gammas[second], rel=0.05)
    shown_few = [d["ee"] for d in few.robots["A"].demos] + [d["ee"] for d in few.robots["B"].demos]
    shown_many = [d["ee"] for d in many.robots["A"].demos] + [
        d["ee"] for d in many.robots["B"].demos
    ]
    assert shown_few[0] == shown_many[0]  # belief's first demonstration for both
    assert shown_few != shown_many
    # What the page got is what was stored.
    for robot in PLANNED_ROBOTS:
        for t in (1, 2, 3):
            row = by[(first, robot, t)]
            if row.status == "planned":
                assert few.robots[robot].demos[t]["frames"] == row.demo["frames"]


def test_a_solve_that_misses_its_budget_falls_back_and_is_recorded(
    adaptive_settings: Any, database_url: str, stimulus_bundle: Path
) -> None:
    from app.services.study.stimuli import load_bundle

    with client_for(adaptive_settings(adaptive_budget_s=0.001)) as client:
        done = walk(client, "W-late", Prober(0.5))
    assert done.completion is not None
    planned = rows(database_url, PlannedDemo)
    assert len(planned) == 9 and all(p.fallback and p.status == "fallback" for p in planned)
    assert all(p.reason for p in planned)
    assert any("budget" in p.reason for p in planned if p.robot in PLANNED_ROBOTS)
    # The participant saw the bundle's belief demonstrations.
    bundle = load_bundle(stimulus_bundle)
    for name, robot in done.robots.items():
        if name is None:
            continue  # the walk's context of the steps without a robot
        belief = [d.frames for d in bundle.robots[name].demos("belief")]
        assert [d["frames"] for d in robot.demos] == belief


def _session(client: TestClient, worker: str) -> tuple[dict[str, str], dict[str, Any]]:
    body = {
        "worker_id": worker,
        "assignment_id": f"{worker}-A",
        "hit_id": "",
        "source": "direct",
        "mode": "live",
        "consent": True,
    }
    session = client.post("/api/sessions", json=body).json()
    return {"Authorization": f"Bearer {session['token']}"}, session


def test_probe_steps_keep_the_order_clock_resume_and_replay_rules(
    adaptive_settings: Any, database_url: str
) -> None:
    with client_for(adaptive_settings(view_clock=True)) as client:
        headers, session = _session(client, "W-rules")
        robot = session["robot_order"][0]
        base = f"/api/robots/{robot}"
        # Before the robot's calibration: its probe is out of order.
        early = client.post(f"{base}/probe", json={"selected": []}, headers=headers)
        assert early.status_code == 409 and early.json()["detail"]["expected"]["index"] == 0
        from tests.support.participant import CORRECT_ANSWERS

        step = client.post(
            "/api/instructions", json={"answers": CORRECT_ANSWERS}, headers=headers
        ).json()["step"]
        assert step == {"index": 1, "total": 33, "kind": "calibration", "robot": robot, "demo": 0}
        data = client.get(f"{base}/demonstrations", headers=headers).json()
        assert [d["index"] for d in data["demos"]] == [0]  # only the step's demonstration
        demo = data["demos"][0]
        full = {"demo_index": 0, "duration_ms": demo["duration_s"] * 1000}
        # The view clock: too soon on the server's clock.
        soon = client.post(f"{base}/views", json=full, headers=headers)
        assert soon.status_code == 409 and soon.json()["detail"]["message"] == "too_soon"
        # A demonstration whose step is ahead is out of order.
        ahead = client.post(
            f"{base}/views", json={"demo_index": 1, "duration_ms": 99999}, headers=headers
        )
        assert ahead.status_code == 409 and ahead.json()["detail"]["message"] != "too_soon"
        # The estimate is out of order during the calibration.
        early = client.post(f"{base}/estimate", json={"selected": []}, headers=headers)
        assert early.status_code == 409

    # The rest without the clock: the same database, a server of its own.
    with client_for(adaptive_settings()) as client:
        headers, session = _session(client, "W-rules")  # resumes
        assert session["step"]["index"] == 1 and session["step"]["kind"] == "calibration"
        assert client.post(f"{base}/views", json=full, headers=headers).status_code == 204
        step = client.get("/api/session", headers=headers).json()["step"]
        assert step == {"index": 2, "total": 33, "kind": "probe", "robot": robot, "demo": 1}
        bad = client.post(f"{base}/probe", json={"selected": [10_000]}, headers=headers)
        assert bad.status_code == 422
        answer = {"selected": [0, 2]}
        first = client.post(f"{base}/probe", json=answer, headers=headers)
        assert first.status_code == 200
        assert first.json()["step"]["kind"] == "calibration"
        assert first.json()["step"]["demo"] == 1
        again = client.post(f"{base}/probe", json=answer, headers=headers)
        assert again.status_code == 200 and again.json() == first.json()
        changed = client.post(f"{base}/probe", json={"selected": [1]}, headers=headers)
        assert changed.status_code == 409
        stored = rows(database_url, Probe)
        assert {p.probe for p in stored} == {1}
        assert len(stored) == len(client.get(f"{base}/queries", headers=headers).json()["points"])
        assert sorted(p.query_index for p in stored if p.selected) == [0, 2]
        data = client.get(f"{base}/demonstrations", headers=headers).json()
        assert [d["index"] for d in data["demos"]] == [0, 1] and data["viewed"] == [0]
        # A reload resumes at the stored step.
        assert client.get("/api/session", headers=headers).json()["step"]["index"] == 3


def _to_first_probe(client: TestClient, worker: str) -> tuple[dict[str, str], str]:
    """A new participant walked to the first probe of the first robot that is planned
    live (other robots taken first); returns the headers and that robot."""
    from tests.support.participant import CORRECT_ANSWERS

    headers, session = _session(client, worker)
    client.post("/api/instructions", json={"answers": CORRECT_ANSWERS}, headers=headers)
    order = session["robot_order"]
    robot = next(r for r in order if r in PLANNED_ROBOTS)
    for name in order[: order.index(robot)]:
        _finish_robot(client, headers, name)
    base = f"/api/robots/{robot}"
    demo = client.get(f"{base}/demonstrations", headers=headers).json()["demos"][0]
    view = {"demo_index": 0, "duration_ms": demo["duration_s"] * 1000}
    assert client.post(f"{base}/views", json=view, headers=headers).status_code == 204
    return headers, robot


def test_a_plan_left_pending_by_a_crash_is_planned_again_on_reading(
    adaptive_settings: Any, database_url: str
) -> None:
    with client_for(adaptive_settings()) as client:
        headers, robot = _to_first_probe(client, "W-crash")
        base = f"/api/robots/{robot}"
        assert client.post(f"{base}/probe", json={"selected": [1]}, headers=headers).is_success
    # The server "crashed" mid-plan: the row is pending, long ago, without a demo.
    engine = build_engine(database_url)
    with engine.begin() as db:
        db.execute(
            update(PlannedDemo)
            .where(PlannedDemo.robot == robot)
            .values(status="pending", demo=None, created_at=datetime.now(UTC) - timedelta(hours=1))
        )
    engine.dispose()
    with client_for(adaptive_settings()) as client:
        headers, _ = _session(client, "W-crash")
        data = client.get(f"{base}/demonstrations", headers=headers).json()
        assert [d["index"] for d in data["demos"]] == [0, 1]
        assert data["demos"][1]["frames"]
    (row,) = [r for r in rows(database_url, PlannedDemo) if r.robot == robot]
    assert row.status in ("planned", "fallback") and row.attempts == 2


def test_a_request_waiting_for_its_plan_holds_no_database_connection(
    adaptive_settings: Any, database_url: str
) -> None:
    """With the solver processes paused, a probe's request waits for its plan: meanwhile
    it holds none of the worker's pooled connections (50 participants waiting at once
    would otherwise use up the pool), and once the solvers go on it gets its answer."""
    import os
    import signal
    import threading
    import time

    from app.db import get_engine

    with client_for(adaptive_settings()) as client:
        headers, robot = _to_first_probe(client, "W-waits")
        base = f"/api/robots/{robot}"

        executor = client.app.state.runtime.planning.pool.executor
        assert executor is not None
        # The warm-up jobs have started every process; pause them all.
        deadline = time.monotonic() + 120
        while len(executor._processes) < 1 and time.monotonic() < deadline:  # noqa: SLF001
            time.sleep(0.05)
        pids = list(executor._processes)  # noqa: SLF001
        assert pids
        answer: dict[str, Any] = {}

        def probe() -> None:
            answer["response"] = client.post(
                f"{base}/probe", json={"selected": [1]}, headers=headers
            )

        waiting = threading.Thread(target=probe)
        engine = get_engine(adaptive_settings().resolved_database_url)
        for pid in pids:
            os.kill(pid, signal.SIGSTOP)
        try:
            waiting.start()
            deadline = time.monotonic() + 30
            while not any(r.status == "pending" for r in rows(database_url, PlannedDemo)):
                assert time.monotonic() < deadline, "the probe's pending plan was not stored"
                time.sleep(0.05)
            time.sleep(0.5)  # the request is now awaiting the paused solver
            assert waiting.is_alive()
            assert engine.pool.checkedout() == 0
            # Another participant is served meanwhile.
            other, _ = _session(client, "W-other")
            assert client.get("/api/session", headers=other).status_code == 200
        finally:
            for pid in pids:
                os.kill(pid, signal.SIGCONT)
        waiting.join(timeout=60)
        assert not waiting.is_alive()
        assert answer["response"].status_code == 200
    (row,) = [r for r in rows(database_url, PlannedDemo) if r.robot == robot]
    assert row.status in ("planned", "fallback")


def _finish_robot(client: TestClient, headers: dict[str, str], robot: str) -> None:
    """Take one robot's steps as a bot would (the view clock is off)."""
    base = f"/api/robots/{robot}"
    while True:
        step = client.get("/api/session", headers=headers).json()["step"]
        if step["robot"] != robot:
            return
        if step["kind"] == "calibration":
            data = client.get(f"{base}/demonstrations", headers=headers).json()
            demo = data["demos"][step["demo"]]
            view = {"demo_index": step["demo"], "duration_ms": demo["duration_s"] * 1000}
            client.post(f"{base}/views", json=view, headers=headers)
        elif step["kind"] in ("probe", "estimate"):
            client.post(f"{base}/{step['kind']}", json={"selected": [0]}, headers=headers)
        elif step["kind"] == "collaboration":
            game = client.get(f"{base}/game", headers=headers).json()
            while not game.get("done"):
                move = {"object_id": game["remaining"][0]}
                game = client.post(f"{base}/game/moves", json=move, headers=headers).json()
        elif step["kind"] == "survey":
            ratings = {"reachability": 4, "predictability": 4, "reliability": 4, "trust": 4}
            client.post(f"{base}/survey", json={"ratings": ratings}, headers=headers)


def test_probes_on_give_every_condition_the_probe_steps_without_planning(
    adaptive_settings: Any, database_url: str
) -> None:
    settings = adaptive_settings(conditions=["belief", "static", "traversal"], probes=True)
    with client_for(settings) as client:
        done = walk(client, "W-probed", Prober(0.2))
    assert done.session["condition"] in ("belief", "static", "traversal")
    assert done.session["step"]["total"] == 33
    assert len(rows(database_url, Probe)) == 3 * sum(
        len(r.points) for r in done.robots.values() if r.name
    )
    assert rows(database_url, PlannedDemo) == []


def test_the_default_design_has_no_probe_steps(adaptive_settings: Any) -> None:
    settings = adaptive_settings(conditions=["belief", "static", "traversal"])
    with client_for(settings) as client:
        headers, session = _session(client, "W-paper")
        assert session["step"] == {"index": 0, "total": 15, "kind": "instructions", "robot": None}
        robot = session["robot_order"][0]
        refused = client.post(f"/api/robots/{robot}/probe", json={"selected": []}, headers=headers)
        assert refused.status_code == 409


def test_exports_and_analysis_carry_the_probes_the_planned_demos_and_the_design(
    adaptive_settings: Any,
) -> None:
    import io

    import pandas as pd

    settings = adaptive_settings(conditions=["belief", "static", "traversal", "adaptive"])
    with client_for(settings) as client:
        done = walk(client, "W-export", Prober(0.5))
        admin = {"Authorization": f"Bearer {settings.admin_token}"}
        got = {}
        for table in ("probes", "planned_demos", "participants"):
            response = client.get(f"/api/admin/export?table={table}&format=csv", headers=admin)
            assert response.status_code == 200, response.text
            got[table] = pd.read_csv(io.StringIO(response.text))
        analysis = client.get("/api/admin/analysis", headers=admin).json()
    assert analysis["design"] == {
        "conditions": ["belief", "static", "traversal", "adaptive"],
        "probes": False,
    }
    condition = done.session["condition"]
    if condition == "adaptive":
        assert len(got["planned_demos"]) == 9
        assert set(got["planned_demos"]["status"]) <= {"planned", "fallback"}
        assert "adaptive" in analysis["by_condition"]
        assert "belief_vs_adaptive" in analysis["tests"]["iou"]["pairwise"]
        assert len(got["probes"]) > 0
    assert list(got["participants"]["probe_steps"]) == [3 if condition == "adaptive" else 0]


def test_power_covers_a_four_condition_design(stimulus_bundle: Path) -> None:
    from app.services.analysis.power import estimate_power
    from app.services.study.stimuli import load_bundle
    from app.vocabulary import STUDY_CONDITIONS

    result = estimate_power(load_bundle(stimulus_bundle), 6, runs=2, conditions=STUDY_CONDITIONS)
    assert result["conditions"] == list(STUDY_CONDITIONS)
    assert "iou.belief_vs_adaptive" in result["power"]
    assert "iou.traversal_vs_adaptive" in result["power"]


def test_a_pilot_in_an_adaptive_study_plans_its_adaptive_participants_demos(
    adaptive_settings: Any, database_url: str
) -> None:
    from app.models import Participant
    from app.services.analysis.pilot import run_http_pilot

    conditions = ["belief", "static", "traversal", "adaptive"]
    settings = adaptive_settings(conditions=conditions, probes=True)
    with client_for(settings) as client:
        result = run_http_pilot("", 4, seed=5, client=client)
    assert result["n_errors"] == 0, result["errors"]
    assert result["completed"] == 4
    people = rows(database_url, Participant)
    # Assigned across every condition of the study: the fewest so far first.
    assert sorted(p.condition for p in people) == sorted(conditions)
    assert all(p.mode == "debug" and p.status == "completed" for p in people)
    (adaptive,) = [p for p in people if p.condition == "adaptive"]
    planned = [r for r in rows(database_url, PlannedDemo) if r.participant_id == adaptive.id]
    assert sorted((r.robot, r.demo_index) for r in planned) == [
        (robot, t) for robot in ("A", "B", "C") for t in (1, 2, 3)
    ]
    assert all(r.status in ("planned", "fallback") for r in planned)
    assert all(r.reason for r in planned if r.fallback)
    assert any(r.status == "planned" for r in planned if r.robot in PLANNED_ROBOTS)
    assert all(r.belief and r.belief["n_probes"] == r.demo_index for r in planned if r.belief)
    probes = rows(database_url, Probe)
    # Probes on: every participant answered 3 probes per robot.
    assert {(p.participant_id, p.robot, p.probe) for p in probes} == {
        (p.id, robot, k) for p in people for robot in ("A", "B", "C") for k in (1, 2, 3)
    }
    # The simulated person's probes follow their belief: not all alike across probes.
    mine = [p for p in probes if p.participant_id == adaptive.id and p.robot == "A"]
    answered = {k: {q.query_index for q in mine if q.probe == k and q.selected} for k in (1, 2, 3)}
    assert answered[1] != answered[3] or answered[1] != answered[2]


def test_the_planned_demos_and_their_beliefs_are_the_researchers_only(
    client: TestClient, adaptive_settings: Any
) -> None:
    seen: list[str] = []
    identity = Identity("W-seen", "W-seen-A", source="direct", mode="live")
    done = drive(
        take_study(identity, Prober(0.3)),
        client,
        on_answer=lambda _call, response: seen.append(response.text),
    )
    served = "".join(seen)
    for key in ('"planned_demos"', '"fitted"', '"solver_status"', '"fallback"', '"reachable"'):
        assert key not in served, key
    pid = done.session["participant_id"]
    assert client.get(f"/api/admin/participants/{pid}").status_code == 401
    admin = {"Authorization": f"Bearer {adaptive_settings().admin_token}"}
    detail = client.get(f"/api/admin/participants/{pid}", headers=admin).json()
    for robot in detail["robots"]:
        planned = robot["planned_demos"]
        assert [d["demo_index"] for d in planned] == [1, 2, 3]
        assert [d["probe"]["probe"] for d in planned] == [1, 2, 3]
        assert all(d["demo"]["frames"] for d in planned)
        assert robot["game"]["demos"][1:] == [d["demo"] for d in planned]


def test_the_server_serves_once_every_solver_process_is_warm(adaptive_settings: Any) -> None:
    # Each solver process reports at the pool's barrier after its initializer has built
    # the planners; the server's start waits for all of them, so no early participant
    # gets a fallback because a process was still building.

    with client_for(adaptive_settings(adaptive_workers=2)) as client:
        executor = client.app.state.runtime.planning.pool.executor
        assert executor is not None
        warm = client.app.state.warm_solvers
        assert len(warm) == 2 and warm == set(executor._processes)
        assert client.get("/healthz").status_code == 200
