"""The participant's answers: each is checked against the step machine and saved, as its
own rows, in the transaction that accepts it.

Every function here takes the participant loaded by the request and claims its row under
the write lock (SQLite ``BEGIN IMMEDIATE``; on PostgreSQL the claiming UPDATE holds the
row), re-reading it if another request changed it since (see
:meth:`~app.services.participant.participant_store.ParticipantStore.claim`), so two tabs answering
at once are serialised and the step can only move forward. A refused answer
(:class:`StepConflict`, :class:`AnswerConflict`, :class:`InvalidAnswer`) rolls the
transaction back: nothing stored changes.
"""

from __future__ import annotations

import math
import secrets
import zlib
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from datetime import datetime, timedelta
from typing import Any, Protocol

from sqlalchemy import Connection

from app.db import connection_write_transaction
from app.services.participant.assignment import close_if_targets_met
from app.services.participant.flow import Step, index_of, step_at
from app.services.participant.participant_state import ParticipantState
from app.services.participant.participant_store import ParticipantStore
from app.services.study.stimuli import RobotView
from app.services.study.study_config import StudyConfig
from app.vocabulary import ADAPTIVE, LIKERT_ITEMS, PROBE, StepKind
from planner.game import GameError, GameState, from_moves, play_round
from planner.stimuli import Demo


class StepConflict(Exception):
    """The answer belongs to a step the participant has not reached (409 with the step)."""

    def __init__(self, message: str, expected: Step) -> None:
        super().__init__(message)
        self.message = message
        self.expected = expected


class TooSoon(StepConflict):
    """A demo view reported before the server's clock allows (409 with ``retry_after_ms``)."""

    def __init__(self, expected: Step, retry_after_ms: int) -> None:
        super().__init__("too_soon", expected)
        self.retry_after_ms = retry_after_ms


class TooManyAnswers(Exception):
    """A participant's rows of one kind reached their cap (429): a script, not a person."""


class AnswerConflict(Exception):
    """The answer contradicts one already accepted, or breaks the game's rules (409)."""


class InvalidAnswer(Exception):
    """The body is well-formed JSON but names something that does not exist (422)."""

    def __init__(self, loc: Sequence[str | int], message: str) -> None:
        super().__init__(message)
        self.loc = tuple(loc)
        self.message = message


class HasStep(Protocol):
    robot_order: list[Any]
    step_index: int
    probe_steps: int


def current_step(participant: HasStep) -> Step:
    return step_at(participant.robot_order, participant.step_index, participant.probe_steps)


def _describe(step: Step) -> str:
    return step.kind if step.robot is None else f"{step.kind} of robot {step.robot}"


def _touch(store: ParticipantStore, participant: ParticipantState, now: datetime) -> None:
    participant.last_seen_at = now
    if participant.status == "abandoned":
        participant.status = "active"
        store.insert("event", dict(participant_id=participant.id, kind="resumed", created_at=now))


def touch(db: Connection, participant: ParticipantState, now: datetime, every: timedelta) -> None:
    """Record that the participant is still here; written at most once per ``every``
    (never once they have completed: their last answer's time stays)."""
    if participant.status == "completed":
        return
    if participant.status != "abandoned" and now - participant.last_seen_at < every:
        return
    store = ParticipantStore(db)
    with connection_write_transaction(db):
        store.claim(participant, now)
        if participant.status != "completed":
            _touch(store, participant, now)
        store.save(participant)


@contextmanager
def _answering(
    db: Connection, participant: ParticipantState, now: datetime, answer: bool = True
) -> Iterator[ParticipantStore]:
    """The write transaction of an answer (``answer=False``: of something the page saw):
    the participant re-read under the lock, and its changed fields written at the end."""
    store = ParticipantStore(db)
    with connection_write_transaction(db):
        store.claim(participant, now)
        if participant.status != "completed":
            _touch(store, participant, now)
        if answer and participant.first_answer_at is None:
            # From now on the arrival's slot is held by the active cutoff, not the
            # reservation (see assignment.counted).
            participant.first_answer_at = now
        yield store
        store.save(participant)


def _position(
    participant: ParticipantState,
    kind: StepKind,
    robot: str | None = None,
    demo: int | None = None,
) -> str:
    """``"current"``, ``"past"``, or a :class:`StepConflict` when the step is still ahead
    (``demo``: which of a robot's calibration or probe steps, with probes)."""
    wanted = index_of(participant.robot_order, kind, robot, participant.probe_steps, demo)
    if participant.step_index < wanted:
        step = current_step(participant)
        target = kind if robot is None else f"{kind} of robot {robot}"
        raise StepConflict(
            f"This answers the {target} step, but the participant is at the "
            f"{_describe(step)} step.",
            step,
        )
    return "current" if participant.step_index == wanted else "past"


def require_unlocked(participant: ParticipantState, robot: str) -> None:
    """A robot's stimuli are served from its calibration step on."""
    _position(participant, "calibration", robot)


def revealed_demos(participant: ParticipantState, robot: str, n_demos: int) -> int:
    """How many of a robot's demonstrations the participant has reached: with probes,
    those up to the current calibration step's (before a probe, those before it); all
    of them otherwise, and once the robot's calibration is over."""
    step = current_step(participant)
    if step.robot != robot or step.demo is None:
        return n_demos
    return step.demo + 1 if step.kind == "calibration" else step.demo


def _advance(
    store: ParticipantStore,
    participant: ParticipantState,
    now: datetime,
    config: StudyConfig | None = None,
) -> None:
    before = current_step(participant)
    participant.step_index += 1
    participant.step_started_at = now
    after = current_step(participant)
    store.insert(
        "event",
        dict(
            participant_id=participant.id,
            kind="step",
            robot=before.robot,
            data={"completed": before.to_dict(), "next": after.to_dict()},
            created_at=now,
        ),
    )
    if after.kind == "done":
        assert config is not None
        participant.status = "completed"
        participant.completed_at = now
        participant.completion_code = completion_code(participant, config)
        store.insert("event", dict(participant_id=participant.id, kind="completed", created_at=now))
        store.save(participant)  # counted as completed by the check below
        close_if_targets_met(store.db)


def completion_code(participant: ParticipantState, config: StudyConfig) -> str:
    """Sandbox and debug runs get a ``TEST-`` code of their own, never the study's
    Prolific code (which would pay whoever presents it)."""
    if participant.mode != "live":
        return f"TEST-{secrets.token_hex(5).upper()}"
    if participant.source == "prolific":
        return config.prolific_code
    return f"CAL-{secrets.token_hex(5).upper()}"


# -- instructions ---------------------------------------------------------------------------


def submit_instructions(
    db: Connection,
    participant: ParticipantState,
    config: StudyConfig,
    answers: Mapping[str, str],
    now: datetime,
) -> tuple[bool, list[str]]:
    choices = config.question_choices()
    for question_id, choice in answers.items():
        if question_id not in choices:
            raise InvalidAnswer(("body", "answers", question_id), "no such question")
        if choice not in choices[question_id]:
            raise InvalidAnswer(
                ("body", "answers", question_id), "not one of the question's choices"
            )
    missing = [q for q in choices if q not in answers]
    if missing:
        raise InvalidAnswer(("body", "answers"), f"every question needs an answer: {missing}")
    wrong = config.wrong_answers(answers)
    with _answering(db, participant, now) as store:
        if _position(participant, "instructions") == "past":
            if wrong:
                raise AnswerConflict("The comprehension check was already passed.")
            return True, []
        attempts = store.instruction_attempts(participant.id)
        if attempts >= MAX_INSTRUCTION_ATTEMPTS:
            raise TooManyAnswers(
                f"The comprehension check was tried {attempts} times, the most this study "
                "accepts. Please return the task."
            )
        store.insert(
            "instruction_attempt",
            dict(
                participant_id=participant.id,
                answers=dict(answers),
                passed=not wrong,
                wrong=wrong,
                created_at=now,
            ),
        )
        if not wrong:
            _advance(store, participant, now)
        elif attempts + 1 >= MAX_INSTRUCTION_ATTEMPTS:
            # Screened out: the study ends here for them, and their condition slot goes to
            # the next arrival (assignment.counted), whatever they do next.
            store.free_slot(participant.id, SCREENED_OUT)
            store.insert(
                "event", dict(participant_id=participant.id, kind="screened_out", created_at=now)
            )
    return not wrong, wrong


# A person needs a handful of attempts and views; rows beyond these caps would only be a
# script filling the database.
MAX_INSTRUCTION_ATTEMPTS = 20
# What ``participant.slot_freed`` says of a participant screened out by that cap.
SCREENED_OUT = "SCREENED-OUT"
MAX_VIEWS_PER_ROBOT = 60


# -- calibration ------------------------------------------------------------------------


def record_view(
    db: Connection,
    participant: ParticipantState,
    robot: RobotView,
    demo_index: int,
    duration_ms: float,
    now: datetime,
    clock: bool = True,
    demos: Sequence[Demo] | None = None,
) -> None:
    """Store a view report. With ``clock`` (the default; debug runs skip it), a report that
    would count a demo as viewed is refused with :class:`TooSoon` while the server's
    own clock shows less time since the calibration step began than the counted demos
    last; nothing is stored then, and the page sends it again after the delay.

    With probes each calibration step shows one demonstration (``demos``: the
    participant's own, for the adaptive condition): a view counts for its own step, and
    a demonstration whose step is still ahead is a :class:`StepConflict`."""
    if demos is None:
        demos = robot.stimuli.demos(participant.condition, participant.draw(robot.name))
    if not 0 <= demo_index < len(demos):
        raise InvalidAnswer(
            ("body", "demo_index"), f"robot {robot.name} has demos 0..{len(demos) - 1}"
        )
    complete = demos[demo_index].counts_as_viewed(duration_ms)
    split = participant.probe_steps > 0
    with _answering(db, participant, now) as store:
        position = _position(participant, "calibration", robot.name, demo_index if split else None)
        reports = store.views(participant.id, robot.name)
        if len(reports) >= MAX_VIEWS_PER_ROBOT:
            raise TooManyAnswers(
                f"Robot {robot.name}'s demonstrations were reported {len(reports)} times, "
                "the most this study accepts."
            )
        viewed = {index for index, was_complete in reports if was_complete}
        # The demonstrations of this step: all of them, or with probes the step's own.
        step_demos = {demo_index} if split else set(range(len(demos)))
        viewed &= step_demos
        if position == "current" and complete and clock and participant.mode != "debug":
            counted = viewed | {demo_index}
            least_s = sum(demos[i].least_view_s for i in counted)
            started = participant.step_started_at or participant.consent_at
            early_s = least_s - (now - started).total_seconds()
            if early_s > 0:
                raise TooSoon(current_step(participant), max(1, math.ceil(1000 * early_s)))
        store.insert(
            "demo_view",
            dict(
                participant_id=participant.id,
                robot=robot.name,
                demo_index=demo_index,
                duration_ms=float(duration_ms),
                complete=complete,
                created_at=now,
            ),
        )
        all_viewed = viewed | {demo_index} >= step_demos
        if position == "current" and complete and all_viewed:
            _advance(store, participant, now)


def viewed_demos(db: Connection, participant: ParticipantState, robot: str) -> list[int]:
    return sorted(ParticipantStore(db).viewed(participant.id, robot))


# -- estimate ---------------------------------------------------------------------------


def submit_estimate(
    db: Connection,
    participant: ParticipantState,
    robot: RobotView,
    selected: Sequence[int],
    now: datetime,
) -> None:
    chosen = _check_selection(robot, selected)
    with _answering(db, participant, now) as store:
        if _position(participant, "estimate", robot.name) == "past":
            stored = store.selected_estimates(participant.id, robot.name)
            if stored != chosen:
                raise AnswerConflict(
                    f"The estimate for robot {robot.name} was already submitted "
                    "and cannot be changed."
                )
            return
        store.insert(
            "estimate",
            *(
                dict(
                    participant_id=participant.id,
                    robot=robot.name,
                    query_index=query["index"],
                    selected=query["index"] in chosen,
                    created_at=now,
                )
                for query in robot.queries
            ),
        )
        _advance(store, participant, now)


# -- probes -------------------------------------------------------------------------------


def _check_selection(robot: RobotView, selected: Sequence[int]) -> set[int]:
    for i, index in enumerate(selected):
        if not 0 <= index < robot.n_queries:
            raise InvalidAnswer(
                ("body", "selected", i), f"query points are 0..{robot.n_queries - 1}"
            )
    if len(set(selected)) != len(selected):
        raise InvalidAnswer(("body", "selected"), "each query point may be selected once")
    return set(selected)


def submit_probe(
    db: Connection,
    participant: ParticipantState,
    robot: RobotView,
    selected: Sequence[int],
    now: datetime,
) -> tuple[int, bool]:
    """Store the probe of the current step (probe t, before demonstration t) and return
    ``(t, True)``. For the adaptive condition the pending row of demonstration t is inserted in the
    same transaction, so that it is planned (or falls back) whatever happens next. A
    repeat of the robot's last probe, unchanged, returns ``(its t, False)``; changed, it
    is a 409."""
    chosen = _check_selection(robot, selected)
    with _answering(db, participant, now) as store:
        step = current_step(participant)
        if participant.probe_steps == 0:
            raise StepConflict("This participant's steps have no probes.", step)
        _position(participant, PROBE, robot.name, 1)
        if step.kind == PROBE and step.robot == robot.name:
            assert step.demo is not None
            store.insert(
                "probe",
                *(
                    dict(
                        participant_id=participant.id,
                        robot=robot.name,
                        probe=step.demo,
                        query_index=query["index"],
                        selected=query["index"] in chosen,
                        created_at=now,
                    )
                    for query in robot.queries
                ),
            )
            if participant.condition == ADAPTIVE:
                from app.services.adaptive.adaptive import pending_row

                store.insert(
                    "planned_demo", pending_row(participant.id, robot.name, step.demo, now)
                )
            _advance(store, participant, now)
            return step.demo, True
        last = store.latest_probe(participant.id, robot.name)
        if last is None or last[1] != chosen:
            raise AnswerConflict(
                f"The probe for robot {robot.name} was already submitted and cannot be changed."
            )
        return last[0], False


# -- collaboration game -----------------------------------------------------------------


def game_seed(participant: ParticipantState, robot: str) -> list[int]:
    """The robot's moves are seeded per participant and robot (see planner.game)."""
    return [int(participant.game_seed), zlib.crc32(robot.encode())]


def game_state(db: Connection, participant: ParticipantState, robot: RobotView) -> GameState:
    """The game as its stored rounds left it: each round's two picks as recorded (the
    robot's were drawn from the participant's seed when the round was played, so they
    need not be drawn again)."""
    return from_moves(robot.game_objects, ParticipantStore(db).moves(participant.id, robot.name))


def _move_answer(state: GameState) -> dict[str, Any]:
    last = state.moves[-1]
    return {
        "human": last.human,
        "robot": last.robot,
        "remaining": list(state.remaining),
        "round": last.round,
        "done": state.done,
        "reward": state.reward,
    }


def play_move(
    db: Connection,
    participant: ParticipantState,
    robot: RobotView,
    object_id: str,
    now: datetime,
) -> dict[str, Any]:
    with _answering(db, participant, now) as store:
        position = _position(participant, "collaboration", robot.name)
        state = game_state(store.db, participant, robot)
        if state.moves and state.moves[-1].human == object_id:
            return _move_answer(state)  # a replay of the last accepted round
        if position == "past":
            raise AnswerConflict(f"The game with robot {robot.name} is over.")
        try:
            state, pick = play_round(state, object_id, game_seed(participant, robot.name))
        except GameError as exc:
            raise AnswerConflict(f"Object {object_id!r} is not on the table.") from exc
        store.insert(
            "game_move",
            dict(
                participant_id=participant.id,
                robot=robot.name,
                round=state.round,
                human_object=object_id,
                robot_object=pick,
                created_at=now,
            ),
        )
        if state.done:
            store.insert(
                "event",
                dict(
                    participant_id=participant.id,
                    kind="game_over",
                    robot=robot.name,
                    data={"rounds": state.round, "reward": state.reward},
                    created_at=now,
                ),
            )
            _advance(store, participant, now)
        return _move_answer(state)


# -- survey -----------------------------------------------------------------------------


def submit_survey(
    db: Connection,
    participant: ParticipantState,
    robot: RobotView,
    ratings: Mapping[str, int],
    now: datetime,
) -> None:
    with _answering(db, participant, now) as store:
        if _position(participant, "survey", robot.name) == "past":
            stored = store.ratings(participant.id, robot.name)
            if stored != dict(ratings):
                raise AnswerConflict(
                    f"The ratings for robot {robot.name} were already submitted "
                    "and cannot be changed."
                )
            return
        store.insert(
            "rating",
            *(
                dict(
                    participant_id=participant.id,
                    robot=robot.name,
                    item=item,
                    value=int(ratings[item]),
                    created_at=now,
                )
                for item in LIKERT_ITEMS
            ),
        )
        _advance(store, participant, now)


# -- demographics and completion --------------------------------------------------------


def submit_demographics(
    db: Connection,
    participant: ParticipantState,
    config: StudyConfig,
    age: int | None,
    gender: str | None,
    feedback: str | None,
    now: datetime,
) -> None:
    with _answering(db, participant, now) as store:
        if _position(participant, "demographics") == "past":
            if store.demographics(participant.id) != (age, gender, feedback):
                raise AnswerConflict("The demographics were already submitted.")
            return
        store.insert(
            "demographics",
            dict(
                participant_id=participant.id,
                age=age,
                gender=gender,
                feedback=feedback,
                created_at=now,
            ),
        )
        _advance(store, participant, now, config)


def screened_out(db: Connection, participant: ParticipantState) -> bool:
    """Whether the participant is screened out: still at the instructions with as many
    failed comprehension attempts as the study accepts (:data:`MAX_INSTRUCTION_ATTEMPTS`;
    a passed attempt would have moved them on). The study ends there for them."""
    if participant.step_index != 0:
        return False
    return ParticipantStore(db).instruction_attempts(participant.id) >= MAX_INSTRUCTION_ATTEMPTS


def screen_out(participant: ParticipantState, config: StudyConfig) -> dict[str, Any]:
    """What a screened-out participant is given: the study config's Prolific screen-out
    code and its completion URL, for live Prolific participants of a study that has one
    (``prolific.screen_out_code``); otherwise neither (sandbox and debug runs never get a
    study's code)."""
    code = config.prolific_screen_out_code
    if participant.source != "prolific" or participant.mode != "live" or code is None:
        return {"code": None, "url": None}
    return {"code": code, "url": config.prolific_url(code)}


def completion(participant: ParticipantState, config: StudyConfig) -> dict[str, Any]:
    step = current_step(participant)
    if step.kind != "done":
        raise StepConflict(
            f"The study is not finished yet: the participant is at the {_describe(step)} step.",
            step,
        )
    code = participant.completion_code or ""
    live_prolific = participant.source == "prolific" and participant.mode == "live"
    url = config.prolific_url(code) if live_prolific else None
    return {"completion_code": code, "completion_url": url}


# -- what the page reports ------------------------------------------------------------------

CLIENT_EVENT_KINDS = ("page_hidden", "page_visible", "window_resized", "error_shown")
MAX_CLIENT_EVENTS = 500


def record_client_event(
    db: Connection,
    participant: ParticipantState,
    kind: str,
    data: Mapping[str, Any],
    now: datetime,
) -> bool:
    """Store an event the page observed (the tab hidden during a demo, say), tagged with
    the step it happened in. At most :data:`MAX_CLIENT_EVENTS` per participant are kept;
    returns whether this one was."""
    with _answering(db, participant, now, answer=False) as store:
        step = current_step(participant)
        if store.count_events(participant.id, CLIENT_EVENT_KINDS) >= MAX_CLIENT_EVENTS:
            return False
        store.insert(
            "event",
            dict(
                participant_id=participant.id,
                kind=kind,
                robot=step.robot,
                # The server's step tag last: the page cannot rewrite where it was.
                data={**dict(data), "step": step.index},
                created_at=now,
            ),
        )
    return True
