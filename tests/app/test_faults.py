"""A crash mid-study: SIGKILL the server while bots are answering, restart it, and check
that no acknowledged answer was lost and that every bot resumes and finishes."""

from __future__ import annotations

import threading
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import pytest
from sqlalchemy import create_engine, text

from tests.support.participant import CORRECT_ANSWERS, RATINGS
from tests.support.postgres import start_server
from tests.support.requirements import unavailable
from tests.support.server import LiveServer

N_BOTS = 8
KILL_AFTER_ACKNOWLEDGED = 120


@dataclass
class Acknowledged:
    """What the server said 2xx to, per worker: the answers it must still have."""

    estimates: dict[str, list[int]] = field(default_factory=dict)
    moves: list[tuple[str, str]] = field(default_factory=list)
    surveys: set[str] = field(default_factory=set)
    views: int = 0
    demographics: bool = False
    code: str | None = None


class CrashedServer(Exception):
    pass


class StepBot:
    """Drives the study by the step the server reports, so it can resume anywhere."""

    def __init__(self, base_url: str, worker_id: str, counter: list[int], lock: threading.Lock):
        self.base_url = base_url
        self.worker_id = worker_id
        self.ack = Acknowledged()
        self.counter = counter
        self.lock = lock
        self.headers: dict[str, str] = {}
        self.client = httpx.Client(base_url=base_url, timeout=30)

    def call(self, method: str, path: str, body: Any = None) -> Any:
        try:
            response = self.client.request(method, path, json=body, headers=self.headers)
        except httpx.HTTPError as exc:
            raise CrashedServer(str(exc)) from exc
        assert response.status_code < 400, (method, path, response.status_code, response.text)
        with self.lock:
            self.counter[0] += 1
        return response.json() if response.content else None

    def join(self) -> None:
        session = self.call(
            "POST",
            "/api/sessions",
            {
                "worker_id": self.worker_id,
                "assignment_id": f"A-{self.worker_id}",
                "hit_id": "H",
                "source": "mturk",
                "mode": "live",
                "consent": True,
            },
        )
        self.headers = {"Authorization": f"Bearer {session['token']}"}

    def advance(self) -> bool:
        """One step of the study; False once the completion code is in hand."""
        step = self.call("GET", "/api/session")["step"]
        kind, robot = step["kind"], step["robot"]
        base = f"/api/robots/{robot}"
        if kind == "instructions":
            self.call("POST", "/api/instructions", {"answers": CORRECT_ANSWERS})
        elif kind == "calibration":
            for demo in self.call("GET", f"{base}/demonstrations")["demos"]:
                self.call(
                    "POST",
                    f"{base}/views",
                    {"demo_index": demo["index"], "duration_ms": demo["duration_s"] * 1000},
                )
                self.ack.views += 1
        elif kind == "estimate":
            points = self.call("GET", f"{base}/queries")["points"]
            selected = [p["index"] for p in points if (p["index"] + len(self.worker_id)) % 2]
            self.call("POST", f"{base}/estimate", {"selected": selected})
            self.ack.estimates[robot] = selected
        elif kind == "collaboration":
            game = self.call("GET", f"{base}/game")
            obj = game["remaining"][0]
            self.call("POST", f"{base}/game/moves", {"object_id": obj})
            self.ack.moves.append((robot, obj))
        elif kind == "survey":
            self.call("POST", f"{base}/survey", {"ratings": RATINGS})
            self.ack.surveys.add(robot)
        elif kind == "demographics":
            self.call("POST", "/api/demographics", {"age": 40, "gender": None, "feedback": None})
            self.ack.demographics = True
        elif kind == "done":
            self.ack.code = self.call("POST", "/api/complete")["completion_code"]
            return False
        return True


def _run(bot: StepBot, restarted: threading.Event, errors: list[str]) -> None:
    try:
        while True:
            try:
                if not bot.headers:
                    bot.join()
                while bot.advance():
                    pass
                return
            except CrashedServer:
                # As the page would: wait, then come back with the same worker and assignment.
                restarted.wait(timeout=180)
                bot.client = httpx.Client(base_url=bot.base_url, timeout=30)
                bot.join()
    except Exception as exc:  # reported by the test, with the worker that met it
        errors.append(f"{bot.worker_id}: {exc!r}")


def test_sigkill_mid_study_loses_no_acknowledged_answer(
    database_url: str, tmp_path: Path, stimulus_bundle: Path
) -> None:
    server = LiveServer(
        var_dir=tmp_path / "var",
        workers=1,
        env={
            "CALIB_DATABASE_URL": database_url,
            "CALIB_STIMULI": str(stimulus_bundle),
            # The bots report each demo as soon as it is shown.
            "CALIB_VIEW_CLOCK": "off",
        },
    )
    server.start()
    counter, lock = [0], threading.Lock()
    restarted = threading.Event()
    errors: list[str] = []
    bots = [StepBot(server.base_url, f"CRASH{i}", counter, lock) for i in range(N_BOTS)]
    threads = [threading.Thread(target=_run, args=(bot, restarted, errors)) for bot in bots]
    try:
        for thread in threads:
            thread.start()
        while counter[0] < KILL_AFTER_ACKNOWLEDGED and any(t.is_alive() for t in threads):
            threading.Event().wait(0.01)
        server.kill()
        at_kill = {bot.worker_id: _copy(bot.ack) for bot in bots}
        _assert_stored(database_url, at_kill)
        server.start()
        restarted.set()
        for thread in threads:
            thread.join(timeout=300)
    finally:
        restarted.set()
        server.stop()
    assert not errors, errors
    assert all(bot.ack.code for bot in bots), [bot.worker_id for bot in bots if not bot.ack.code]
    _assert_stored(database_url, {bot.worker_id: bot.ack for bot in bots}, complete=True)


def _copy(ack: Acknowledged) -> Acknowledged:
    return Acknowledged(
        estimates=dict(ack.estimates),
        moves=list(ack.moves),
        surveys=set(ack.surveys),
        views=ack.views,
        demographics=ack.demographics,
        code=ack.code,
    )


def _assert_stored(database_url: str, acked: dict[str, Acknowledged], complete: bool = False):
    engine = create_engine(database_url)
    try:
        with engine.connect() as db:
            ids = dict(
                db.execute(
                    text("SELECT worker_id, id FROM participant WHERE worker_id LIKE 'CRASH%'")
                )
                .tuples()
                .all()
            )
            estimates: dict[tuple[int, str], list[int]] = defaultdict(list)
            for pid, robot, index in db.execute(
                text("SELECT participant_id, robot, query_index FROM estimate WHERE selected")
            ):
                estimates[(pid, robot)].append(index)
            moves: dict[int, list[tuple[str, str]]] = defaultdict(list)
            for pid, robot, obj in db.execute(
                text("SELECT participant_id, robot, human_object FROM game_move ORDER BY id")
            ):
                moves[pid].append((robot, obj))
            surveys: dict[int, set[str]] = defaultdict(set)
            for pid, robot in db.execute(text("SELECT DISTINCT participant_id, robot FROM rating")):
                surveys[pid].add(robot)
            views = dict(
                db.execute(text("SELECT participant_id, count(*) FROM demo_view GROUP BY 1")).all()
            )
            demographics = {
                row[0] for row in db.execute(text("SELECT participant_id FROM demographics"))
            }
            statuses = dict(db.execute(text("SELECT id, status FROM participant")).all())
    finally:
        engine.dispose()
    for worker, ack in acked.items():
        if not (ack.estimates or ack.moves or ack.views):
            continue
        pid = ids[worker]
        for robot, selected in ack.estimates.items():
            assert sorted(estimates[(pid, robot)]) == sorted(selected), (worker, robot)
        # Every acknowledged move is stored (a replayed move is stored once).
        assert [m for m in ack.moves if m not in moves[pid]] == [], worker
        assert ack.surveys <= surveys[pid], worker
        assert views.get(pid, 0) >= ack.views, worker
        assert (pid in demographics) >= ack.demographics, worker
        if complete:
            assert statuses[pid] == "completed", worker


@pytest.mark.postgres
def test_a_database_outage_is_a_503_with_retry_after_and_the_study_resumes(
    tmp_path: Path, stimulus_bundle: Path
) -> None:
    """PostgreSQL stopped under a running server: every participant route answers 503
    ``{"detail": "unavailable"}`` with Retry-After, never a 500; once it is back the same
    participant goes on where they were."""
    try:
        database = start_server()
    except LookupError as exc:
        unavailable(str(exc))
    url = database.create_database()
    server = LiveServer(
        var_dir=tmp_path / "var",
        workers=1,
        env={
            "CALIB_DATABASE_URL": url,
            "CALIB_STIMULI": str(stimulus_bundle),
            "CALIB_VIEW_CLOCK": "off",  # the bot reports each demo as soon as it is shown
        },
    )
    server.start()
    try:
        bot = StepBot(server.base_url, "OUTAGE1", [0], threading.Lock())
        bot.join()
        before = bot.call("GET", "/api/session")
        robot = bot.call("GET", "/api/session")["robot_order"][0]
        database.pause()
        calls = [
            ("GET", "/api/session", None),
            ("GET", "/api/instructions", None),
            ("POST", "/api/instructions", {"answers": CORRECT_ANSWERS}),
            ("GET", f"/api/robots/{robot}/demonstrations", None),
            ("POST", "/api/events", {"kind": "page_hidden"}),
            (
                "POST",
                "/api/sessions",
                {
                    "worker_id": "OUTAGE2",
                    "assignment_id": "A-OUTAGE2",
                    "hit_id": "H",
                    "source": "mturk",
                    "mode": "live",
                    "consent": True,
                },
            ),
        ]
        for method, path, body in calls:
            response = bot.client.request(method, path, json=body, headers=bot.headers)
            assert response.status_code == 503, (method, path, response.status_code, response.text)
            assert response.json() == {"detail": "unavailable"}
            assert int(response.headers["retry-after"]) > 0
        assert "Traceback" not in server.log_path.read_text()
        database.resume()
        for _ in range(20):  # the pool's dead connections are dropped and replaced
            again = bot.client.get("/api/session", headers=bot.headers)
            if again.status_code == 200:
                break
            assert again.status_code == 503, again.text
            threading.Event().wait(0.5)
        assert again.status_code == 200
        assert again.json()["step"] == before["step"]
        bot.ack = Acknowledged()
        while bot.advance():  # and finishes the study
            pass
        assert bot.ack.code
    finally:
        server.stop()
        database.stop()
