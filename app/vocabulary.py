"""The study's vocabulary, defined once: conditions, robots, Likert items, modes, sources,
statuses, step kinds and the study's id, each with its ``Literal`` type.

Every module that names one of them imports it from here (the conditions come from the
stimulus bundle's contract, whose planner writes them).
"""

from __future__ import annotations

from itertools import combinations
from typing import Literal, get_args

from planner.stimuli import CONDITIONS, DRAWN, Condition

__all__ = [
    "CATEGORIES",
    "CONDITIONS",
    "ADAPTIVE",
    "CONDITION_PAIRS",
    "DRAWN",
    "LIKERT_ITEMS",
    "LIKERT_STATEMENTS",
    "MODES",
    "ROBOTS",
    "PROBE",
    "ROBOT_STEP_KINDS",
    "BOARD_STEP_KINDS",
    "STEP_KINDS",
    "STEP_LABELS",
    "SOURCES",
    "STATUSES",
    "STUDY_CONDITIONS",
    "STUDY_ID",
    "Category",
    "Condition",
    "LikertItem",
    "Mode",
    "Robot",
    "RobotStepKind",
    "Source",
    "Status",
    "StepKind",
    "StudyCondition",
]

# The conditions a study may run: the bundle's three (the paper's design, the default)
# and the adaptive one, planned live for each participant (docs/protocol.md, section 9).
StudyCondition = Literal[Condition, "adaptive"]
STUDY_CONDITIONS: tuple[StudyCondition, ...] = (*CONDITIONS, "adaptive")
ADAPTIVE: StudyCondition = "adaptive"

Robot = Literal["A", "B", "C"]
ROBOTS: tuple[Robot, ...] = get_args(Robot)

# The four statements each participant rates about each robot, 1-7.
LikertItem = Literal["reachability", "predictability", "reliability", "trust"]
LIKERT_ITEMS: tuple[LikertItem, ...] = get_args(LikertItem)
# Their wording, as the page shows it (it gets them from the server) and the exports'
# data dictionary describes their columns.
LIKERT_STATEMENTS: dict[LikertItem, str] = {
    "reachability": "It is easy to tell where the robot's hand can reach.",
    "predictability": "The robot behaves in a predictable manner.",
    "reliability": "I can rely on the robot to function properly despite its limited capability.",
    "trust": "I trust the robot.",
}

# live: counts; sandbox: MTurk's sandbox; debug: a researcher's or the pilot's run.
Mode = Literal["live", "sandbox", "debug"]
MODES: tuple[Mode, ...] = get_args(Mode)

Source = Literal["mturk", "prolific", "direct"]
SOURCES: tuple[Source, ...] = get_args(Source)

Status = Literal["active", "completed", "abandoned"]
STATUSES: tuple[Status, ...] = get_args(Status)

# The participants list's categories: a status, or excluded (whatever the status).
Category = Literal[Status, "excluded"]
CATEGORIES: tuple[Category, ...] = get_args(Category)

RobotStepKind = Literal["calibration", "estimate", "collaboration", "survey"]
ROBOT_STEP_KINDS: tuple[RobotStepKind, ...] = get_args(RobotStepKind)
# With probes (the adaptive condition, or ``probes: true``) a robot's calibration is split:
# one calibration step per demonstration, each after the first preceded by a probe.
PROBE: Literal["probe"] = "probe"
StepKind = Literal["instructions", RobotStepKind, "probe", "demographics", "done"]
STEP_KINDS: tuple[StepKind, ...] = (
    "instructions",
    *ROBOT_STEP_KINDS[:1],
    PROBE,
    *ROBOT_STEP_KINDS[1:],
    "demographics",
    "done",
)
# What the participant's progress line calls each step (after "Robot X: " on a robot's
# steps), and the steps drawn on a board beside the text (the page's wide layout). The
# page gets both from the server (app/routes/pages.py).
STEP_LABELS: dict[StepKind, str] = {
    "instructions": "Instructions",
    "calibration": "watch the demonstrations",
    "probe": "where can it reach now?",
    "estimate": "where can it reach?",
    "collaboration": "clear the table",
    "survey": "your opinion",
    "demographics": "About you",
    "done": "Finished",
}
BOARD_STEP_KINDS: frozenset[StepKind] = frozenset({*ROBOT_STEP_KINDS, PROBE})

# The pairwise comparisons of the analysis, in the order of the paper's tables.
CONDITION_PAIRS: tuple[tuple[Condition, Condition], ...] = tuple(combinations(CONDITIONS, 2))

# The study's single row of state (recruitment, the active stimulus set).
STUDY_ID = 1
