"""Every researcher page and route on the study's own conditions: with the adaptive
condition in the study config stored with the study, the overview, recruitment, the
participants, the analysis (JSON, page, figures, the human-model menu), power, the
stimuli and the exports' data dictionary all name the four conditions; a participant's
step total counts their own steps. The paper's design looks as it always did."""

from __future__ import annotations

import html
import re
from itertools import combinations
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient

from app.main import create_app
from app.models import Participant, Study
from app.services.analysis import figures
from app.services.analysis.analysis import ROBOTS, analyse
from app.services.study.study_config import load_study_config
from tests.app.admin_factory import (
    AUTH,
    BEST_GAME,
    RATINGS,
    RobotAnswers,
    add_participant,
    reachable_queries,
)
from tests.app.test_admin_api import _log_in
from tests.support.observations import observation_rows

PAPER = ["belief", "static", "traversal"]
FOUR = [*PAPER, "adaptive"]
FOUR_PAIRS = [f"{a}_vs_{b}" for a, b in combinations(FOUR, 2)]


def client_for(world: dict[str, Any]) -> TestClient:
    return TestClient(create_app(world["settings"]))


@pytest.fixture
def four(world: dict[str, Any]) -> dict[str, Any]:
    """The world with the study config that runs the adaptive condition stored with it
    (what ``serve`` stores when ``CALIB_STUDY_CONFIG`` names such a config)."""
    session = world["session"]
    study = session.get(Study, 1)
    study.config = {**load_study_config(None).data, "conditions": FOUR}
    session.commit()
    return world


def completed(world: dict[str, Any], condition: str, fraction: float = 1.0) -> Participant:
    session, stimulus_set = world["session"], world["set"]
    robots = {}
    for robot in ("A", "B", "C"):
        truth = reachable_queries(stimulus_set, robot)
        chosen = truth[: max(1, round(fraction * len(truth)))]
        robots[robot] = RobotAnswers(selected=chosen, moves=BEST_GAME, ratings=RATINGS)
    p = add_participant(session, stimulus_set, condition=condition, robots=robots)
    if condition == "adaptive":
        adaptive_steps(world, p, done=True)
    return p


def adaptive_steps(world: dict[str, Any], p: Participant, done: bool) -> None:
    """An adaptive participant's probe steps (T = 4: three a robot) and, when done, the
    index of their last step (1 + 10 x 3 + 1)."""
    p.probe_steps = 3
    p.step_index = 32 if done else 3
    world["session"].commit()


def test_the_analysis_lists_every_configured_condition_and_its_counts_add_up(
    four: dict[str, Any],
) -> None:
    for condition, fraction in (("belief", 1.0), ("belief", 0.8), ("static", 0.5)):
        completed(four, condition, fraction)
    completed(four, "traversal", 0.6)
    with client_for(four) as client:
        # No adaptive participant yet: the condition is there, empty, with its note.
        result = client.get("/api/admin/analysis", headers=AUTH).json()
        assert result["conditions"] == FOUR
        assert list(result["by_condition"]) == FOUR
        assert result["by_condition"]["adaptive"]["iou"]["note"] == "no observations"
        people = sum(result["by_condition"][c]["n"]["participants"] for c in FOUR)
        assert people == result["n_participants"] == 4
        assert result["design"] == {"conditions": FOUR, "probes": False}
        for robot in ROBOTS:
            assert list(result["by_robot_condition"][robot]) == FOUR
        assert list(result["tests"]["iou"]["pairwise"]) == FOUR_PAIRS
        assert result["tests"]["iou"]["kruskal"]["df"] == 3

        completed(four, "adaptive", 0.9)
        result = client.get("/api/admin/analysis", headers=AUTH).json()
        people = sum(result["by_condition"][c]["n"]["participants"] for c in FOUR)
        assert people == result["n_participants"] == 5
        observations = sum(result["by_condition"][c]["n"]["observations"] for c in FOUR)
        assert observations == result["n_observations"] == 15
        pair = result["tests"]["iou"]["pairwise"]["traversal_vs_adaptive"]
        assert (pair["n1"], pair["n2"]) == (3, 3)

        _log_in(client)
        page = client.get("/admin/analysis").text
        header = page.split('id="means-by-condition"')[1].split("</thead>")[0]
        assert re.findall(r'data-condition="(\w+)"', header) == FOUR
        counted = re.findall(r"\((\d+) participants?\)", header)
        assert sum(int(n) for n in counted) == result["n_participants"]
        tests = page.split('id="tests-all"')[1].split("</thead>")[0]
        assert [k.replace(" vs ", "_vs_") for k in re.findall(r"<th>(\w+ vs \w+):", tests)] == (
            FOUR_PAIRS
        )
        for key in FOUR_PAIRS:
            if apa := result["tests"]["iou"]["pairwise"][key].get("apa"):
                assert html.escape(apa, quote=False) in page
        menu = page.split('<select name="condition">')[1].split("</select>")[0]
        assert re.findall(r'<option value="(\w+)">', menu) == FOUR


def test_the_paper_design_has_its_three_conditions_whatever_the_data(
    world: dict[str, Any],
) -> None:
    completed(world, "belief")
    completed(world, "static")
    with client_for(world) as client:
        result = client.get("/api/admin/analysis", headers=AUTH).json()
        assert result["conditions"] == list(result["by_condition"]) == PAPER
        assert result["design"] == {"conditions": PAPER, "probes": False}
        assert list(result["tests"]["iou"]["pairwise"]) == [
            "belief_vs_static",
            "belief_vs_traversal",
            "static_vs_traversal",
        ]
        # A participant of a condition the stored config no longer names still counts.
        completed(world, "adaptive")
        result = client.get("/api/admin/analysis", headers=AUTH).json()
        assert result["conditions"] == FOUR
        people = sum(result["by_condition"][c]["n"]["participants"] for c in FOUR)
        assert people == result["n_participants"] == 3


def test_a_config_that_lists_the_conditions_in_another_order_names_the_pairs_as_the_paper(
    world: dict[str, Any],
) -> None:
    session = world["session"]
    session.get(Study, 1).config = {"conditions": ["adaptive", "traversal", "belief", "static"]}
    session.commit()
    with client_for(world) as client:
        result = client.get("/api/admin/analysis", headers=AUTH).json()
    assert result["conditions"] == FOUR
    assert list(result["tests"]["iou"]["pairwise"]) == FOUR_PAIRS


def four_conditions(n: int = 30, seed: int = 3) -> list[dict[str, Any]]:
    """Observations where every pair of the four conditions differs on every measure."""
    level = {"belief": 2, "static": 0, "traversal": 1, "adaptive": 3}
    return observation_rows(
        FOUR,
        n,
        iou=lambda rng, c: np.clip(rng.normal(0.15 + 0.22 * level[c], 0.05), 0, 1),
        reward=lambda rng, c: rng.normal(-1.5 + 1.4 * level[c], 0.4),
        likert=lambda rng, c: np.clip(round(1.5 + 1.6 * level[c] + rng.normal(0, 0.4)), 1, 7),
        seed=seed,
    )


@pytest.mark.parametrize("unit", ["pooled", "participant"])
@pytest.mark.parametrize("name", figures.FIGURES)
def test_the_figures_draw_a_bar_of_its_own_colour_per_condition_without_overlap(
    name: str, unit: str
) -> None:
    result = analyse(four_conditions(), unit=unit, conditions=FOUR)  # type: ignore[arg-type]
    fig = figures.build(result, name)
    fig.draw_without_rendering()
    renderer = fig.canvas.get_renderer()  # type: ignore[attr-defined]
    (ax,) = fig.axes
    groups = len(ax.get_xticks())
    bars = sorted(ax.patches, key=lambda bar: bar.get_x())
    assert len(bars) == len(FOUR) * groups
    colours = {tuple(bar.get_facecolor()) for bar in bars}
    assert len(colours) == len(FOUR)
    for i in range(groups):
        group = bars[len(FOUR) * i : len(FOUR) * (i + 1)]
        # Within its group's slot, side by side, and no two bars overlap.
        for bar in group:
            assert i - 0.5 < bar.get_x() and bar.get_x() + bar.get_width() < i + 0.5
        for left, right in zip(group, group[1:], strict=False):
            assert left.get_x() + left.get_width() <= right.get_x() + 1e-9
        assert len({tuple(bar.get_facecolor()) for bar in group}) == len(FOUR)
    (legend,) = fig.legends
    assert [t.get_text() for t in legend.get_texts()] == FOUR
    # A bracket and a star over each of the six significant pairs of every group, clear
    # of the legend and inside the axes.
    brackets = [a for a in (*ax.lines, *ax.texts) if a.get_gid() == figures.BRACKET_GID]
    assert len(brackets) == 2 * 6 * groups
    box = legend.get_window_extent(renderer)
    for artist in brackets:
        extent = artist.get_window_extent(renderer)
        assert not box.overlaps(extent), (name, artist)
        assert ax.bbox.y0 <= extent.y0 and extent.y1 <= ax.bbox.y1 + 1, (name, artist)


def test_the_figure_route_draws_the_study_conditions(four: dict[str, Any]) -> None:
    completed(four, "belief")
    completed(four, "adaptive", 0.5)
    with client_for(four) as client:
        svg = client.get("/api/admin/analysis/figures/iou.svg", headers=AUTH).text
    for condition in FOUR:
        assert f"<!-- {condition} -->" in svg  # the legend's text, as matplotlib writes it


def test_recruitment_waits_for_every_configured_condition(four: dict[str, Any]) -> None:
    with client_for(four) as client:
        out = client.post(
            "/api/admin/recruitment", json={"open": True, "target_per_condition": 1}, headers=AUTH
        ).json()
        assert out["completed_per_condition"] == dict.fromkeys(FOUR, 0)
        for condition in PAPER:
            completed(four, condition)
        state = client.get("/api/admin/recruitment", headers=AUTH).json()
        assert state["completed_per_condition"] == {**dict.fromkeys(PAPER, 1), "adaptive": 0}
        assert state["targets_reached"] is False and state["open"] is True
        overview = client.get("/api/admin/overview", headers=AUTH).json()
        assert list(overview["by_condition"]) == FOUR
        assert overview["by_condition"]["adaptive"] == dict.fromkeys(
            ("active", "completed", "abandoned", "excluded"), 0
        )
        _log_in(client)
        page = client.get("/admin").text
        table = page.split('id="status-table"')[1].split("<tbody>")[1].split("</tbody>")[0]
        assert re.findall(r"<tr><th>(\w+)</th>", table) == FOUR
        assert "0 / 1" in table.split("<th>adaptive</th>")[1]
        completed(four, "adaptive")
        state = client.get("/api/admin/recruitment", headers=AUTH).json()
        assert state["targets_reached"] is True and state["open"] is False


def test_an_adaptive_participants_step_total_counts_their_own_steps(four: dict[str, Any]) -> None:
    done = completed(four, "adaptive")
    paper = completed(four, "belief")
    active = add_participant(four["session"], four["set"], condition="adaptive", status="active")
    adaptive_steps(four, active, done=False)
    with client_for(four) as client:
        detail = client.get(f"/api/admin/participants/{done.public_id}", headers=AUTH).json()
        assert detail["participant"]["step_index"] == 32
        assert detail["participant"]["step_total"] == 33  # 1 + (2 x 4 + 2) x 3 + 2
        other = client.get(f"/api/admin/participants/{paper.public_id}", headers=AUTH).json()
        assert other["participant"]["step_total"] == 15
        listed = client.get("/api/admin/participants?condition=adaptive", headers=AUTH).json()
        assert sorted(i["id"] for i in listed["items"]) == sorted(
            (done.public_id, active.public_id)
        )
        assert {i["step_total"] for i in listed["items"]} == {33}
        (watched,) = client.get("/api/admin/monitor", headers=AUTH).json()["participants"]
        assert watched["step"] == {
            "index": 3,
            "total": 33,
            "kind": "calibration",
            "robot": "A",
            "demo": 1,
        }
        _log_in(client)
        page = client.get(f"/admin/participants/{done.public_id}").text
        assert '<dd id="step">32 / 32</dd>' in page  # the last step, done
        page = client.get(f"/admin/participants/{paper.public_id}").text
        assert '<dd id="step">14 / 14</dd>' in page
        menu = client.get("/admin/participants?condition=adaptive").text
        assert "<option selected>adaptive</option>" in menu
        assert done.public_id in menu and active.public_id in menu
        assert paper.public_id not in menu


def test_power_simulates_the_study_conditions(four: dict[str, Any]) -> None:
    with client_for(four) as client:
        result = client.get("/api/admin/power?n_per_condition=3&runs=1", headers=AUTH).json()
        assert result["conditions"] == FOUR
        assert {f"iou.{k}" for k in FOUR_PAIRS} <= set(result["power"])
        _log_in(client)
        page = client.get("/admin/power?n=3&runs=1").text
        assert "<th>iou.traversal_vs_adaptive</th>" in page
        assert "belief's demonstrations" in page  # what the adaptive condition is simulated as


def test_the_stimulus_viewer_includes_the_adaptive_condition(four: dict[str, Any]) -> None:
    with client_for(four) as client:
        data = client.get("/api/admin/stimuli", headers=AUTH).json()
        _log_in(client)
        page = client.get("/admin/stimuli").text
    for robot in data["robots"].values():
        assert list(robot["conditions"]) == FOUR
        adaptive, belief = robot["conditions"]["adaptive"], robot["conditions"]["belief"]
        # What every adaptive participant starts from and falls back to: belief's demos.
        assert adaptive["demos"] == belief["demos"] and adaptive["beliefs"] == belief["beliefs"]
        assert adaptive["shown_as"] == "belief" and "Planned live" in adaptive["note"]
        assert "note" not in belief
    menu = page.split('id="stim-condition">')[1].split("</select>")[0]
    assert re.findall(r"<option>(\w+)</option>", menu) == FOUR


def test_the_data_dictionary_names_the_study_conditions(four: dict[str, Any]) -> None:
    with client_for(four) as client:
        dictionary = client.get("/api/admin/export/dictionary", headers=AUTH).json()
        _log_in(client)
        page = client.get("/admin/exports").text
    for table in ("participants", "observations"):
        (column,) = [c for c in dictionary[table]["columns"] if c["name"] == "condition"]
        assert column["description"].startswith("belief, static, traversal or adaptive")
        assert html.escape(column["description"]) in page
    (steps,) = [c for c in dictionary["participants"]["columns"] if c["name"] == "step_index"]
    assert "probe" in steps["description"]


def test_the_paper_designs_data_dictionary_names_its_three_conditions(
    world: dict[str, Any],
) -> None:
    with client_for(world) as client:
        dictionary = client.get("/api/admin/export/dictionary", headers=AUTH).json()
    for table in ("participants", "observations"):
        (column,) = [c for c in dictionary[table]["columns"] if c["name"] == "condition"]
        assert column["description"].startswith("belief, static or traversal")
        assert "adaptive" not in column["description"]


def test_a_study_of_one_condition_has_its_summaries_and_says_why_there_is_no_test(
    world: dict[str, Any],
) -> None:
    session = world["session"]
    session.get(Study, 1).config = {"conditions": ["adaptive"]}
    session.commit()
    completed(world, "adaptive", 0.5)
    completed(world, "adaptive", 1.0)
    with client_for(world) as client:
        result = client.get("/api/admin/analysis", headers=AUTH).json()
        assert result["conditions"] == ["adaptive"]
        assert result["by_condition"]["adaptive"]["iou"]["n"] == 6
        kruskal = result["tests"]["iou"]["kruskal"]
        assert kruskal["H"] is None and kruskal["note"] == "one condition: nothing to compare"
        assert result["tests"]["iou"]["pairwise"] == {}
        figure = client.get("/api/admin/analysis/figures/iou.png", headers=AUTH)
        assert figure.status_code == 200 and figure.content.startswith(b"\x89PNG")
        _log_in(client)
        assert client.get("/admin/analysis").status_code == 200
