"""The Boltzmann noisily-rational simulated human."""

from __future__ import annotations

import numpy as np
import pytest

from planner.game import GameError, GameObject, apply_human_move, new_game
from planner.human import (
    BoltzmannHuman,
    ReachabilityBelief,
    action_values,
    choice_probabilities,
    expected_reward,
    simulate_game,
)

OBJECTS = (
    GameObject("r1", 0.05, 0.10, "red", True),
    GameObject("u1", -0.05, 0.12, "blue", False),
    GameObject("r2", 0.10, 0.02, "green", True),
    GameObject("u2", -0.12, 0.15, "yellow", False),
)
TRUE = [1.0, 0.0, 1.0, 0.0]
WRONG = [0.0, 1.0, 0.0, 1.0]
UNSURE = [0.5, 0.5, 0.5, 0.5]


def test_belief_is_a_product_of_bernoullis() -> None:
    b = ReachabilityBelief.from_probabilities(["a", "b"], [0.2, 0.7])
    assert sum(b.weights) == pytest.approx(1.0)
    assert b.marginal("a") == pytest.approx(0.2)
    assert b.marginal("b") == pytest.approx(0.7)
    with pytest.raises(GameError, match="expected 2"):
        ReachabilityBelief.from_probabilities(["a", "b"], [0.2])


def test_conditioning_on_robot_moves() -> None:
    b = ReachabilityBelief.from_probabilities(["a", "b", "c"], [0.5, 0.5, 0.5])
    left = b.mask(["a", "b"])
    picked_a = b.condition(left, b.bit("a"))
    assert picked_a.marginal("a") == pytest.approx(1.0)
    # a pick of "a" is likelier when "b" is not also a candidate: P(b) falls below 1/2
    assert picked_a.marginal("b") == pytest.approx(1 / 3)
    assert picked_a.marginal("c") == pytest.approx(0.5)  # not on the robot's side of the table
    nothing = b.condition(left, None)
    assert nothing.marginal("a") == pytest.approx(0.0)
    assert nothing.marginal("b") == pytest.approx(0.0)
    outcomes = b.outcome_probabilities(left)
    assert sum(outcomes.values()) == pytest.approx(1.0)
    assert outcomes[None] == pytest.approx(0.25)


def test_action_values_prefer_objects_the_robot_cannot_reach() -> None:
    belief = ReachabilityBelief.from_probabilities([o.id for o in OBJECTS], TRUE)
    q = action_values(new_game(OBJECTS), belief)
    assert q["u1"] == pytest.approx(2.0, abs=1e-4)
    assert q["u2"] == pytest.approx(2.0, abs=1e-4)
    assert q["r1"] == pytest.approx(0.0, abs=1e-4)
    assert list(q) == ["r1", "u1", "r2", "u2"]


@pytest.mark.parametrize("temperature", [0.0, 0.1, 0.5, 2.0, 50.0])
def test_choice_probabilities_sum_to_one(temperature: float) -> None:
    p = choice_probabilities({"a": 1.0, "b": 0.3, "c": -2.0}, temperature)
    assert sum(p.values()) == pytest.approx(1.0)
    assert all(v >= 0 for v in p.values())
    assert p["a"] >= p["b"] >= p["c"]


def test_near_zero_temperature_picks_the_best() -> None:
    p = choice_probabilities({"a": 1.0, "b": 0.9, "c": -2.0}, 1e-3)
    assert p["a"] == pytest.approx(1.0)
    ties = choice_probabilities({"a": 1.0, "b": 1.0, "c": 0.0}, 0.0)
    assert ties == {"a": 0.5, "b": 0.5, "c": 0.0}


def test_high_temperature_is_near_uniform() -> None:
    p = choice_probabilities({"a": 2.0, "b": 0.0, "c": 0.0, "d": 1.0}, 1e4)
    assert all(v == pytest.approx(0.25, abs=1e-3) for v in p.values())


def test_bad_temperature() -> None:
    with pytest.raises(GameError, match="temperature"):
        choice_probabilities({"a": 1.0}, -1.0)


def test_expected_reward_bounds_and_order() -> None:
    rational_true = expected_reward(OBJECTS, TRUE, 0.0)
    assert rational_true == pytest.approx(2.0)
    assert expected_reward(OBJECTS, WRONG, 0.0) == pytest.approx(0.0, abs=1e-6)
    # a clueless human picks at random: P(two unreachable first) = 1/2 * 1/2
    assert expected_reward(OBJECTS, UNSURE, 0.5) == pytest.approx(0.5)
    for t in (0.2, 0.5, 1.0):
        good = expected_reward(OBJECTS, [0.9, 0.2, 0.8, 0.3], t)
        assert expected_reward(OBJECTS, TRUE, t) >= good > expected_reward(OBJECTS, UNSURE, t)
        assert expected_reward(OBJECTS, UNSURE, t) > expected_reward(OBJECTS, WRONG, t)
    # more noise, less reward when the belief is right
    assert expected_reward(OBJECTS, TRUE, 0.2) > expected_reward(OBJECTS, TRUE, 2.0)
    assert expected_reward(OBJECTS, TRUE, 1e4) == pytest.approx(0.5, abs=1e-3)


def test_probabilities_by_id() -> None:
    by_id = dict(zip([o.id for o in OBJECTS], [0.9, 0.2, 0.8, 0.3], strict=True))
    assert expected_reward(OBJECTS, by_id) == expected_reward(OBJECTS, list(by_id.values()))
    with pytest.raises(GameError, match="no probability"):
        expected_reward(OBJECTS, {"r1": 0.5})


def test_expected_reward_matches_sampled_games() -> None:
    probs = [0.8, 0.4, 0.6, 0.3]
    exact = expected_reward(OBJECTS, probs, 0.5)
    rng = np.random.default_rng(2024)
    rewards = [
        simulate_game(OBJECTS, probs, rng, robot_seed=seed, temperature=0.5).reward
        for seed in range(3000)
    ]
    mean = float(np.mean(rewards))
    se = float(np.std(rewards, ddof=1) / np.sqrt(len(rewards)))
    assert abs(mean - exact) < 4 * se


def test_human_updates_its_belief_in_the_game() -> None:
    human = BoltzmannHuman.from_probabilities(OBJECTS, UNSURE, temperature=0.5)
    state = new_game(OBJECTS)
    after, robot = apply_human_move(state, "u1", np.random.default_rng(3))
    human.observe(state, "u1", robot)
    assert human.belief.marginal(str(robot)) == pytest.approx(1.0)
    policy = human.policy(after)
    assert set(policy) == set(after.remaining)
    assert sum(policy.values()) == pytest.approx(1.0)
    pick = human.choose(after, np.random.default_rng(0))
    assert pick in after.remaining


def test_simulated_game_is_reproducible() -> None:
    a = simulate_game(OBJECTS, UNSURE, np.random.default_rng(5), robot_seed=11)
    b = simulate_game(OBJECTS, UNSURE, np.random.default_rng(5), robot_seed=11)
    assert a == b and a.done and a.reward in {2.0, 0.0}
