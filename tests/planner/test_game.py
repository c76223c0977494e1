"""The collaboration game's rules, reward and seeded robot."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest

from planner.game import (
    GameError,
    GameObject,
    apply_human_move,
    new_game,
    objects_from_dicts,
    play_round,
    replay,
    robot_rng,
    team_reward,
)

OBJECTS = (
    GameObject("o1", 0.05, 0.10, "red", True),
    GameObject("o2", -0.05, 0.12, "blue", False),
    GameObject("o3", 0.10, 0.02, "green", True),
    GameObject("o4", -0.12, 0.15, "yellow", False),
)


def test_reward_formula() -> None:
    assert team_reward(4, 2) == 2.0
    assert team_reward(4, 3) == 0.0
    assert team_reward(4, 4) == -2.0


def test_new_game_state() -> None:
    state = new_game(OBJECTS)
    assert state.remaining == ("o1", "o2", "o3", "o4")
    assert state.round == 0 and not state.done and state.reward is None
    assert state.robot_reachable_remaining() == ("o1", "o3")


def test_optimal_game_clears_in_two_rounds() -> None:
    state = new_game(OBJECTS)
    rng = np.random.default_rng(0)
    state, pick = apply_human_move(state, "o2", rng)
    assert pick in {"o1", "o3"}
    state, pick2 = apply_human_move(state, "o4", rng)
    assert pick2 in {"o1", "o3"} and pick2 != pick
    assert state.done and state.round == 2 and state.reward == 2.0
    assert [m.to_dict() for m in state.moves] == [
        {"round": 1, "human": "o2", "robot": pick},
        {"round": 2, "human": "o4", "robot": pick2},
    ]


def test_robot_does_nothing_when_it_reaches_nothing() -> None:
    state = new_game(OBJECTS)
    rng = np.random.default_rng(1)
    state, _ = apply_human_move(state, "o1", rng)  # the robot takes o3, its only one
    assert state.moves[-1].robot == "o3"
    state, pick = apply_human_move(state, "o2", rng)
    assert pick is None and state.remaining == ("o4",)
    state, pick = apply_human_move(state, "o4", rng)
    assert pick is None and state.done and state.round == 3 and state.reward == 0.0


def test_states_are_immutable() -> None:
    start = new_game(OBJECTS)
    after, _ = apply_human_move(start, "o2", np.random.default_rng(0))
    assert start.remaining == ("o1", "o2", "o3", "o4") and start.moves == ()
    assert after is not start
    with pytest.raises(AttributeError):
        after.remaining = ()  # type: ignore[misc]


@pytest.mark.parametrize("bad", ["o9", "", "O1"])
def test_unknown_object_is_an_error(bad: str) -> None:
    with pytest.raises(GameError, match="unknown object"):
        apply_human_move(new_game(OBJECTS), bad, np.random.default_rng(0))


def test_taken_object_and_finished_game_are_errors() -> None:
    rng = np.random.default_rng(0)
    state, robot = apply_human_move(new_game(OBJECTS), "o2", rng)
    with pytest.raises(GameError, match="no longer on the table"):
        apply_human_move(state, "o2", rng)
    with pytest.raises(GameError, match="no longer on the table"):
        apply_human_move(state, str(robot), rng)
    state, _ = apply_human_move(state, "o4", rng)
    with pytest.raises(GameError, match="over"):
        apply_human_move(state, "o1", rng)


def test_bad_descriptions() -> None:
    with pytest.raises(GameError):
        new_game([])
    with pytest.raises(GameError, match="unique"):
        new_game([OBJECTS[0], OBJECTS[0]])
    with pytest.raises(GameError, match="reachable"):
        objects_from_dicts([{"id": "a", "x": 0, "y": 0}])


def test_objects_from_dicts_round_trip() -> None:
    assert objects_from_dicts(o.to_dict() for o in OBJECTS) == OBJECTS


def test_robot_policy_is_uniform() -> None:
    counts: Counter[str | None] = Counter()
    for seed in range(4000):
        _, pick = play_round(new_game(OBJECTS), "o2", seed)
        counts[pick] += 1
    assert set(counts) == {"o1", "o3"}
    assert abs(counts["o1"] / 4000 - 0.5) < 0.03


def test_seeded_picks_depend_only_on_seed_and_state() -> None:
    moves = ["o4", "o1", "o2"]
    for seed in range(50):
        a = replay(OBJECTS, moves[:1], seed)
        b = replay(OBJECTS, moves[:1], seed)
        assert a == b
        # the pick of round 1 is the same whatever generator state came before
        fresh = robot_rng(seed, 1)
        _, pick = apply_human_move(new_game(OBJECTS), "o4", fresh)
        assert a.moves[0].robot == pick


def test_replay_matches_round_by_round_play() -> None:
    seed = 12345
    state = new_game(OBJECTS)
    human_moves = []
    while not state.done:
        choice = [i for i in state.remaining if i in {"o2", "o4"}] or list(state.remaining)
        human_moves.append(choice[0])
        state, _ = play_round(state, choice[0], seed)
    assert replay(OBJECTS, human_moves, seed) == state
    assert state.to_dict()["reward"] == state.reward
    assert "reachable" not in state.to_dict()["objects"][0]


def test_seed_sequences_are_accepted() -> None:
    a = replay(OBJECTS, ["o2"], [7, 3])
    b = replay(OBJECTS, ["o2"], [7, 3])
    assert a == b
