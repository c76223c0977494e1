"""The admin API's OpenAPI document is its contract: every admin route declares a typed
200 response, and what each JSON route answers, against a study with data in it, is
exactly what its schema describes: every key of every object declared (recursively, as
``additionalProperties: false`` would), each value of its declared type."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import pytest
from fastapi.testclient import TestClient

from app.main import create_app
from app.models import Participant, Study
from app.services.analysis import pilot
from app.services.recruitment.platforms import MTurk, Platforms, Prolific
from tests.app.admin_factory import (
    AUTH,
    BEST_GAME,
    RATINGS,
    SLOW_GAME,
    RobotAnswers,
    add_participant,
    reachable_queries,
)
from tests.support.mturk import MTurkStandIn, mturk_client
from tests.support.prolific import ProlificStandIn

STUDY = "STUDY1"  # the Prolific participants' STUDY_ID


@dataclass
class Answer:
    method: str
    route: str  # the path as the OpenAPI document names it
    status: int
    body: Any


@pytest.fixture
def busy(
    world: dict[str, Any],
    mturk: MTurkStandIn,
    prolific: ProlificStandIn,
    monkeypatch: pytest.MonkeyPatch,
) -> Iterator[tuple[TestClient, dict[str, Any]]]:
    """A study with data: finished participants of every condition (MTurk and Prolific),
    an active one, a pilot's and a sandbox one, a bonus rule; the platforms' stand-ins."""
    session, stimulus_set = world["session"], world["set"]
    study = session.get(Study, 1)
    study.config = {
        "bonus": {"per_point": 0.10, "currency": "USD", "max": 1.00, "reason": "Team bonus"}
    }
    session.commit()
    finished: list[Participant] = []
    for condition, fraction in [("belief", 1.0), ("static", 0.4), ("traversal", 0.7)] * 2:
        robots = {}
        for k, robot in enumerate("ABC"):
            truth = reachable_queries(stimulus_set, robot)
            selected = truth[: max(1, round(fraction * len(truth)))] + ([0] if k == 1 else [])
            game: list[tuple[str, str | None]] = [*(BEST_GAME if fraction > 0.55 else SLOW_GAME)]
            ratings = {item: min(7, v + k) for item, v in RATINGS.items()}
            robots[robot] = RobotAnswers(selected=selected, moves=game, ratings=ratings)
        p = add_participant(session, stimulus_set, condition=condition, robots=robots)
        if condition == "traversal":  # the draw of each robot's pool the participant saw
            p.draws = {"A": len(finished) % 2, "B": 0, "C": 1}
        finished.append(p)
    for p in finished:
        mturk.assignments[p.assignment_id] = "Submitted"
    returned = add_participant(session, stimulus_set, condition="static", worker_id="PIDGONE")
    returned.source, returned.assignment_id, returned.hit_id = "prolific", "SUBGONE", STUDY
    returned.status, returned.completed_at = "active", None
    paid = finished[-1]
    paid.source, paid.assignment_id, paid.hit_id = "prolific", "SUBPAID", STUDY
    session.commit()
    prolific.add_submission("SUBGONE", "PIDGONE", STUDY, "RETURNED")
    prolific.add_submission("SUBPAID", paid.worker_id, STUDY, "AWAITING REVIEW")
    active = add_participant(
        session,
        stimulus_set,
        status="active",
        condition="belief",
        robots={"A": RobotAnswers(selected=reachable_queries(stimulus_set, "A"))},
        last_seen_minutes_ago=12,
    )
    full = {r: RobotAnswers(selected=[0], moves=SLOW_GAME, ratings=RATINGS) for r in "ABC"}
    add_participant(session, stimulus_set, mode="debug", robots=full)
    add_participant(session, stimulus_set, mode="sandbox", robots=full)
    doomed = add_participant(session, stimulus_set, robots=full, worker_id="WDOOMED")
    twice = add_participant(session, stimulus_set, robots=full, worker_id="WTWICE")
    ids = {
        "finished": [p.public_id for p in finished],
        "active": active.public_id,
        "doomed": doomed.public_id,
        "twice": twice.worker_id,
    }
    # A pilot is not started for real (its simulated participants would call the server).
    monkeypatch.setattr(pilot.RUNS, "start", lambda *args, **kwargs: True)
    # Each app has its own runtime, so Prolific's check schedule starts afresh with it.
    platforms = Platforms(
        mturk=MTurk(mturk_client(mturk.url), sandbox=False),
        prolific=Prolific(prolific.url, prolific.token, STUDY),
    )
    with TestClient(create_app(world["settings"], platforms)) as client:
        yield client, ids


def exercise(client: TestClient, ids: dict[str, Any]) -> list[Answer]:
    """Every admin JSON GET route, with its variants, and the POST and DELETE routes that
    change the study, in an order that gives each something to answer."""
    answers: list[Answer] = []
    finished = ids["finished"]
    one = finished[0]

    def call(method: str, route: str, url: str | None = None, **kwargs: Any) -> Any:
        response = client.request(method, url or route, headers=AUTH, **kwargs)
        answers.append(Answer(method, route, response.status_code, response.json()))
        assert response.status_code < 300, (method, url or route, response.text)
        return response.json()

    person = "/api/admin/participants/{participant_id}"
    call("GET", "/api/admin/overview")
    call("GET", "/api/admin/overview", "/api/admin/overview?mode=debug")
    call("GET", "/api/admin/participants")
    call("GET", "/api/admin/participants", "/api/admin/participants?sort=iou&order=asc")
    call("GET", "/api/admin/participants", "/api/admin/participants?flagged=true&per_page=2")
    call("GET", "/api/admin/participants", "/api/admin/participants?status=active&mode=live")
    call("GET", "/api/admin/monitor")
    call("GET", person, f"/api/admin/participants/{one}")
    call("GET", person, f"/api/admin/participants/{ids['active']}")
    reason = {"reason": "failed the attention check"}
    call("POST", person + "/exclude", f"/api/admin/participants/{finished[1]}/exclude", json=reason)
    call("POST", person + "/include", f"/api/admin/participants/{finished[1]}/include", json=reason)
    call("POST", person + "/exclude", f"/api/admin/participants/{finished[2]}/exclude", json=reason)
    call("GET", person, f"/api/admin/participants/{finished[2]}")
    review = person + "/review"
    call("POST", review, f"/api/admin/participants/{one}/review", json={"decision": "approve"})
    call(
        "POST",
        review,
        f"/api/admin/participants/{finished[3]}/review",
        json={"decision": "reject", "reason": "no effort"},
    )
    call(
        "POST",
        review,
        f"/api/admin/participants/{finished[4]}/review",
        json={"decision": "approve", "bonus": "0.25"},
    )
    call("GET", person, f"/api/admin/participants/{one}")
    bulk = {"participant_ids": finished[4:], "decision": "approve"}
    call("POST", "/api/admin/review", json={**bulk, "dry_run": True})
    call("POST", "/api/admin/review", json=bulk)
    call("GET", "/api/admin/payouts")
    call("POST", "/api/admin/payouts", json={"send": False})
    call("POST", "/api/admin/payouts", json={"send": True})
    call("GET", "/api/admin/payouts")
    call("POST", "/api/admin/review", json={**bulk, "send": True})
    call("GET", person, f"/api/admin/participants/{finished[-1]}")
    call("POST", "/api/admin/prolific/returns")
    call("DELETE", person, f"/api/admin/participants/{ids['doomed']}")
    call("POST", "/api/admin/deletions", json={"worker_id": ids["twice"]})
    call("GET", "/api/admin/deletions")
    call("GET", "/api/admin/recruitment")
    call("POST", "/api/admin/recruitment", json={"open": True, "target_per_condition": 20})
    call("POST", "/api/admin/recruitment", json={"open": False})
    call("GET", "/api/admin/analysis")
    call("GET", "/api/admin/analysis", "/api/admin/analysis?unit=participant&include=partial")
    call("GET", "/api/admin/analysis", "/api/admin/analysis?by=draw")
    call("GET", "/api/admin/analysis", "/api/admin/analysis?mode=sandbox")
    call("GET", "/api/admin/human-model")
    call("GET", "/api/admin/human-model", "/api/admin/human-model?robot=A&condition=belief")
    call("GET", "/api/admin/export/dictionary")
    call("GET", "/api/admin/stimuli")
    call("GET", "/api/admin/pilot")
    call("POST", "/api/admin/pilot", json={"n": 2, "seed": 1})
    call("GET", "/api/admin/power", "/api/admin/power?n_per_condition=4&runs=2")
    call("POST", "/api/admin/debug-links", json={"hours": 2})
    call("POST", "/api/admin/preview-links", json={"hours": 2})
    hit_in = {
        "sandbox": False,
        "reward": "0.50",
        "assignments": 3,
        "lifetime_hours": 24,
        "url": "https://study.example.org/study",
    }
    call("POST", "/api/admin/hits/quote", json={**hit_in, "exclude_previous": True})
    created = call("POST", "/api/admin/hits", json=hit_in)
    hit = "/api/admin/hits/{hit_id}"
    hit_id = created["hit"]["hit_id"]
    call(
        "POST",
        hit + "/extend",
        f"/api/admin/hits/{hit_id}/extend",
        json={"add_assignments": 2, "extend_hours": 1},
    )
    call("POST", hit + "/expire", f"/api/admin/hits/{hit_id}/expire", json={})
    call("GET", "/api/admin/hits", "/api/admin/hits?sandbox=false")
    return answers


# -- the schema check ------------------------------------------------------------------------

JSON_TYPES: dict[str, tuple[type, ...]] = {
    "object": (dict,),
    "array": (list,),
    "string": (str,),
    "integer": (int,),
    "number": (int, float),
    "boolean": (bool,),
    "null": (type(None),),
}


def resolve(schema: dict[str, Any], doc: dict[str, Any]) -> dict[str, Any]:
    while "$ref" in schema:
        name = schema["$ref"].removeprefix("#/components/schemas/")
        schema = doc["components"]["schemas"][name]
    return schema


def undeclared(value: Any, schema: dict[str, Any], doc: dict[str, Any], where: str) -> list[str]:
    """Where ``value`` is not what ``schema`` declares: a key of an object that the schema
    does not declare (as ``additionalProperties: false`` everywhere), a required key
    missing, a value of another type or outside its enum; empty when it conforms."""
    schema = resolve(schema, doc)
    for key in ("anyOf", "oneOf"):
        if key in schema:
            tried = [undeclared(value, option, doc, where) for option in schema[key]]
            if any(not problems for problems in tried):
                return []
            return min(tried, key=len)
    if "allOf" in schema:
        return [p for part in schema["allOf"] for p in undeclared(value, part, doc, where)]
    if "const" in schema and value != schema["const"]:
        return [f"{where}: {value!r} is not {schema['const']!r}"]
    if "enum" in schema and value not in schema["enum"]:
        return [f"{where}: {value!r} not in {schema['enum']}"]
    kind = schema.get("type")
    if kind is None:
        return []  # any value (a free-form JSON value)
    kinds = kind if isinstance(kind, list) else [kind]
    fits = [
        k
        for k in kinds
        if isinstance(value, JSON_TYPES[k])
        and not (isinstance(value, bool) and k in ("integer", "number"))
    ]
    if not fits:
        return [f"{where}: {type(value).__name__} {value!r:.60} is not {kind}"]
    problems: list[str] = []
    if isinstance(value, dict):
        properties = schema.get("properties", {})
        extra = schema.get("additionalProperties", not properties)
        if properties and extra is True:
            # an answer's model lets a service's new key through (the page never fails
            # on it), but the contract is the declared keys: an undeclared one is named
            extra = False
        problems += [
            f"{where}: required key {key!r} missing"
            for key in schema.get("required", [])
            if key not in value
        ]
        for key, item in value.items():
            if key in properties:
                problems += undeclared(item, properties[key], doc, f"{where}.{key}")
            elif isinstance(extra, dict):
                problems += undeclared(item, extra, doc, f"{where}[{key!r}]")
            elif extra is not True:
                problems.append(f"{where}: key {key!r} is not declared")
    elif isinstance(value, list) and "items" in schema:
        for index, item in enumerate(value):
            problems += undeclared(item, schema["items"], doc, f"{where}[{index}]")
    return problems


def test_the_check_finds_an_undeclared_key_and_a_wrong_type() -> None:
    doc = {
        "components": {
            "schemas": {
                "Item": {
                    "type": "object",
                    "properties": {"n": {"type": "integer"}, "note": {"type": "string"}},
                    "required": ["n"],
                    "additionalProperties": False,
                }
            }
        }
    }
    schema = {
        "type": "object",
        "properties": {
            "items": {"type": "array", "items": {"$ref": "#/components/schemas/Item"}},
            "by": {"type": "object", "additionalProperties": {"$ref": "#/components/schemas/Item"}},
            "x": {"anyOf": [{"type": "number"}, {"type": "null"}]},
        },
        "additionalProperties": False,
    }
    good = {"items": [{"n": 1}, {"n": 2, "note": "b"}], "by": {"A": {"n": 3}}, "x": None}
    assert undeclared(good, schema, doc, "") == []
    assert undeclared({**good, "new": 1}, schema, doc, "") == [": key 'new' is not declared"]
    nested = {**good, "by": {"A": {"n": 3, "seen": True}}}
    assert undeclared(nested, schema, doc, "") == [".by['A']: key 'seen' is not declared"]
    assert undeclared({**good, "x": "1"}, schema, doc, "") != []
    assert undeclared({"items": [{"n": True}]}, schema, doc, "") != []
    assert undeclared({"items": [{}]}, schema, doc, "") == [".items[0]: required key 'n' missing"]


# -- the contract ----------------------------------------------------------------------------


def admin_operations(doc: dict[str, Any]) -> Iterator[tuple[str, str, dict[str, Any]]]:
    for path, operations in doc["paths"].items():
        if path.startswith("/api/admin"):
            for method, operation in operations.items():
                yield method.upper(), path, operation


def success(operation: dict[str, Any]) -> tuple[str, dict[str, Any]]:
    codes = [code for code in operation["responses"] if code.startswith("2")]
    assert len(codes) == 1, codes
    return codes[0], operation["responses"][codes[0]]


def test_every_admin_route_declares_a_typed_success_response(world: dict[str, Any]) -> None:
    with TestClient(create_app(world["settings"])) as client:
        doc = client.get("/openapi.json").json()
    operations = list(admin_operations(doc))
    assert len(operations) >= 30
    for method, path, operation in operations:
        _code, response = success(operation)
        content = response.get("content")
        assert content, (method, path)
        for media, entry in content.items():
            assert "schema" in entry, (method, path, media)
            schema = resolve(entry["schema"], doc)
            assert schema, (method, path, media, "an untyped response")
            if media == "application/json" and schema.get("type") == "object":
                typed = schema.get("properties") or isinstance(
                    schema.get("additionalProperties"), dict
                )
                assert typed, (method, path, "an untyped object")


def test_every_answer_is_what_its_schema_declares(
    busy: tuple[TestClient, dict[str, Any]],
) -> None:
    client, ids = busy
    answers = exercise(client, ids)
    doc = client.get("/openapi.json").json()
    json_routes = {
        (method, path)
        for method, path, operation in admin_operations(doc)
        if "application/json" in success(operation)[1]["content"]
        and "$ref" in success(operation)[1]["content"]["application/json"]["schema"]
    }
    asked = {(a.method, a.route) for a in answers}
    # Every JSON route is asked at least once (the HITs' and links' routes included).
    assert json_routes - asked == set()
    for answer in answers:
        operation = doc["paths"][answer.route][answer.method.lower()]
        schema = operation["responses"][str(answer.status)]["content"]["application/json"]
        problems = undeclared(answer.body, schema["schema"], doc, f"{answer.method} {answer.route}")
        assert problems == [], problems


def test_a_key_a_service_adds_without_its_model_is_kept_and_fails_the_check(
    world: dict[str, Any], monkeypatch: pytest.MonkeyPatch
) -> None:
    """Never dropped from the answer, and never a failed page: kept, and the schema check
    (what this file's other tests run on every route) names it."""
    from app.services.review import dashboard

    recruitment = dashboard.recruitment
    monkeypatch.setattr(dashboard, "recruitment", lambda s: {**recruitment(s), "new": 1})
    with TestClient(create_app(world["settings"])) as client:
        response = client.get("/api/admin/recruitment", headers=AUTH)
        doc = client.get("/openapi.json").json()
    assert response.status_code == 200 and response.json()["new"] == 1
    schema = doc["paths"]["/api/admin/recruitment"]["get"]["responses"]["200"]["content"]
    problems = undeclared(response.json(), schema["application/json"]["schema"], doc, "GET")
    assert any("new" in problem for problem in problems), problems
