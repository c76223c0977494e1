"""The researcher's field checks: step timings (the steps export, the participant page),
quality flags tripped by bots built for each one, the participants list filtered and
sorted by them (a fixed number of queries a page), and the live monitor."""

from __future__ import annotations

import csv
import io
import zipfile
from collections.abc import Iterator, Mapping, Sequence
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import Engine, event, select
from sqlalchemy.orm import Session

from app import models
from app.db import build_engine
from app.main import create_app
from app.participant_client import RobotContext, Walk, drive, take_study
from app.services.review.quality import hidden_seconds, step_times
from app.services.study.study_config import load_study_config
from tests.app.admin_factory import AUTH as FACTORY_AUTH
from tests.app.admin_factory import (
    BEST_GAME,
    RATINGS,
    SLOW_GAME,
    RobotAnswers,
    add_participant,
    reachable_queries,
)
from tests.support.participant import (
    CORRECT_ANSWERS,
    Bot,
    BotPolicy,
    client_for,
    prepared_settings,
)

AUTH = {"Authorization": "Bearer admin-token-0123456789-abcdefghijklmnop"}
WRONG_ANSWERS = {
    q["id"]: next(c for c in q["choices"] if c != q["answer"])
    for q in load_study_config(None).data["comprehension"]
}


class Policy(BotPolicy):
    """The tests' participant with one habit of its own."""

    def __init__(
        self,
        wrong_attempts: int = 0,
        select: str = "third",
        ratings: Mapping[str, int] | None = None,
    ) -> None:
        super().__init__()
        self.wrong_left = wrong_attempts
        self.select = select
        self.rated = dict(ratings or {})

    def answers(self, questions: Any, wrong: Any) -> dict[str, str]:
        if self.wrong_left > 0:
            self.wrong_left -= 1
            return dict(WRONG_ANSWERS)
        return dict(CORRECT_ANSWERS)

    def estimate(self, robot: RobotContext) -> list[int]:
        if self.select == "all":
            return [p["index"] for p in robot.points]
        if self.select == "none":
            return []
        return super().estimate(robot)

    def ratings(self, robot: RobotContext) -> dict[str, int]:
        return self.rated or super().ratings(robot)


@pytest.fixture
def client(database_url: str, tmp_path: Path, stimulus_bundle: Path) -> Iterator[TestClient]:
    settings = prepared_settings(database_url, tmp_path / "var", stimulus_bundle)
    with client_for(settings) as test_client:
        test_client.engine = build_engine(database_url)  # type: ignore[attr-defined]
        test_client.settings = settings  # type: ignore[attr-defined]
        yield test_client
        test_client.engine.dispose()  # type: ignore[attr-defined]


def walk(
    client: TestClient, worker: str, policy: Policy | None = None, until: str = "done"
) -> Walk:
    bot = Bot(client, worker)
    return drive(take_study(bot.identity(), policy or Policy(), until), client)


def _engine(client: TestClient) -> Engine:
    return client.engine  # type: ignore[attr-defined,no-any-return]


def _participant(session: Session, public_id: str) -> models.Participant:
    return session.scalars(
        select(models.Participant).where(models.Participant.public_id == public_id)
    ).one()


def calm(client: TestClient, public_id: str, minutes: float = 20.0, games: bool = True) -> None:
    """Back-date a bot's arrival by ``minutes`` and, with ``games``, stretch each game's
    first move 30 s back: a participant who took their time."""
    with Session(_engine(client)) as session:
        p = _participant(session, public_id)
        p.consent_at = p.consent_at - timedelta(minutes=minutes)
        p.created_at = p.created_at - timedelta(minutes=minutes)
        if games:
            for move in session.scalars(
                select(models.GameMove).where(
                    models.GameMove.participant_id == p.id, models.GameMove.round == 1
                )
            ):
                move.created_at = move.created_at - timedelta(seconds=30)
        session.commit()


def backdate_last_event(client: TestClient, public_id: str, kind: str, seconds: float) -> None:
    with Session(_engine(client)) as session:
        p = _participant(session, public_id)
        row = session.scalars(
            select(models.Event)
            .where(models.Event.participant_id == p.id, models.Event.kind == kind)
            .order_by(models.Event.id.desc())
        ).first()
        assert row is not None
        row.created_at = row.created_at - timedelta(seconds=seconds)
        session.commit()


def hide_for(client: TestClient, bot_token: str, public_id: str, seconds: float) -> None:
    """The page hidden for ``seconds`` at the participant's current step."""
    headers = {"Authorization": f"Bearer {bot_token}"}
    hidden = {"kind": "page_hidden", "data": {}}
    assert client.post("/api/events", json=hidden, headers=headers).status_code == 204
    backdate_last_event(client, public_id, "page_hidden", seconds)
    visible = {"kind": "page_visible", "data": {}}
    assert client.post("/api/events", json=visible, headers=headers).status_code == 204


def listing(client: TestClient, query: str = "") -> dict[str, Any]:
    response = client.get(f"/api/admin/participants?per_page=200&{query}", headers=AUTH)
    assert response.status_code == 200, response.text
    return response.json()  # type: ignore[no-any-return]


# -- quality flags --------------------------------------------------------------------------


def test_bots_built_to_trip_each_flag_trip_that_flag_alone(client: TestClient) -> None:
    people: dict[str, str] = {}

    # A careful participant: took 20 minutes, games over half a minute, and hid the page
    # for a minute during the instructions (which is not a demonstration).
    careful = walk(client, "Q-clean", until="instructions")
    pid = careful.session["participant_id"]
    hide_for(client, careful.session["token"], pid, 60)
    walk(client, "Q-clean")
    calm(client, pid)
    people["clean"] = pid

    speeder = walk(client, "Q-speeder")
    calm(client, speeder.session["participant_id"], minutes=0)
    people["speeder"] = speeder.session["participant_id"]

    # Three failed attempts flag; two do not.
    for worker, wrong in (("Q-quiz", 3), ("Q-quiz-ok", 2)):
        done = walk(client, worker, Policy(wrong_attempts=wrong))
        assert done.instruction_attempts == wrong + 1
        calm(client, done.session["participant_id"])
        people[worker] = done.session["participant_id"]

    # Hidden twice during the first calibration step: 6 s + 6 s, more than 10 s in all.
    hider = walk(client, "Q-hidden", until="calibration")
    assert hider.session["step"]["kind"] == "calibration"
    hpid = hider.session["participant_id"]
    hide_for(client, hider.session["token"], hpid, 6)
    hide_for(client, hider.session["token"], hpid, 6)
    walk(client, "Q-hidden")
    calm(client, hpid)
    people["hidden"] = hpid

    for worker, how in (("Q-all", "all"), ("Q-none", "none")):
        done = walk(client, worker, Policy(select=how))
        calm(client, done.session["participant_id"])
        people[worker] = done.session["participant_id"]

    flat = dict.fromkeys(RATINGS, 4)
    straight = walk(client, "Q-straight", Policy(ratings=flat))
    calm(client, straight.session["participant_id"])
    people["straightline"] = straight.session["participant_id"]

    fast = walk(client, "Q-fast")
    calm(client, fast.session["participant_id"], games=False)
    people["fast_game"] = fast.session["participant_id"]

    items = {item["id"]: item for item in listing(client)["items"]}
    flags = {name: items[pid]["flags"] for name, pid in people.items()}
    assert flags == {
        "clean": [],
        "speeder": ["speeder"],
        "Q-quiz": ["quiz_retries"],
        "Q-quiz-ok": [],
        "hidden": ["hidden_during_demos"],
        "Q-all": ["all_or_none"],
        "Q-none": ["all_or_none"],
        "straightline": ["straightline"],
        "fast_game": ["fast_game"],
    }
    clean = items[people["clean"]]
    assert clean["minutes"] == pytest.approx(20.0, abs=0.5)
    assert 0.0 <= clean["iou"] <= 1.0
    robots = client.get(f"/api/admin/participants/{people['clean']}", headers=AUTH).json()
    assert clean["reward"] == pytest.approx(sum(r["reward"] for r in robots["robots"]))
    assert clean["iou"] == pytest.approx(sum(r["iou"] for r in robots["robots"]) / 3)
    assert items[people["Q-none"]]["iou"] == 0.0

    flagged = listing(client, "flagged=true")
    assert {i["id"] for i in flagged["items"]} == {
        pid for name, pid in people.items() if flags[name]
    }
    assert flagged["total"] == 7
    assert {i["id"] for i in listing(client, "flagged=false")["items"]} == {
        people["clean"],
        people["Q-quiz-ok"],
    }

    detail = client.get(f"/api/admin/participants/{people['hidden']}", headers=AUTH).json()
    (hidden_flag,) = detail["flags"]
    assert hidden_flag["name"] == "hidden_during_demos" and "12 s" in hidden_flag["reason"]
    detail = client.get(f"/api/admin/participants/{people['Q-quiz']}", headers=AUTH).json()
    assert "3 failed comprehension attempts" in detail["flags"][0]["reason"]
    detail = client.get(f"/api/admin/participants/{people['Q-all']}", headers=AUTH).json()
    assert detail["flags"][0]["reason"].count("selected all") == 3

    # The participant page says why each flag fired.
    settings = client.settings  # type: ignore[attr-defined]
    with TestClient(create_app(settings)) as admin:
        _login(admin, settings.admin_password)
        page = admin.get(f"/admin/participants/{people['fast_game']}").text
        assert 'data-flag="fast_game"' in page and "first move to last in" in page
        clean_page = admin.get(f"/admin/participants/{people['clean']}").text
        assert 'id="flags-none"' in clean_page
        rows = admin.get("/admin/participants?flagged=true&sort=minutes&order=asc").text
        assert rows.count('<span class="flag">') == 7
        assert people["clean"] not in rows

    # The participants export: the flags, the minutes and the completion code.
    exported = client.get("/api/admin/export?table=participants", headers=AUTH)
    by_id = {r["participant_id"]: r for r in csv.DictReader(io.StringIO(exported.text))}
    assert by_id[people["fast_game"]]["flags"] == "fast_game"
    assert by_id[people["clean"]]["flags"] == ""
    assert by_id[people["clean"]]["completion_code"].startswith("CAL-")
    assert float(by_id[people["clean"]]["minutes"]) == pytest.approx(20.0, abs=0.5)


def test_the_speeder_threshold_comes_from_the_study_config(client: TestClient) -> None:
    done = walk(client, "T-fast")
    calm(client, done.session["participant_id"], minutes=2)
    assert listing(client)["items"][0]["flags"] == ["speeder"]
    with Session(_engine(client)) as session:
        study = session.get(models.Study, 1)
        assert study is not None
        study.config = {**study.config, "quality": {"min_minutes": 1}}
        session.commit()
    assert listing(client)["items"][0]["flags"] == []


def _login(client: TestClient, password: str) -> None:
    page = client.get("/admin/login")
    token = page.text.split('name="csrf" value="')[1].split('"')[0]
    logged = client.post(
        "/admin/login",
        data={"password": password, "csrf": token, "next": "/admin"},
        follow_redirects=False,
    )
    assert logged.status_code == 303


# -- step timings ---------------------------------------------------------------------------


def _set_step_times(
    client: TestClient, public_id: str, start: datetime, gaps: Sequence[float]
) -> None:
    """Consent at ``start``, then each step change ``gaps[i]`` seconds after the last."""
    with Session(_engine(client)) as session:
        p = _participant(session, public_id)
        p.consent_at = start
        at = start
        changes = session.scalars(
            select(models.Event)
            .where(models.Event.participant_id == p.id, models.Event.kind == "step")
            .order_by(models.Event.id)
        ).all()
        assert len(changes) == len(gaps)
        for change, gap in zip(changes, gaps, strict=True):
            at = at + timedelta(seconds=gap)
            change.created_at = at
        session.commit()


def test_the_steps_export_times_every_step_reached(client: TestClient) -> None:
    done = walk(client, "S-done")
    partial = walk(client, "S-partial", until="collaboration")
    start = datetime(2026, 3, 1, 12, 0, tzinfo=UTC)
    gaps = [30.0 + i for i in range(14)]
    _set_step_times(client, done.session["participant_id"], start, gaps)
    _set_step_times(client, partial.session["participant_id"], start, [5.0, 60.0, 90.0])

    response = client.get("/api/admin/export?table=steps", headers=AUTH)
    assert response.status_code == 200
    rows = list(csv.DictReader(io.StringIO(response.text)))
    assert list(rows[0]) == [
        "participant_id",
        "index",
        "kind",
        "robot",
        "started_at",
        "finished_at",
        "seconds",
    ]
    mine = [r for r in rows if r["participant_id"] == done.session["participant_id"]]
    assert [int(r["index"]) for r in mine] == list(range(15))
    order = done.session["robot_order"]
    assert [r["kind"] for r in mine[:5]] == [
        "instructions",
        "calibration",
        "estimate",
        "collaboration",
        "survey",
    ]
    assert [r["robot"] for r in mine[1:13]] == [r for r in order for _ in range(4)]
    assert mine[0]["robot"] == "" and mine[0]["started_at"] == start.isoformat()
    assert [float(r["seconds"]) for r in mine[:14]] == gaps
    for before, after in zip(mine, mine[1:], strict=False):
        assert before["finished_at"] == after["started_at"]
    assert (
        mine[14]["kind"] == "done" and mine[14]["finished_at"] == "" and mine[14]["seconds"] == ""
    )

    theirs = [r for r in rows if r["participant_id"] == partial.session["participant_id"]]
    assert [(r["kind"], r["seconds"]) for r in theirs] == [
        ("instructions", "5.0"),
        ("calibration", "60.0"),
        ("estimate", "90.0"),
        ("collaboration", ""),
    ]
    as_json = client.get("/api/admin/export?table=steps&format=json", headers=AUTH).json()
    assert len(as_json) == len(rows) and as_json[-1]["seconds"] is None

    detail = client.get(
        f"/api/admin/participants/{partial.session['participant_id']}", headers=AUTH
    ).json()
    assert [s["seconds"] for s in detail["steps"]] == [5.0, 60.0, 90.0, None]
    dictionary = client.get("/api/admin/export/dictionary", headers=AUTH).json()
    assert [c["name"] for c in dictionary["steps"]["columns"]] == list(rows[0])
    flags_doc = next(c for c in dictionary["participants"]["columns"] if c["name"] == "flags")[
        "description"
    ]
    for name in ("speeder", "quiz_retries", "hidden_during_demos", "all_or_none"):
        assert name in flags_doc
    assert "straightline" in flags_doc and "fast_game" in flags_doc
    archive = zipfile.ZipFile(
        io.BytesIO(client.get("/api/admin/export/archive", headers=AUTH).content)
    )
    readme = archive.read("README.md").decode()
    assert "## steps" in readme and "## Quality flags" in readme and "| `fast_game` |" in readme
    archived = list(csv.DictReader(io.StringIO(archive.read("steps.csv").decode())))
    assert archived == rows


# -- the list: filters, sorting, queries ----------------------------------------------------


def test_the_list_sorts_by_minutes_iou_and_reward(world: dict[str, Any]) -> None:
    session, stimulus_set = world["session"], world["set"]
    truth = {r: reachable_queries(stimulus_set, r) for r in "ABC"}
    made = {}
    for name, share, minutes, game in (
        ("low", 0.0, 30.0, SLOW_GAME),
        ("high", 1.0, 9.0, BEST_GAME),
        ("mid", 0.5, 14.0, BEST_GAME),
    ):
        robots = {
            r: RobotAnswers(
                selected=truth[r][: round(share * len(truth[r]))], moves=game, ratings=RATINGS
            )
            for r in "ABC"
        }
        made[name] = add_participant(
            session, stimulus_set, robots=robots, minutes=minutes
        ).public_id
    made["none"] = add_participant(
        session, stimulus_set, status="active", robots={"A": RobotAnswers()}, minutes=3.0
    ).public_id
    with TestClient(create_app(world["settings"])) as client:

        def order(query: str) -> list[str]:
            response = client.get(f"/api/admin/participants?{query}", headers=FACTORY_AUTH)
            assert response.status_code == 200, response.text
            names = {v: k for k, v in made.items()}
            return [names[i["id"]] for i in response.json()["items"]]

        assert order("sort=iou&order=desc") == ["high", "mid", "low", "none"]
        assert order("sort=iou&order=asc") == ["low", "mid", "high", "none"]  # missing last
        assert order("sort=minutes") == ["low", "mid", "high", "none"]
        assert order("sort=minutes&order=asc") == ["none", "high", "mid", "low"]
        assert order("sort=reward&order=desc")[:2] in (["high", "mid"], ["mid", "high"])
        assert order("sort=reward&order=desc")[2:] == ["low", "none"]
        assert order("") == ["none", "high", "mid", "low"]  # newest first, as before
        assert order("sort=created&order=asc") == ["low", "mid", "high", "none"]
        assert order("sort=iou&per_page=2&page=2") == ["low", "none"]
        items = client.get("/api/admin/participants?sort=iou", headers=FACTORY_AUTH).json()
        high = items["items"][0]
        assert high["iou"] == 1.0 and high["reward"] == 6.0
        # The factory stores a game's moves at once: a game over in no time.
        assert high["flags"] == ["fast_game"]
        assert high["minutes"] == pytest.approx(9.0, abs=0.1)
        for bad in ("sort=age", "order=up", "flagged=maybe"):
            assert (
                client.get(f"/api/admin/participants?{bad}", headers=FACTORY_AUTH).status_code
                == 422
            )


@pytest.mark.parametrize("query", ["", "flagged=true", "sort=reward&order=asc"])
def test_a_page_of_participants_costs_the_same_queries_for_10_or_60(
    world: dict[str, Any], query: str
) -> None:
    session, stimulus_set = world["session"], world["set"]
    robots = {r: RobotAnswers(selected=[0, 1], moves=BEST_GAME, ratings=RATINGS) for r in "ABC"}
    statements: list[str] = []

    def count(_conn: Any, _cursor: Any, statement: str, *_args: Any) -> None:
        statements.append(statement)

    def queries_for_a_page() -> int:
        with TestClient(create_app(world["settings"])) as client:
            client.get("/api/admin/participants?per_page=5", headers=FACTORY_AUTH)  # warm
            statements.clear()
            event.listen(Engine, "before_cursor_execute", count)
            try:
                response = client.get(
                    f"/api/admin/participants?per_page=50&{query}", headers=FACTORY_AUTH
                )
            finally:
                event.remove(Engine, "before_cursor_execute", count)
            assert response.status_code == 200
        return len(statements)

    for _ in range(10):
        add_participant(session, stimulus_set, robots=robots, minutes=3.0)
    few = queries_for_a_page()
    for _ in range(50):
        add_participant(session, stimulus_set, robots=robots, minutes=3.0, status="active")
    many = queries_for_a_page()
    assert many == few, (few, many)
    assert many <= 20


def test_hidden_time_counts_in_calibration_steps_and_until_the_last_request() -> None:
    t0 = datetime(2026, 1, 1, tzinfo=UTC)

    def at(seconds: float) -> datetime:
        return t0 + timedelta(seconds=seconds)

    order = ["A", "B", "C"]
    events = [
        ("page_hidden", 0, at(0)),  # the instructions: not a demonstration
        ("page_visible", 0, at(100)),
        ("page_hidden", 1, at(110)),  # robot A's calibration: 4 s
        ("page_hidden", 1, at(112)),  # hidden again while hidden: the first one counts
        ("page_visible", 1, at(114)),
        ("page_visible", 2, at(120)),  # visible without a hide: nothing
        ("page_hidden", 5, at(200)),  # robot B's calibration, never visible again
    ]
    assert hidden_seconds(order, events, at(207)) == 11.0
    assert hidden_seconds(order, events[:-1], at(207)) == 4.0
    assert hidden_seconds(order, [("page_hidden", 2, at(0))], at(50)) == 0.0  # an estimate


def test_a_participant_without_step_changes_is_at_the_instructions_since_consent() -> None:
    consent = datetime(2026, 1, 1, tzinfo=UTC)
    (only,) = step_times(consent, [])
    assert (only.index, only.kind, only.robot) == (0, "instructions", None)
    assert only.started_at == consent
    assert only.finished_at is None and only.seconds is None
