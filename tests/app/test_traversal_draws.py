"""The traversal pool on the server (docs/protocol.md, section 10): each traversal
participant is given one draw per robot, balanced, stored, served, exported and analysed by
draw; a study config asking for a bad number of draws is refused at start."""

from __future__ import annotations

import io
import json
import threading
from collections import Counter
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import httpx
import pandas as pd
import pytest
from fastapi.testclient import TestClient
from sqlalchemy import select
from sqlalchemy.orm import Session

from app import models
from app.config import Settings
from app.db import build_engine
from app.services.study.stimuli import StimulusError, check_pool, load_bundle
from app.services.study.study_config import (
    DEFAULT_STUDY_CONFIG,
    StudyConfigError,
    load_study_config,
)
from tests.support.participant import CORRECT_ANSWERS, Bot, client_for, prepared_settings
from tests.support.server import LiveServer

ADMIN = {"Authorization": "Bearer admin-token-0123456789-abcdefghijklmnop"}
# What the participant API must never send: ground truth and the stimuli's simulated figures.
FORBIDDEN_KEYS = {"reachable", "grid", "simulated", "simulated_iou_after", "percentile", "seed"}


@pytest.fixture
def client(database_url: str, tmp_path: Path, stimulus_bundle: Path) -> Iterator[TestClient]:
    settings = prepared_settings(database_url, tmp_path / "var", stimulus_bundle)
    with client_for(settings) as client:
        client.database_url = database_url  # type: ignore[attr-defined]
        client.bundle = load_bundle(stimulus_bundle)  # type: ignore[attr-defined]
        yield client


def stored_draws(database_url: str) -> dict[str, dict[str, int] | None]:
    """Each participant's stored draws by public id."""
    engine = build_engine(database_url)
    try:
        with Session(engine) as session:
            rows = session.execute(
                select(models.Participant.public_id, models.Participant.draws)
            ).all()
    finally:
        engine.dispose()
    return {public_id: draws for public_id, draws in rows}


def assert_balanced(draws: list[dict[str, int]], pool: dict[str, int]) -> None:
    """Per robot, every draw of the pool given, the counts within 1."""
    for robot, n in pool.items():
        counts = Counter(d[robot] for d in draws)
        assert set(counts) <= set(range(n)), (robot, counts)
        full = [counts.get(k, 0) for k in range(n)]
        assert max(full) - min(full) <= 1, (robot, full)


def keys(value: Any) -> Iterator[str]:
    if isinstance(value, dict):
        for key, item in value.items():
            yield key
            yield from keys(item)
    elif isinstance(value, list):
        for item in value:
            yield from keys(item)


def pool_sizes(client: TestClient) -> dict[str, int]:
    bundle = client.bundle  # type: ignore[attr-defined]
    return {name: len(robot.draws()) for name, robot in bundle.robots.items()}


def test_traversal_arrivals_get_balanced_draws_and_see_their_own(client: TestClient) -> None:
    pool = pool_sizes(client)
    assert min(pool.values()) >= 5
    bots = [Bot(client, f"T{i}", mode="debug", condition="traversal") for i in range(12)]
    for bot in bots:
        bot.start()
    stored = stored_draws(client.database_url)  # type: ignore[attr-defined]
    draws = [stored[bot.session["participant_id"]] for bot in bots]
    assert all(d is not None and set(d) == set(pool) for d in draws)
    assert_balanced(draws, pool)  # type: ignore[arg-type]
    # the robots' draws are chosen apart: not every participant has one index for all
    assert any(len(set(d.values())) > 1 for d in draws if d)

    bundle = client.bundle  # type: ignore[attr-defined]
    for bot, mine in zip(bots[:3], draws[:3], strict=True):
        assert mine is not None
        bot.call("POST", "/api/instructions", json={"answers": CORRECT_ANSWERS})
        first = bot.session["robot_order"][0]
        served = bot.call("GET", f"/api/robots/{first}/demonstrations")
        own = bundle.robots[first].demos("traversal", mine[first])
        assert served["demos"] == [d.public(i) for i, d in enumerate(own)]
        assert not FORBIDDEN_KEYS & set(keys(served)), FORBIDDEN_KEYS & set(keys(served))
        # a view is timed against the participant's own draw's demos
        demo = served["demos"][0]
        bot.call(
            "POST",
            f"/api/robots/{first}/views",
            expect=204,
            json={"demo_index": 0, "duration_ms": 1000 * demo["duration_s"]},
        )
    # the other conditions have no draw
    other = Bot(client, "B0", mode="debug", condition="belief")
    other.start()
    assert stored_draws(client.database_url)[other.session["participant_id"]] is None  # type: ignore[attr-defined]


def test_live_arrivals_balance_conditions_and_draws_together(client: TestClient) -> None:
    bots = [Bot(client, f"L{i}") for i in range(30)]
    for bot in bots:
        bot.start()
    conditions = Counter(bot.session["condition"] for bot in bots)
    assert conditions == {"belief": 10, "static": 10, "traversal": 10}
    stored = stored_draws(client.database_url)  # type: ignore[attr-defined]
    traversal = [
        stored[b.session["participant_id"]] for b in bots if b.session["condition"] == "traversal"
    ]
    assert_balanced(traversal, pool_sizes(client))  # type: ignore[arg-type]
    # debug runs are counted apart: a pilot does not unbalance the live draws
    for i in range(3):
        Bot(client, f"D{i}", mode="debug", condition="traversal").start()
    live = [d for pid, d in stored_draws(client.database_url).items() if d]  # type: ignore[attr-defined]
    assert len(live) == 13


def test_a_traversal_participant_completes_and_exports_carry_the_draw(client: TestClient) -> None:
    bot = Bot(client, "X1", mode="debug", condition="traversal")
    bot.run()
    mine = stored_draws(client.database_url)[bot.session["participant_id"]]  # type: ignore[attr-defined]
    assert mine is not None
    other = Bot(client, "X2", mode="debug", condition="static")
    other.run()

    def table(name: str, fmt: str) -> pd.DataFrame:
        response = client.get(
            f"/api/admin/export?table={name}&format={fmt}&mode=debug", headers=ADMIN
        )
        assert response.status_code == 200, response.text
        if fmt == "csv":
            return pd.read_csv(io.StringIO(response.text))
        return pd.read_json(io.StringIO(response.text), orient="records")

    for fmt in ("csv", "json"):
        people = table("participants", fmt).set_index("participant_id")
        assert "draw" in people.columns
        cell = people.loc[bot.session["participant_id"], "draw"]
        assert (json.loads(cell) if isinstance(cell, str) else cell) == mine
        assert pd.isna(people.loc[other.session["participant_id"], "draw"])
        for name in ("estimates", "observations"):
            rows = table(name, fmt)
            assert "draw" in rows.columns
            own = rows[rows.participant_id == bot.session["participant_id"]]
            assert len(own) > 0
            assert {r: int(d) for r, d in zip(own.robot, own.draw, strict=True)} == mine
            assert rows[rows.participant_id == other.session["participant_id"]].draw.isna().all()
    dictionary = client.get("/api/admin/export/dictionary", headers=ADMIN).json()
    for name in ("participants", "estimates", "observations"):
        assert "draw" in [c["name"] for c in dictionary[name]["columns"]]


def test_the_analysis_groups_traversal_by_draw_and_stays_the_same_without(
    client: TestClient,
) -> None:
    bots = [Bot(client, f"A{i}", mode="debug", condition="traversal") for i in range(3)]
    bots.append(Bot(client, "A-belief", mode="debug", condition="belief"))
    for bot in bots:
        bot.run()
    plain = client.get("/api/admin/analysis?mode=debug", headers=ADMIN).json()
    grouped = client.get("/api/admin/analysis?mode=debug&by=draw", headers=ADMIN).json()
    assert "by_draw" not in plain
    assert {k: v for k, v in grouped.items() if k != "by_draw"} == plain
    stored = stored_draws(client.database_url)  # type: ignore[attr-defined]
    bundle = client.bundle  # type: ignore[attr-defined]
    by_draw = grouped["by_draw"]
    assert set(by_draw) == {"A", "B", "C"}
    for robot, entry in by_draw.items():
        seen = Counter(stored[b.session["participant_id"]][robot] for b in bots[:3])  # type: ignore[index]
        assert {g["draw"]: g["n"] for g in entry["draws"]} == dict(seen)
        for group in entry["draws"]:
            draw = bundle.robots[robot].draws()[group["draw"]]
            assert group["stimulus"]["seed"] == draw.seed
            assert group["stimulus"]["simulated"]["iou"] == draw.simulated.iou
            assert group["iou"]["n"] == group["n"]
        assert set(entry["tests"]) >= {"iou", "reward"}
    bad = client.get("/api/admin/analysis?by=robot", headers=ADMIN)
    assert bad.status_code == 422


def test_the_stimuli_api_shows_every_demo_sets_figures(client: TestClient) -> None:
    data = client.get("/api/admin/stimuli", headers=ADMIN).json()
    bundle = client.bundle  # type: ignore[attr-defined]
    assert data["warnings"] == list(bundle.warnings)
    for name, robot in bundle.robots.items():
        figures = data["robots"][name]["figures"]
        assert [(f["condition"], f["draw"]) for f in figures] == [
            ("belief", None),
            ("static", None),
            *(("traversal", k) for k in range(len(robot.draws()))),
        ]
        for f in figures[2:]:
            draw = robot.draws()[f["draw"]]
            assert f["seed"] == draw.seed
            assert (f["iou"], f["iou_queries"], f["reward"]) == (
                draw.simulated.iou,
                draw.simulated.iou_queries,
                draw.simulated.reward,
            )
            assert f["percentile_iou"] == draw.percentile["iou"]
            assert f["percentile_reward"] == draw.percentile["reward"]
        assert figures[0]["iou"] == robot.conditions["belief"].simulated.iou
        traversal = data["robots"][name]["conditions"]["traversal"]
        assert len(traversal["draws"]) == len(robot.draws())
        assert len(traversal["draws"][1]["beliefs"]) == bundle.demos_per_robot
        assert traversal["pool"]["n_draws"] == len(robot.draws())


# -- the study config's traversal_draws --------------------------------------------------


def write_config(tmp_path: Path, value: Any) -> Path:
    data = json.loads(DEFAULT_STUDY_CONFIG.read_text())
    data["traversal_draws"] = value
    path = tmp_path / f"study-{abs(hash(repr(value)))}.json"
    path.write_text(json.dumps(data))
    return path


@pytest.mark.parametrize("value", [0, -3, 2.5, "5", True, [5]])
def test_a_study_config_with_a_bad_traversal_draws_is_refused_naming_it(
    tmp_path: Path, value: Any
) -> None:
    with pytest.raises(StudyConfigError, match="traversal_draws must be an integer of at least 1"):
        load_study_config(write_config(tmp_path, value))


def test_the_start_refuses_a_bad_traversal_draws_and_one_past_the_pool(
    tmp_path: Path, stimulus_bundle: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from app.__main__ import _prepare_study

    database_url = f"sqlite:///{(tmp_path / 'db.sqlite3').as_posix()}"
    from app.migrate import upgrade

    upgrade(database_url)
    bundle = load_bundle(stimulus_bundle)
    size = min(len(r.draws()) for r in bundle.robots.values())
    for value, message in ((0, "traversal_draws must be"), (size + 1, "traversal_draws \\(")):
        settings = Settings(
            database_url=database_url,
            var_dir=tmp_path,
            stimuli=stimulus_bundle,
            study_config=write_config(tmp_path, value),
        )
        with pytest.raises(SystemExit, match=message):
            _prepare_study(settings)
    with pytest.raises(StimulusError, match="robot .*'s traversal pool holds"):
        check_pool(bundle, size + 1)
    check_pool(bundle, size)
    check_pool(bundle, None)


def test_a_study_config_gives_only_the_pools_first_draws(
    database_url: str, tmp_path: Path, stimulus_bundle: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    config = write_config(tmp_path, 2)
    settings = prepared_settings(
        database_url, tmp_path / "var", stimulus_bundle, study_config=config
    )
    with client_for(settings) as client:
        bots = [Bot(client, f"F{i}", mode="debug", condition="traversal") for i in range(6)]
        for bot in bots:
            bot.start()
    stored = stored_draws(database_url)
    draws = [stored[b.session["participant_id"]] for b in bots]
    assert_balanced(draws, {"A": 2, "B": 2, "C": 2})  # type: ignore[arg-type]


# -- two workers racing, on the real server --------------------------------------------

ARRIVALS = 45


def test_two_workers_racing_keep_the_draws_balanced(
    database_url: str, start_live_server: Any, stimulus_bundle: Path
) -> None:
    server: LiveServer = start_live_server(env={"CALIB_DATABASE_URL": database_url}, workers=2)
    barrier = threading.Barrier(ARRIVALS)

    def arrive(i: int) -> httpx.Response:
        with httpx.Client(base_url=server.base_url, timeout=60) as http:
            barrier.wait()
            return http.post(
                "/api/sessions",
                json={
                    "worker_id": f"race{i}",
                    "assignment_id": f"A-race{i}",
                    "hit_id": "H",
                    "source": "mturk",
                    "mode": "live",
                    "consent": True,
                },
            )

    with ThreadPoolExecutor(ARRIVALS) as pool:
        responses = list(pool.map(arrive, range(ARRIVALS)))
    assert [r.status_code for r in responses] == [201] * ARRIVALS
    traversal = {
        r.json()["participant_id"] for r in responses if r.json()["condition"] == "traversal"
    }
    assert len(traversal) == ARRIVALS // 3
    stored = stored_draws(database_url)
    draws = [stored[pid] for pid in traversal]
    bundle = load_bundle(stimulus_bundle)
    assert_balanced(draws, {n: len(r.draws()) for n, r in bundle.robots.items()})  # type: ignore[arg-type]


# -- the migration --------------------------------------------------------------------------


def test_the_migration_gives_earlier_traversal_participants_draw_0_and_reverses(
    world: dict[str, Any],
) -> None:
    from alembic import command
    from sqlalchemy import inspect

    from app.migrate import alembic_config
    from tests.app.admin_factory import add_participant

    session, stimulus_set = world["session"], world["set"]
    earlier = add_participant(session, stimulus_set, condition="traversal")
    belief = add_participant(session, stimulus_set, condition="belief")
    session.commit()
    ids = (earlier.id, belief.id)
    session.close()
    url = world["settings"].resolved_database_url
    config = alembic_config(url)
    command.downgrade(config, "0005")
    engine = build_engine(url)
    try:
        assert "draws" not in {c["name"] for c in inspect(engine).get_columns("participant")}
    finally:
        engine.dispose()
    command.upgrade(config, "head")
    stored = {}
    engine = build_engine(url)
    try:
        with Session(engine) as fresh:
            for pid in ids:
                p = fresh.get(models.Participant, pid)
                assert p is not None
                stored[p.condition] = p.draws
    finally:
        engine.dispose()
    assert stored == {"traversal": {"A": 0, "B": 0, "C": 0}, "belief": None}


def test_the_participant_page_replays_their_own_draw(client: TestClient) -> None:
    bot = Bot(client, "R1", mode="debug", condition="traversal")
    bot.run()
    mine = stored_draws(client.database_url)[bot.session["participant_id"]]  # type: ignore[attr-defined]
    assert mine is not None
    detail = client.get(f"/api/admin/participants/{bot.session['participant_id']}", headers=ADMIN)
    bundle = client.bundle  # type: ignore[attr-defined]
    for robot in detail.json()["robots"]:
        name = robot["robot"]
        own = bundle.robots[name].draws()[mine[name]]
        assert (robot["draw"], robot["draw_seed"]) == (mine[name], own.seed)
        assert robot["game"]["demos"] == [d.public(i) for i, d in enumerate(own.demos)]
