"""The admin REST API: credentials on every route, the participant table and pages, the
exclusion flow, recruitment, the analysis computed from stored answers, figures."""

from __future__ import annotations

import html
import json
from typing import Any

import pytest
from fastapi.testclient import TestClient

from app.main import create_app
from app.services.analysis.analysis import analyse
from tests.app.admin_factory import (
    AUTH,
    BEST_GAME,
    RATINGS,
    SLOW_GAME,
    STRONG,
    RobotAnswers,
    add_participant,
    reachable_queries,
)


def assert_close(got: Any, want: Any, where: str = "") -> None:
    """Nested JSON equality, floats to 1e-9 relative."""
    if isinstance(want, dict):
        assert isinstance(got, dict) and set(got) == set(want), where
        for key in want:
            assert_close(got[key], want[key], f"{where}.{key}")
    elif isinstance(want, float) and isinstance(got, int | float):
        assert got == pytest.approx(want, rel=1e-9), where
    else:
        assert got == want, where


def all_routes(app: Any) -> list[tuple[str, str]]:
    """(method, path) of every route, through FastAPI's included-router wrappers."""
    found: list[tuple[str, str]] = []

    def walk(routes: Any, prefix: str) -> None:
        for route in routes:
            inner = getattr(route, "original_router", None)
            if inner is not None:
                context = getattr(route, "include_context", None)
                walk(inner.routes, prefix + (getattr(context, "prefix", "") or ""))
                continue
            for method in getattr(route, "methods", None) or ():
                found.append((method, prefix + route.path))

    walk(app.routes, "")
    return found


def client_for(world: dict[str, Any]) -> TestClient:
    return TestClient(create_app(world["settings"]))


def test_every_admin_route_refuses_without_credentials(world: dict[str, Any]) -> None:
    app = create_app(world["settings"])
    routes = [
        (m, p)
        for m, p in all_routes(app)
        if (p.startswith("/admin") or p.startswith("/api/admin")) and m != "HEAD"
    ]
    assert len(routes) >= 20, routes
    checked = 0
    with TestClient(app) as client:
        for method, path in routes:
            if path == "/admin/login":
                continue
            url = path.replace("{participant_id}", "nobody").replace("{action}", "exclude")
            url = url.replace("{name}", "iou").replace("{fmt}", "svg")
            response = client.request(method, url, follow_redirects=False)
            if path.startswith("/api/admin"):
                assert response.status_code == 401, (method, path, response.status_code)
                bad = client.request(
                    method,
                    url,
                    headers={"Authorization": "Bearer wrong-token"},
                    follow_redirects=False,
                )
                assert bad.status_code == 401, (method, path)
            else:
                assert response.status_code in (303, 401, 403), (method, path)
                if method == "GET":
                    assert response.headers["location"].startswith("/admin/login")
            checked += 1
    assert checked == len(routes) - sum(1 for _, p in routes if p == "/admin/login")


def test_session_cookie_needs_csrf_for_api_changes(world: dict[str, Any]) -> None:
    with client_for(world) as client:
        page = client.get("/admin/login")
        token = page.text.split('name="csrf" value="')[1].split('"')[0]
        logged = client.post(
            "/admin/login",
            data={"password": STRONG["admin_password"], "csrf": token, "next": "/admin"},
            follow_redirects=False,
        )
        assert logged.status_code == 303
        assert client.get("/api/admin/recruitment").status_code == 200
        body = {"open": False, "target_per_condition": 5}
        assert client.post("/api/admin/recruitment", json=body).status_code == 403
        csrf = client.get("/admin").text.split('data-csrf="')[1].split('"')[0]
        changed = client.post("/api/admin/recruitment", json=body, headers={"X-CSRF-Token": csrf})
        assert changed.status_code == 200
        assert changed.json()["open"] is False


def _populate(world: dict[str, Any]) -> list[dict[str, Any]]:
    """Nine completed live participants (3 per condition), some noise; the expected rows."""
    session, stimulus_set = world["session"], world["set"]
    expected = []
    selections = {
        "belief": [1.0, 0.9, 0.8],
        "static": [0.4, 0.5, 0.3],
        "traversal": [0.6, 0.7, 0.2],
    }
    for condition, fractions in selections.items():
        for k, fraction in enumerate(fractions):
            robots = {}
            rows = []
            for robot in ("A", "B", "C"):
                truth = reachable_queries(stimulus_set, robot)
                n_true = max(1, round(fraction * len(truth)))
                selected = truth[:n_true] + ([0] if 0 not in truth and k == 1 else [])
                s, r = set(selected), set(truth)
                iou = len(s & r) / len(s | r)
                game = BEST_GAME if fraction > 0.55 else SLOW_GAME
                ratings = {item: min(7, v + k) for item, v in RATINGS.items()}
                robots[robot] = RobotAnswers(selected=selected, moves=game, ratings=ratings)
                rows.append(
                    {
                        "robot": robot,
                        "condition": condition,
                        "iou": iou,
                        "reward": 2.0 if game is BEST_GAME else 0.0,
                        **ratings,
                    }
                )
            p = add_participant(
                session, stimulus_set, condition=condition, robots=robots, age=20 + 5 * k
            )
            expected += [{**row, "participant_id": p.public_id} for row in rows]
    return expected


def test_analysis_is_computed_from_the_stored_answers(world: dict[str, Any]) -> None:
    expected_rows = _populate(world)
    session, stimulus_set = world["session"], world["set"]
    # Data that must not count: a pilot, a sandbox run, an incomplete one, an excluded one.
    full = {r: RobotAnswers(selected=[0], moves=SLOW_GAME, ratings=RATINGS) for r in "ABC"}
    add_participant(session, stimulus_set, mode="debug", robots=full)
    add_participant(session, stimulus_set, mode="sandbox", robots=full)
    partial = add_participant(
        session,
        stimulus_set,
        status="active",
        condition="static",
        robots={"A": RobotAnswers(selected=reachable_queries(stimulus_set, "A"))},
    )
    with client_for(world) as client:
        excluded = add_participant(session, stimulus_set, condition="belief", robots=full)
        response = client.post(
            f"/api/admin/participants/{excluded.public_id}/exclude",
            json={"reason": "failed attention check"},
            headers=AUTH,
        )
        assert response.status_code == 200
        result = client.get("/api/admin/analysis", headers=AUTH).json()
        json.dumps(result, allow_nan=False)
        demographics = [{"age": 20 + 5 * k, "gender": "female"} for _ in range(3) for k in range(3)]
        reference = analyse(expected_rows, demographics)
        assert result["n_participants"] == 9
        assert result["n_observations"] == 27
        for key in ("by_condition", "by_robot_condition", "tests", "correlations", "demographics"):
            assert_close(result[key], reference[key], key)
        assert result["tests"]["iou"]["kruskal"]["H"] == pytest.approx(
            reference["tests"]["iou"]["kruskal"]["H"]
        )
        assert result["demographics"]["gender"] == {"female": 9}

        with_partial = client.get("/api/admin/analysis?include=partial", headers=AUTH).json()
        assert with_partial["n_participants"] == 10
        assert with_partial["by_robot_condition"]["A"]["static"]["iou"]["n"] == 4
        assert with_partial["by_robot_condition"]["B"]["static"]["iou"]["n"] == 3
        pilot = client.get("/api/admin/analysis?mode=debug", headers=AUTH).json()
        assert pilot["n_participants"] == 1
        assert client.get("/api/admin/analysis?include=all", headers=AUTH).status_code == 422
        assert client.get("/api/admin/analysis?mode=bogus", headers=AUTH).status_code == 422

        # The detail page's per-robot scores come from the same ground truth.
        detail = client.get(f"/api/admin/participants/{partial.public_id}", headers=AUTH).json()
        robot_a = next(r for r in detail["robots"] if r["robot"] == "A")
        assert robot_a["iou"] == 1.0
        assert robot_a["reward"] is None


def test_figures_are_png_and_svg(world: dict[str, Any]) -> None:
    _populate(world)
    with client_for(world) as client:
        for name in ("iou", "reward", "likert"):
            png = client.get(f"/api/admin/analysis/figures/{name}.png", headers=AUTH)
            assert png.status_code == 200 and png.content.startswith(b"\x89PNG")
            svg = client.get(f"/api/admin/analysis/figures/{name}.svg", headers=AUTH)
            assert svg.status_code == 200 and b"<svg" in svg.content[:500]
        assert client.get("/api/admin/analysis/figures/nope.png", headers=AUTH).status_code == 404
        assert client.get("/api/admin/analysis/figures/iou.gif", headers=AUTH).status_code == 404


def test_exclusion_flow_keeps_the_history(world: dict[str, Any]) -> None:
    _populate(world)
    session, stimulus_set = world["session"], world["set"]
    full = {r: RobotAnswers(selected=[0], moves=SLOW_GAME, ratings=RATINGS) for r in "ABC"}
    p = add_participant(session, stimulus_set, condition="static", robots=full)
    url = f"/api/admin/participants/{p.public_id}"
    with client_for(world) as client:
        assert client.get("/api/admin/analysis", headers=AUTH).json()["n_participants"] == 10
        assert client.post(f"{url}/exclude", json={"reason": "  "}, headers=AUTH).status_code == 422
        assert client.post(f"{url}/exclude", json={}, headers=AUTH).status_code == 422
        # Text PostgreSQL cannot store is refused, not a 500.
        nul = client.post(f"{url}/exclude", json={"reason": "bot\u0000"}, headers=AUTH)
        assert nul.status_code == 422 and nul.json()["detail"][0]["loc"] == ["body", "reason"]
        assert (
            client.post(
                "/api/admin/participants/nobody/exclude", json={"reason": "x"}, headers=AUTH
            )
        ).status_code == 404
        out = client.post(f"{url}/exclude", json={"reason": "bot-like answers"}, headers=AUTH)
        assert out.json()["excluded"] is True
        assert client.get("/api/admin/analysis", headers=AUTH).json()["n_participants"] == 9
        listed = client.get("/api/admin/participants?status=excluded", headers=AUTH).json()
        assert [i["id"] for i in listed["items"]] == [p.public_id]
        # one name for the participant's id, as the exports and the monitor give it
        assert [i["participant_id"] for i in listed["items"]] == [p.public_id]
        back = client.post(f"{url}/include", json={"reason": "checked by hand"}, headers=AUTH)
        assert back.json()["excluded"] is False
        assert client.get("/api/admin/analysis", headers=AUTH).json()["n_participants"] == 10
        detail = client.get(url, headers=AUTH).json()
        assert [(h["kind"], h["reason"]) for h in detail["exclusions"]] == [
            ("excluded", "bot-like answers"),
            ("included", "checked by hand"),
        ]
        kinds = [e["kind"] for e in detail["timeline"]]
        assert "excluded" in kinds and "included" in kinds


def test_participant_list_filters_and_pages(world: dict[str, Any]) -> None:
    session, stimulus_set = world["session"], world["set"]
    for i in range(7):
        add_participant(session, stimulus_set, condition="belief", worker_id=f"WB{i}")
    for i in range(3):
        add_participant(
            session, stimulus_set, condition="static", status="active", worker_id=f"WS{i}"
        )
    add_participant(
        session, stimulus_set, condition="traversal", status="active", last_seen_minutes_ago=120
    )
    add_participant(session, stimulus_set, mode="debug", worker_id="PILOT1")
    with client_for(world) as client:

        def get(query: str) -> dict[str, Any]:
            response = client.get(f"/api/admin/participants?{query}", headers=AUTH)
            assert response.status_code == 200, response.text
            return response.json()

        assert get("")["total"] == 12
        first = get("condition=belief&mode=live&per_page=5")
        assert (first["total"], first["pages"], len(first["items"])) == (7, 2, 5)
        second = get("condition=belief&mode=live&per_page=5&page=2")
        assert len(second["items"]) == 2
        assert not {i["id"] for i in first["items"]} & {i["id"] for i in second["items"]}
        assert get("status=active")["total"] == 3
        abandoned = get("status=abandoned")
        assert abandoned["total"] == 1 and abandoned["items"][0]["status"] == "abandoned"
        assert get("mode=debug")["items"][0]["worker_id"] == "PILOT1"
        assert get("q=WS1")["total"] == 1
        assert get("q=%00")["total"] == 0  # no stored id holds a NUL; PostgreSQL cannot compare one
        assert client.get("/api/admin/participants?status=nope", headers=AUTH).status_code == 422
        assert client.get("/api/admin/participants?per_page=0", headers=AUTH).status_code == 422
        assert client.get("/api/admin/participants/unknown", headers=AUTH).status_code == 404

        overview = client.get("/api/admin/overview", headers=AUTH).json()
        assert overview["by_status"] == {"active": 3, "completed": 7, "abandoned": 1, "excluded": 0}
        assert overview["by_condition"]["static"]["active"] == 3
        assert overview["live_now"] == 3
        assert overview["completion_rate"] == pytest.approx(7 / 8)
        assert overview["median_duration_minutes"] == pytest.approx(12.0, abs=0.1)
        assert overview["modes"]["debug"] == 1


def test_participant_detail_scores_and_replay(world: dict[str, Any]) -> None:
    session, stimulus_set = world["session"], world["set"]
    truth_a = reachable_queries(stimulus_set, "A")
    p = add_participant(
        session,
        stimulus_set,
        robots={
            "B": RobotAnswers(selected=[], moves=SLOW_GAME, ratings=RATINGS),
            "A": RobotAnswers(selected=truth_a[:2], moves=BEST_GAME, ratings=RATINGS),
            "C": RobotAnswers(selected=None),
        },
    )
    with client_for(world) as client:
        detail = client.get(f"/api/admin/participants/{p.public_id}", headers=AUTH).json()
    robots = {r["robot"]: r for r in detail["robots"]}
    assert [r["robot"] for r in detail["robots"]] == ["B", "A", "C"]
    assert robots["A"]["iou"] == pytest.approx(2 / len(truth_a))
    assert robots["A"]["reward"] == 2.0
    assert robots["B"]["iou"] == 0.0  # an empty selection scores 0
    assert robots["B"]["reward"] == 0.0
    assert robots["C"]["iou"] is None and robots["C"]["reward"] is None
    assert robots["A"]["game"]["moves"] == [
        {"round": 1, "human": "o3", "robot": "o1"},
        {"round": 2, "human": "o4", "robot": "o2"},
    ]
    assert robots["A"]["game"]["done"] is True
    assert {o["id"]: o["reachable"] for o in robots["A"]["game"]["objects"]}["o1"] is True
    kinds = {e["kind"] for e in detail["timeline"]}
    assert {"consent", "estimate", "game_move", "rating", "demo_view", "demographics"} <= kinds
    assert detail["participant"]["worker_id"] == p.worker_id


def test_recruitment_closes_itself_at_the_target(world: dict[str, Any]) -> None:
    session, stimulus_set = world["session"], world["set"]
    with client_for(world) as client:
        out = client.post(
            "/api/admin/recruitment", json={"open": True, "target_per_condition": 2}, headers=AUTH
        ).json()
        assert out == {
            "open": True,
            "target_per_condition": 2,
            "completed_per_condition": {"belief": 0, "static": 0, "traversal": 0},
            "targets_reached": False,
        }
        for condition in ("belief", "static", "traversal"):
            add_participant(session, stimulus_set, condition=condition)
            add_participant(session, stimulus_set, condition=condition, mode="debug")
        assert client.get("/api/admin/recruitment", headers=AUTH).json()["open"] is True
        for condition in ("belief", "static"):
            add_participant(session, stimulus_set, condition=condition)
        assert client.get("/api/admin/recruitment", headers=AUTH).json()["open"] is True
        add_participant(session, stimulus_set, condition="traversal")
        state = client.get("/api/admin/recruitment", headers=AUTH).json()
        assert state["open"] is False and state["targets_reached"] is True
        # Opening again with the same target closes again; a higher target keeps it open.
        again = client.post("/api/admin/recruitment", json={"open": True}, headers=AUTH).json()
        assert again["open"] is False and again["target_per_condition"] == 2
        higher = client.post(
            "/api/admin/recruitment", json={"open": True, "target_per_condition": 3}, headers=AUTH
        ).json()
        assert higher["open"] is True
        bad = client.post(
            "/api/admin/recruitment",
            json={"open": "maybe", "target_per_condition": 0},
            headers=AUTH,
        )
        assert bad.status_code == 422


def test_stimuli_shows_beliefs_after_each_demo(world: dict[str, Any]) -> None:
    with client_for(world) as client:
        data = client.get("/api/admin/stimuli", headers=AUTH).json()
    robot = data["robots"]["A"]
    nx, ny = len(robot["grid"]["x"]), len(robot["grid"]["y"])
    entry = robot["conditions"]["belief"]
    assert len(entry["beliefs"]) == len(entry["demos"]) == 4
    assert len(entry["beliefs"][0]) == nx and len(entry["beliefs"][0][0]) == ny
    assert all(0.0 <= v <= 1.0 for row in entry["beliefs"][-1] for v in row)
    assert len(entry["grid_iou_after"]) == 4


def test_answers_added_after_an_analysis_are_counted(world: dict[str, Any]) -> None:
    from app.models import Participant, Rating

    session, stimulus_set = world["session"], world["set"]
    p = add_participant(
        session,
        stimulus_set,
        status="active",
        robots={"A": RobotAnswers(selected=reachable_queries(stimulus_set, "A"))},
    )
    with client_for(world) as client:
        first = client.get("/api/admin/analysis?include=partial", headers=AUTH).json()
        assert first["by_condition"]["belief"]["likert"]["trust"]["n"] == 0
        session.add(Rating(participant_id=p.id, robot="A", item="trust", value=5))
        session.get(Participant, p.id).status = "completed"  # type: ignore[union-attr]
        session.commit()
        second = client.get("/api/admin/analysis", headers=AUTH).json()
        assert second["by_condition"]["belief"]["likert"]["trust"]["n"] == 1
        # Served from the worker's cache now; an exclusion still takes effect at once.
        client.post(
            f"/api/admin/participants/{p.public_id}/exclude", json={"reason": "x"}, headers=AUTH
        )
        third = client.get("/api/admin/analysis", headers=AUTH).json()
        assert third["n_participants"] == 0


def _log_in(client: TestClient) -> None:
    page = client.get("/admin/login")
    token = page.text.split('name="csrf" value="')[1].split('"')[0]
    client.post(
        "/admin/login",
        data={"password": STRONG["admin_password"], "csrf": token, "next": "/admin"},
        follow_redirects=False,
    )


def test_analysis_per_participant_beside_the_pooled_one(world: dict[str, Any]) -> None:
    expected_rows = _populate(world)
    demographics = [{"age": 20 + 5 * k, "gender": "female"} for _ in range(3) for k in range(3)]
    with client_for(world) as client:
        pooled = client.get("/api/admin/analysis", headers=AUTH).json()
        same = client.get("/api/admin/analysis?unit=pooled", headers=AUTH).json()
        per_person = client.get("/api/admin/analysis?unit=participant", headers=AUTH).json()
        json.dumps(per_person, allow_nan=False)
        assert pooled == same and pooled["unit"] == "pooled"
        reference = analyse(expected_rows, demographics, unit="participant")
        for key in ("by_condition", "by_robot_condition", "tests", "correlations", "n"):
            assert_close(per_person[key], reference[key], key)
        assert per_person["unit"] == "participant"
        assert per_person["n_observations"] == pooled["n_observations"] == 27
        assert per_person["tests"]["iou"]["kruskal"]["n"] == 9
        assert pooled["tests"]["iou"]["kruskal"]["n"] == 27
        assert per_person["by_condition"]["static"]["n"]["label"] == (
            "n = 3 participants (each the mean over their robots; 9 participant-robot pairs)"
        )
        assert pooled["by_condition"]["static"]["n"]["label"] == (
            "n = 9 participant-robot pairs (3 participants)"
        )
        assert client.get("/api/admin/analysis?unit=robot", headers=AUTH).status_code == 422

        # The figures take the same selection and unit.
        pooled_svg = client.get("/api/admin/analysis/figures/iou.svg", headers=AUTH)
        person_svg = client.get(
            "/api/admin/analysis/figures/iou.svg?unit=participant", headers=AUTH
        )
        assert person_svg.status_code == 200 and b"<svg" in person_svg.content[:500]
        assert person_svg.content != pooled_svg.content
        bad = client.get("/api/admin/analysis/figures/iou.svg?unit=robot", headers=AUTH)
        assert bad.status_code == 422

        # The page: a toggle between the two, and every n labelled with what it counts.
        _log_in(client)
        page = client.get("/admin/analysis?unit=participant").text
        assert 'id="unit-participant" aria-current="page"' in page
        assert 'href="/admin/analysis" id="unit-pooled"' in page
        label = "n = 9 participants (each the mean over their robots; 27 participant-robot pairs)"
        assert label in page
        assert "n = 3 participants (each the mean over their robots" in page
        assert "/api/admin/analysis/figures/iou.svg?unit=participant" in page
        assert 'name="unit" value="participant"' in page  # the selection form keeps the unit
        page = client.get("/admin/analysis?unit=nonsense").text
        assert 'id="unit-pooled" aria-current="page"' in page  # an edited URL: the default
        assert "n = 27 participant-robot pairs (9 participants)" in page
        page = client.get("/admin/analysis?mode=debug").text
        link = 'href="/admin/analysis?mode=debug&amp;unit=participant" id="unit-participant"'
        assert link in page


def test_the_participant_page_carries_the_ground_truth_only_for_researchers(
    world: dict[str, Any],
) -> None:
    session, stimulus_set = world["session"], world["set"]
    truth = reachable_queries(stimulus_set, "A")
    selected = [*truth[:-1], next(i for i in range(50) if i not in truth)]
    p = add_participant(
        session, stimulus_set, robots={"A": RobotAnswers(selected=selected, moves=BEST_GAME)}
    )
    with client_for(world) as client:
        detail = client.get(f"/api/admin/participants/{p.public_id}", headers=AUTH).json()
        robot = next(r for r in detail["robots"] if r["robot"] == "A")
        points = robot["truth"]["query_points"]
        assert sorted(q["index"] for q in points if q["reachable"]) == sorted(truth)
        grid = robot["truth"]["grid"]
        assert len(grid["reachable"]) == len(grid["x"]) and len(grid["reachable"][0]) == len(
            grid["y"]
        )
        _log_in(client)
        page = client.get(f"/admin/participants/{p.public_id}").text
        assert 'id="estimates" data-estimates="' in page
        assert "js/admin-estimates.js" in page
        raw = page.split('data-estimates="')[1].split('"')[0]
        estimates = json.loads(html.unescape(raw))
        assert estimates["A"]["selected"] == sorted(selected)
        assert estimates["A"]["iou"] == pytest.approx(robot["iou"])
        assert estimates["A"]["query_points"] == points
        assert set(estimates) == {r["robot"] for r in detail["robots"]}
        # Without a session, the page is the login, never the data.
        client.cookies.clear()
        anonymous = client.get(f"/admin/participants/{p.public_id}", follow_redirects=False)
        assert anonymous.status_code == 303 and "data-estimates" not in anonymous.text


def test_a_nul_or_control_character_in_a_path_parameter_is_a_422(world: dict[str, Any]) -> None:
    """On PostgreSQL a NUL reached the query and answered 500: every admin route with a
    path parameter refuses it (and other control characters) before any query."""
    import re

    app = create_app(world["settings"])
    routes = [(m, p) for m, p in all_routes(app) if p.startswith("/api/admin") and "{" in p]
    assert any("{participant_id}" in p for _, p in routes)
    with TestClient(app) as client:
        for method, path in routes:
            for bad in ("a%00b", "a%0Ab", "%7F"):
                url = re.sub(r"\{[^}]+\}", bad, path)
                response = client.request(method, url, headers=AUTH, json={})
                assert response.status_code in (404, 405, 422), (method, url, response.text)
                if "{participant_id}" in path:
                    assert response.status_code == 422, (method, url)
                    assert "participant_id" in str(response.json()["detail"])
        assert client.get("/api/admin/participants/unknown", headers=AUTH).status_code == 404
