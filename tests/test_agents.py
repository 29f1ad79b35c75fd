"""Policies over a Q-function (thesis eqs. 2.14-2.18) and the vectorised evaluation."""

from __future__ import annotations

import numpy as np
import pytest

from brl_mujoco.agents import (
    BoltzmannPolicy,
    EpsilonGreedyPolicy,
    GPOptimismPolicy,
    GreedyPolicy,
    StateActionCounts,  # fmt: skip
    UCB1Policy,
)
from brl_mujoco.evaluate import Evaluator

Q = np.array([[1.0, 0.0, 2.0], [3.0, 2.0, 1.0]])


def q_function(obs):
    return Q[np.asarray(obs)[:, 0].astype(int)]


OBS = np.array([[0.0], [1.0]])


def test_greedy_minimises_costs_and_maximises_rewards():
    assert GreedyPolicy(q_function)(OBS).tolist() == [1, 2]
    assert GreedyPolicy(q_function, minimize=False)(OBS).tolist() == [2, 0]


def test_epsilon_greedy_rate_and_decay():
    rng = np.random.default_rng(0)
    policy = EpsilonGreedyPolicy(q_function, 0.3, decay_rate=0.5, min_epsilon=0.1)
    obs = np.zeros((20000, 1))
    non_greedy = (policy(obs, rng) != 1).mean()
    assert abs(non_greedy - 0.3 * 2 / 3) < 0.01  # a random pick is greedy 1/3 of the time
    policy.decay()
    assert policy.epsilon == 0.15
    policy.decay()
    assert policy.epsilon == 0.1
    with pytest.raises(ValueError, match=r"epsilon must be a number in \[0, 1\]"):
        EpsilonGreedyPolicy(q_function, 1.5)


def test_boltzmann_probabilities_follow_the_softmax_of_minus_cost():
    p = BoltzmannPolicy(q_function, temperature=1.0).probabilities(OBS)
    expected = np.exp(-Q) / np.exp(-Q).sum(axis=1, keepdims=True)
    np.testing.assert_allclose(p, expected)
    rng = np.random.default_rng(1)
    draws = BoltzmannPolicy(q_function, temperature=1.0)(np.zeros((30000, 1)), rng)
    np.testing.assert_allclose(np.bincount(draws, minlength=3) / 30000, expected[0], atol=0.01)


def test_ucb1_tries_unvisited_actions_then_balances():
    counts = StateActionCounts(np.array([0.0]), np.array([2.0]), n_actions=3, bins=2)
    policy = UCB1Policy(q_function, counts, c=1.0)
    counts.add(np.array([[0.0], [0.0]]), np.array([1, 2]))
    assert policy(np.array([[0.0]])).tolist() == [0]  # action 0 never tried at this state
    counts.add(np.zeros((50, 1)), np.zeros(50, dtype=int))
    # Q - sqrt(ln 52 / N): action 0: 1 - 0.28; action 1: 0 - 1.99; action 2: 2 - 1.99
    assert policy(np.array([[0.0]])).tolist() == [1]


def test_gp_optimism_prefers_uncertain_rarely_tried_actions():
    counts = StateActionCounts(np.array([0.0]), np.array([2.0]), n_actions=3, bins=2)
    sigma = np.array([[0.1, 0.1, 5.0], [0.1, 0.1, 0.1]])
    policy = GPOptimismPolicy(lambda o: (q_function(o), sigma[o[:, 0].astype(int)]), counts, c=1.0)
    assert policy(OBS).tolist() == [2, 2]  # 2 - 5 < 0 - 0.1 at state 0
    counts.add(np.zeros((10, 1)), np.full(10, 2))
    assert policy(OBS).tolist() == [1, 2]  # bonus shrinks with N(s, a) = 10


def test_evaluator_holds_actions_for_the_decision_period():
    starts = np.array([[-0.8, 0.0], [-0.5, 0.0]])
    asked = []

    def pump(obs):
        asked.append(len(obs))
        return np.where(obs[:, 1] >= 0, 1, 0)

    every_step = Evaluator("brl/MountainCar-v0", start_states=starts, horizon=300)(pump)
    n_asked, asked[:] = len(asked), []
    held = Evaluator("brl/MountainCar-v0", start_states=starts, horizon=300, action_repeat=4)(pump)
    assert n_asked == every_step.steps.max() and len(asked) == np.ceil(held.steps.max() / 4)
    assert held.success[0] and not np.array_equal(held.steps, every_step.steps)  # a different controller
    assert held.test_cost[0] == held.steps[0] - 1  # costs still count control steps
    with pytest.raises(ValueError, match="action_repeat must be an integer >= 1"):
        Evaluator("brl/MountainCar-v0", start_states=starts, action_repeat=0)


def test_evaluator_counts_cls2_test_costs():
    starts = np.array([[0.69, 1.0], [-1.19, -1.5], [-0.8, 0.0], [-0.5, 0.0]])
    ev = Evaluator("brl/MountainCar-v0", start_states=starts, horizon=300)
    result = ev(lambda obs: np.where(obs[:, 1] >= 0, 1, 0))  # push along the velocity
    assert result.success.tolist() == [True, False, True, False]
    assert result.failure.tolist() == [False, True, False, True]  # from the valley floor it overshoots left
    assert result.test_cost[0] == 0.0 and result.steps[0] == 1  # in X+ at once: no step outside it
    assert result.test_cost[1] == 1000.0 and result.test_cost[3] == 1000.0  # CLS2's failure penalty
    assert result.test_cost[2] == result.steps[2] - 1 and 10 < result.steps[2] < 40
    assert result.success_rate == 0.5 and result.mean_test_cost == pytest.approx(result.test_cost.mean())


def test_evaluator_asks_the_policy_for_running_episodes_only():
    starts = np.array([[0.69, 1.0], [-1.19, -1.5], [-0.8, 0.0], [-0.5, 0.0]])
    sizes = []

    def push(obs):
        sizes.append(len(obs))
        return np.where(obs[:, 1] >= 0, 1, 0)

    result = Evaluator("brl/MountainCar-v0", start_states=starts, horizon=300)(push)
    assert sum(sizes) == result.steps.sum() and sizes[0] == 4 and sizes[-1] == 1  # ended ones drop out
    assert sizes == sorted(sizes, reverse=True)
