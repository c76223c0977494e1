"""The admin API's models of the analysis: its selection, the analysis, the human model,
power and pilots (``app/schemas.py`` has their base)."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

from app.schemas import Number, Out
from app.services.analysis.analysis import Unit
from app.services.analysis.observations import Selection
from app.services.analysis.simulated import Response
from app.vocabulary import Mode, Robot, StudyCondition

__all__ = [
    "AnalysisQuery",
    "HumanModelQuery",
    "PilotIn",
]


class PilotIn(BaseModel):
    n: int = Field(default=30, ge=1, le=300)
    seed: int | None = Field(default=None, ge=0, lt=2**32)
    # How the simulated participants read their belief into an estimate
    # (app.services.analysis.simulated): threshold (b > 0.5, the planner's reader) or bernoulli.
    response: Response = "threshold"


# ``?include=partial`` also counts incomplete participants; an empty value is the default.
Include = Literal["", "partial"]


class AnalysisQuery(BaseModel):
    """Which participants an analysis covers, as the API's query and the page's URL say."""

    model_config = ConfigDict(frozen=True)

    include: Include | None = None
    mode: Mode | None = None
    # The unit of analysis: pooled (default: each participant x robot) or participant.
    unit: Unit | None = None
    # ``draw``: also traversal grouped by the draw of its pool each participant saw
    by: Literal["draw"] | None = None

    def selection(self) -> Selection:
        return Selection(mode=self.mode or "live", include_partial=self.include == "partial")

    def analysis_unit(self) -> Unit:
        return self.unit or "pooled"


class HumanModelQuery(AnalysisQuery):
    """The analysis's selection, and optionally one robot and one condition (an empty value:
    all of them)."""

    robot: Literal[Robot, ""] | None = None
    condition: Literal[StudyCondition, ""] | None = None

    def robot_name(self) -> str | None:
        return self.robot or None

    def condition_name(self) -> str | None:
        return self.condition or None


# -- analysis --------------------------------------------------------------------------------


class Described(Out):
    n: int
    mean: Number | None
    se: Number | None
    sd: Number | None
    median: Number | None
    note: str | None = None


class Summaries(Out):
    iou: Described
    reward: Described
    likert: dict[str, Described]


class Counted(Out):
    unit: str
    samples: int = Field(description="What the tests count: pairs, or participants.")
    participants: int
    observations: int = Field(description="Participant x robot pairs.")
    label: str


class ConditionSummaries(Summaries):
    n: Counted


class Kruskal(Out):
    H: Number | None
    p: Number | None
    df: int
    n: int
    epsilon_squared: Number | None
    note: str | None = None
    apa: str | None = None


class MannWhitney(Out):
    U: Number | None
    p: Number | None
    p_holm: Number | None
    n1: int
    n2: int
    rank_biserial: Number | None
    groups: list[str]
    median_x: Number | None = None
    median_y: Number | None = None
    note: str | None = None
    apa: str | None = None


class Compared(Out):
    kruskal: Kruskal
    pairwise: dict[str, MannWhitney] = Field(description="By ``a_vs_b``.")


class Correlation(Out):
    r: Number | None
    p: Number | None
    n: int
    df: int | None = None
    note: str | None = None
    apa: str | None = None


class AgeSummary(Out):
    median: Number | None
    min: Number | None
    max: Number | None
    n: int
    note: str | None = None


class DemographicsSummary(Out):
    n: int
    gender: dict[str, int]
    age: AgeSummary
    apa: str | None = Field(description="The APA sentence; null without participants.")


class Design(Out):
    conditions: list[str]
    probes: bool = Field(description="Every condition has the probe steps.")


class SelectionOut(Out):
    mode: Mode
    include_partial: bool
    excluded: str


class SimulatedFigures(Out):
    iou: Number | None
    iou_queries: Number | None
    reward: Number | None


class DrawStimulus(Out):
    seed: int | None
    simulated: SimulatedFigures | None
    percentile: dict[str, Number] | None = Field(description="Among the reference seeds'.")


class DrawGroup(Summaries):
    stimulus_set_id: int | None
    draw: int
    n: int
    stimulus: DrawStimulus | None


class DrawReport(Out):
    draws: list[DrawGroup]
    tests: dict[str, Kruskal] = Field(description="Per measure, across the robot's draws.")


class AnalysisOut(Out):
    n_participants: int
    n_observations: int
    unit: Unit
    n: Counted
    by_condition: dict[str, ConditionSummaries]
    by_robot_condition: dict[str, dict[str, Summaries]]
    conditions: list[str]
    tests: dict[str, Compared] = Field(description="Per measure, across the conditions.")
    correlations: dict[str, Correlation]
    tests_by_robot: dict[str, dict[str, Compared]]
    demographics: DemographicsSummary
    design: Design
    selection: SelectionOut
    by_draw: dict[str, DrawReport] | None = Field(
        default=None, description="``?by=draw``: traversal grouped by the draw seen, per robot."
    )


class FittedParameter(Out):
    estimate: Number | None
    ci95: list[Number] | None
    fixed: bool | None = None
    open_ends: list[str] | None = Field(
        default=None, description="Interval ends that reached the search's bound."
    )


class StimulusSetRef(Out):
    id: int
    content_hash: str
    planner_version: str | None


class HumanModelOut(Out):
    parameters: dict[str, FittedParameter] = Field(description="gamma, weight, d0, lapse, tau.")
    planner_config: dict[str, Number | None] = Field(
        description="The values the stimuli were planned with."
    )
    n_participants: int
    n_points: int
    log_likelihood: Number | None
    kind: str
    prior: Number
    method: str
    intervals: str
    interval_factors: dict[str, Number]
    converged: bool
    notes: list[str]
    robot: str | None
    condition: str | None
    planner_config_version: str | int | None
    stimulus_sets: list[StimulusSetRef]
    selection: SelectionOut


class PowerOut(Out):
    n_per_condition: int
    runs: int
    alpha: Number
    seed: int
    conditions: list[str]
    power: dict[str, Number] = Field(description="Per test (``measure.test``).")
    monte_carlo_se: dict[str, Number]
    seconds: Number


class PilotResult(Out):
    """A finished run's result; or, ``stale``, the state of a run that stopped reporting."""

    requested: int | None = None
    completed: int | None = None
    errors: list[str] | None = None
    n_errors: int | None = None
    seconds: Number | None = None
    seed: int | None = None
    stale: bool | None = None
    running: bool | None = None
    done: int | None = None
    started_at: Number | None = None
    updated_at: Number | None = None


class PilotStatusOut(Out):
    running: bool
    done: int | None = None
    requested: int | None = None
    started_at: Number | None = Field(default=None, description="Unix seconds.")
    updated_at: Number | None = None
    last: PilotResult | None = Field(default=None, description="The last run's result.")


class PilotStartedOut(PilotStatusOut):
    started: bool = Field(description="False: a pilot was running already.")
