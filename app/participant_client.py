"""One client of the participant API, for everything that takes the study by program: the
pilot's simulated participants, the tests' bots and the load benchmark's bots.

It is written without I/O: :func:`take_study` is a generator that yields each request
(:class:`Call`) and receives the server's answer, deciding nothing itself but what the
protocol fixes (the order of the steps, resuming at the server's step, the view clock's
retries); a :class:`Policy` makes the participant's choices. :func:`drive` runs it over
any blocking ``send`` (an ``httpx.Client``, FastAPI's ``TestClient``) and
:func:`drive_async` over an awaitable one (the load benchmark's ``aiohttp``), so the
three share one walk through the API.
"""

from __future__ import annotations

import time
from collections.abc import Awaitable, Callable, Generator, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import httpx


@dataclass(frozen=True)
class Call:
    """One request: ``name`` labels the endpoint (for statistics), ``token`` authenticates."""

    method: str
    path: str
    name: str
    body: Any = None
    token: str | None = None
    # 2xx answers are returned; these statuses are returned too instead of raising.
    accept: tuple[int, ...] = ()

    def headers(self) -> dict[str, str]:
        return {"Authorization": f"Bearer {self.token}"} if self.token else {}


@dataclass(frozen=True)
class Answer:
    status: int
    data: Any


class ApiError(RuntimeError):
    """The server refused a request the walk did not expect it to refuse."""

    def __init__(self, call: Call, status: int, detail: Any) -> None:
        super().__init__(f"{call.method} {call.path}: HTTP {status} {str(detail)[:300]}")
        self.call = call
        self.status = status
        self.detail = detail


@dataclass
class RobotContext:
    """What the participant has seen of one robot so far (filled in as the walk goes)."""

    name: str
    geometry: dict[str, Any] = field(default_factory=dict)
    demos: list[dict[str, Any]] = field(default_factory=list)
    points: list[dict[str, Any]] = field(default_factory=list)
    objects: list[dict[str, Any]] = field(default_factory=list)
    # the game's rounds so far: (human, robot) picks
    moves: list[tuple[str, str | None]] = field(default_factory=list)
    reward: float | None = None


class Policy(Protocol):
    """The participant's choices; everything else is the protocol's."""

    def answers(
        self, questions: Sequence[Mapping[str, Any]], wrong: Sequence[str] | None
    ) -> dict[str, str]:
        """Comprehension answers; ``wrong`` names the ones the last attempt got wrong."""
        ...

    def view_ms(self, demo: Mapping[str, Any]) -> float:
        """How long the player says it played ``demo``."""
        ...

    def estimate(self, robot: RobotContext) -> list[int]: ...

    # A policy may also answer the probes (``probe(robot, t) -> [index, ...]``, probe t
    # coming after demonstrations 0..t-1); one without gives its estimate.

    def pick(self, robot: RobotContext, remaining: Sequence[str]) -> str: ...

    def ratings(self, robot: RobotContext) -> dict[str, int]: ...

    def demographics(self) -> dict[str, Any]: ...


@dataclass(frozen=True)
class Identity:
    worker_id: str
    assignment_id: str
    hit_id: str = ""
    source: str = "mturk"
    mode: str = "live"
    extra: Mapping[str, Any] = field(default_factory=dict)

    def body(self) -> dict[str, Any]:
        return {
            "worker_id": self.worker_id,
            "assignment_id": self.assignment_id,
            "hit_id": self.hit_id,
            "source": self.source,
            "mode": self.mode,
            "consent": True,
            **self.extra,
        }


@dataclass
class Walk:
    """The outcome of a walk: the session, what was seen per robot, the completion."""

    session: dict[str, Any] = field(default_factory=dict)
    robots: dict[str, RobotContext] = field(default_factory=dict)
    completion: dict[str, Any] | None = None
    instruction_attempts: int = 0
    too_soon_retries: int = 0


MAX_QUIZ_ATTEMPTS = 50
Script = Generator[Call | float, Any, Walk]


def take_study(identity: Identity, policy: Policy, until: str = "done") -> Script:
    """The whole study, step by step as the server reports it, from consent to the code,
    with the requests the participant's page makes at each step.

    Yields a :class:`Call` to send (and receives its JSON), or a number of seconds to
    wait (the view clock's ``retry_after_ms``). ``until`` stops before that step kind
    (``"demographics"``: every robot done, nothing sent after). Resumes wherever the
    server's step is, so a walk started again after a crash goes on where it was.
    """
    walk = Walk()
    session = yield Call("POST", "/api/sessions", "POST /api/sessions", identity.body())
    walk.session = dict(session)
    token = session["token"]

    def call(method: str, path: str, name: str, body: Any = None) -> Call:
        return Call(method, path, name, body, token)

    step = session["step"]
    while step["kind"] != until and step["kind"] != "done":
        kind, robot_name = step["kind"], step["robot"]
        if kind == "instructions":
            questions = (yield call("GET", "/api/instructions", "GET /api/instructions"))[
                "questions"
            ]
            wrong: list[str] | None = None
            while True:
                walk.instruction_attempts += 1
                if walk.instruction_attempts > MAX_QUIZ_ATTEMPTS:
                    raise RuntimeError("the comprehension check never passed")
                body = {"answers": policy.answers(questions, wrong)}
                result = yield call("POST", "/api/instructions", "POST /api/instructions", body)
                if result["passed"]:
                    break
                wrong = list(result["wrong"])
            step = result["step"]
            continue
        robot = walk.robots.setdefault(robot_name, RobotContext(robot_name))
        base = f"/api/robots/{robot_name}"
        if kind == "calibration":
            data = yield call("GET", f"{base}/demonstrations", "GET demonstrations")
            robot.geometry, robot.demos = data["robot"], data["demos"]
            for demo in data["demos"]:
                if demo["index"] in data.get("viewed", []):
                    continue
                report = {"demo_index": demo["index"], "duration_ms": policy.view_ms(demo)}
                while True:
                    sent = Call("POST", f"{base}/views", "POST views", report, token, (409,))
                    answer = yield sent
                    detail = answer.get("detail") if isinstance(answer, dict) else None
                    if not (isinstance(detail, dict) and detail.get("message") == "too_soon"):
                        if detail is not None:
                            raise ApiError(sent, 409, detail)
                        break
                    walk.too_soon_retries += 1
                    yield detail["retry_after_ms"] / 1000.0
            step = (yield call("GET", "/api/session", "GET /api/session"))["step"]
        elif kind == "probe":
            if not robot.demos:
                data = yield call("GET", f"{base}/demonstrations", "GET demonstrations")
                robot.geometry, robot.demos = data["robot"], data["demos"]
            if not robot.points:
                robot.points = (yield call("GET", f"{base}/queries", "GET queries"))["points"]
            probe = getattr(policy, "probe", None)
            chosen = probe(robot, step["demo"]) if probe else policy.estimate(robot)
            probed: dict[str, Any] = {"selected": chosen}
            step = (yield call("POST", f"{base}/probe", "POST probe", probed))["step"]
        elif kind == "estimate":
            # As the page does: the board draws the arm from the demos, fetched again
            # only by a walk that did not see this robot's calibration (a resumed one).
            if not robot.demos:
                data = yield call("GET", f"{base}/demonstrations", "GET demonstrations")
                robot.geometry, robot.demos = data["robot"], data["demos"]
            robot.points = (yield call("GET", f"{base}/queries", "GET queries"))["points"]
            selected = {"selected": policy.estimate(robot)}
            step = (yield call("POST", f"{base}/estimate", "POST estimate", selected))["step"]
        elif kind == "collaboration":
            if not robot.demos:
                data = yield call("GET", f"{base}/demonstrations", "GET demonstrations")
                robot.geometry, robot.demos = data["robot"], data["demos"]
            game = yield call("GET", f"{base}/game", "GET game")
            robot.objects = game["objects"]
            robot.moves = [(m["human"], m["robot"]) for m in game["moves"]]
            remaining = list(game["remaining"])
            answer = None
            while remaining:
                pick = policy.pick(robot, remaining)
                move = {"object_id": pick}
                answer = yield call("POST", f"{base}/game/moves", "POST game/moves", move)
                robot.moves.append((answer["human"], answer["robot"]))
                remaining = list(answer["remaining"])
                if answer["done"]:
                    robot.reward = answer["reward"]
                    break
            step = (
                answer["step"]
                if answer is not None
                else (yield call("GET", "/api/session", "GET /api/session"))["step"]
            )
        elif kind == "survey":
            rated = {"ratings": policy.ratings(robot)}
            step = (yield call("POST", f"{base}/survey", "POST survey", rated))["step"]
        elif kind == "demographics":
            about = policy.demographics()
            step = (yield call("POST", "/api/demographics", "POST demographics", about))["step"]
        else:
            raise RuntimeError(f"unknown step kind {kind!r}")
    if step["kind"] == "done" and until == "done":
        walk.completion = yield call("POST", "/api/complete", "POST complete")
    walk.session["step"] = step
    return walk


def _json(response: httpx.Response) -> Any:
    if response.status_code == 204 or not response.content:
        return None
    return response.json()


def drive(
    script: Script,
    client: httpx.Client,
    sleep: Callable[[float], None] = time.sleep,
    on_answer: Callable[[Call, httpx.Response], None] | None = None,
) -> Walk:
    """Run ``script`` over a blocking client (``httpx.Client`` or ``TestClient``)."""
    try:
        request = next(script)
        while True:
            if isinstance(request, float | int):
                sleep(float(request))
                request = script.send(None)
                continue
            response = client.request(
                request.method, request.path, json=request.body, headers=request.headers()
            )
            if on_answer is not None:
                on_answer(request, response)
            data = _json(response)
            if response.status_code >= 400 and response.status_code not in request.accept:
                raise ApiError(request, response.status_code, (data or {}).get("detail"))
            request = script.send(data)
    except StopIteration as stop:
        return stop.value


async def drive_async(
    script: Script,
    send: Callable[[Call], Awaitable[Answer]],
    sleep: Callable[[float], Awaitable[None]],
) -> Walk:
    """Run ``script`` over an awaitable ``send`` (the load benchmark's bots)."""
    try:
        request = next(script)
        while True:
            if isinstance(request, float | int):
                await sleep(float(request))
                request = script.send(None)
                continue
            answer = await send(request)
            if answer.status >= 400 and answer.status not in request.accept:
                raise ApiError(request, answer.status, (answer.data or {}).get("detail"))
            request = script.send(answer.data)
    except StopIteration as stop:
        return stop.value
