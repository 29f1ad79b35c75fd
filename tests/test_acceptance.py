"""The acceptance gate: model rollout costs against the Evaluator's, and which updates it accepts."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from sklearn.base import BaseEstimator
from sklearn.ensemble import ExtraTreesRegressor

from brl_mujoco.build import build_learner
from brl_mujoco.config import ExperimentConfig, shipped_learners
from brl_mujoco.data import Batch
from brl_mujoco.envs.registry import get_spec
from brl_mujoco.evaluate import Evaluator
from brl_mujoco.experiment import Experiment
from brl_mujoco.learn.acceptance import AcceptanceGatedFQI, rollout_cost
from brl_mujoco.learn.fqi import FittedQIteration
from brl_mujoco.learn.model_based import ModelBasedFQI
from brl_mujoco.learn.planners import lookahead_q

MOUNTAIN_CAR = "brl/MountainCar-v0"
LEARNERS = shipped_learners()


def gate_of(learner, task: str = MOUNTAIN_CAR) -> AcceptanceGatedFQI:
    """The acceptance gate the builder puts around `learner`'s FQI on `task` (unfitted)."""
    return build_learner(ExperimentConfig(task, learner), get_spec(task)).fqi


class ChainModel(BaseEstimator):
    """The integer chain s' = s - 1 (action 0) or s + 1 (action 1), known exactly (fit learns nothing)."""

    def fit(self, obs, actions, next_obs):
        return self

    def predict(self, obs, actions):
        return obs + np.where(actions == 1, 1.0, -1.0)[:, None], np.zeros_like(obs)

    def normalized_std(self, std):  # for the planners: sure everywhere
        return std.max(axis=1)


def chain_outcome(states):
    """Goal s >= 3 (free, terminal), failure s <= -3 (terminal), 1 a step elsewhere."""
    goal, failed = states[:, 0] >= 3, states[:, 0] <= -3
    return np.where(goal, 0.0, 1.0), goal | failed, failed


def right(obs):
    return np.ones(len(obs), np.int64)


def left(obs):
    return np.zeros(len(obs), np.int64)


def test_rollout_cost_counts_steps_to_the_goal_and_charges_failures() -> None:
    starts = np.array([[0.0], [2.0], [-1.0]])
    # Right from 0: 1, 2 (a cost each), 3 enters the goal (free); from 2 straight in; from -1: 4 steps.
    np.testing.assert_array_equal(rollout_cost(ChainModel(), starts, right, chain_outcome, horizon=10,
                                               failure_cost=100.0), [2.0, 0.0, 3.0])  # fmt: skip
    # Left from 0 reaches -3: the whole path costs failure_cost, as in the Evaluator.
    np.testing.assert_array_equal(rollout_cost(ChainModel(), starts, left, chain_outcome, horizon=10,
                                               failure_cost=100.0), [100.0, 100.0, 100.0])  # fmt: skip
    # Out of steps: the steps so far; leaving the box short of a terminal set: a failure.
    np.testing.assert_array_equal(rollout_cost(ChainModel(), starts, right, chain_outcome, horizon=2,
                                               failure_cost=100.0), [2.0, 0.0, 2.0])  # fmt: skip
    boxed = rollout_cost(ChainModel(), starts, right, chain_outcome, horizon=10, failure_cost=100.0,
                         low=np.array([-5.0]), high=np.array([1.5]))  # fmt: skip
    np.testing.assert_array_equal(boxed, [100.0, 0.0, 100.0])  # 2 lies outside; 3 is the goal


@pytest.mark.parametrize(("kwargs", "match"), [({"starts": np.zeros(3)}, "2-D array"),
                                              ({"low": np.zeros(1)}, "both low and high"),
                                              ({"horizon": 0}, "horizon")])  # fmt: skip
def test_rollout_cost_refuses_bad_input(kwargs, match) -> None:
    args = {"starts": np.zeros((3, 1)), "horizon": 5, **kwargs}
    with pytest.raises(ValueError, match=match):
        rollout_cost(ChainModel(), args.pop("starts"), right, chain_outcome, failure_cost=1.0, **args)


class SimulatorModel(BaseEstimator):
    """The MuJoCo mountain car itself as a model: each prediction resets the env to the state and steps it."""

    def fit(self, obs, actions, next_obs):
        return self

    def predict(self, obs, actions):
        env = gym.make(MOUNTAIN_CAR)
        out = np.empty_like(obs)
        for i, (s, a) in enumerate(zip(obs, actions)):
            env.reset(options={"initial_state": s})
            out[i] = env.step(int(a))[0]
        env.close()
        return out, np.zeros_like(obs)


def test_rollout_cost_in_the_simulator_matches_the_evaluator() -> None:
    """The same policy scored in a model that is the task's own dynamics gets the Evaluator's test costs."""
    spec = get_spec(MOUNTAIN_CAR)
    starts = spec.evaluation.start_states[:40]

    def pump(obs):  # push along the velocity: reaches X+ from most starts, fails from some
        return (obs[:, 1] >= 0).astype(np.int64)

    gate = gate_of(LEARNERS["trees"].replace(acceptance={"n_starts": 1}))
    ours = rollout_cost(SimulatorModel(), starts, pump, gate.outcome, horizon=gate.horizon,
                        failure_cost=gate.failure_cost, low=gate.observation_low, high=gate.observation_high)  # fmt: skip
    evaluator = Evaluator(MOUNTAIN_CAR, start_states=starts)
    theirs = evaluator(pump).test_cost
    evaluator.close()
    assert 0 < np.sum(theirs == 1000.0) < len(starts)  # the comparison sees both outcomes
    np.testing.assert_array_equal(ours, theirs)


@pytest.mark.parametrize("source", ["visited", "evaluation"])
def test_validation_starts_come_from_the_chosen_distribution(source) -> None:
    """"visited": half in the start box, half at visited states; "evaluation": uniform in the box the
    evaluation starts span, fresh draws, none of them an evaluation start."""
    spec = get_spec(MOUNTAIN_CAR)
    gate = gate_of(LEARNERS["trees"].replace(acceptance={"n_starts": 400, "starts": source}))
    visited = np.array([[-0.5, 0.0], [-0.9, 0.9], [0.3, 2.0]])  # the last outside the evaluation box
    batch = Batch.from_episode(np.concatenate([visited, [[0.8, 2.5]]]), np.zeros(3, np.int64), np.zeros(3))
    starts = gate.starts(batch, np.random.default_rng(0))
    assert starts.shape == (800, 2)
    test = spec.evaluation.start_states
    low, high = test.min(axis=0), test.max(axis=0)
    in_start_box = np.all((starts >= spec.start.low) & (starts <= spec.start.high), axis=1)
    at_visited = (starts[:, None, :] == batch.obs[None].astype(float)).all(axis=2).any(axis=1)
    if source == "visited":
        assert in_start_box[:400].all() and at_visited[400:].all()
    else:
        assert np.all((starts >= low) & (starts <= high))
        assert in_start_box.mean() < 0.5  # the start box is a quarter of the evaluation box
        np.testing.assert_allclose(starts.min(axis=0), low, atol=0.05)
        np.testing.assert_allclose(starts.max(axis=0), high, atol=0.05)
        assert not (starts[:, None, :] == test[None]).all(axis=2).any()


def chain_batch(goal_right: bool) -> Batch:
    """Every integer state -2..2 with both actions; the goal at +3 (or, for a misleading batch, at -3)."""
    obs = np.repeat(np.arange(-2.0, 3.0), 2)[:, None]
    action = np.tile([0, 1], 5)
    next_obs = obs + np.where(action == 1, 1.0, -1.0)[:, None]
    goal = next_obs[:, 0] == (3 if goal_right else -3)
    end = np.abs(next_obs[:, 0]) == 3
    n = len(obs)
    return Batch.from_arrays(obs=obs, action=action, cost=np.where(goal, 0.0, np.where(end, 1.0, 0.1)),
                             next_obs=next_obs, terminal=end, truncated=np.zeros(n, bool),
                             episode_id=np.arange(n), step=np.zeros(n, np.int64))  # fmt: skip


def test_gate_keeps_the_accepted_policy_when_the_model_rates_the_new_one_worse() -> None:
    fqi = FittedQIteration(ExtraTreesRegressor(n_estimators=10, random_state=0), 2, objective="cost",
                           n_iterations=8, action_encoding="per_action")  # fmt: skip
    gate = AcceptanceGatedFQI(fqi, ChainModel(), chain_outcome, lambda batch, rng: rng.integers(-2, 3, (20, 1)),
                              horizon=10, failure_cost=100.0, random_state=0)  # fmt: skip
    states = np.arange(-2.0, 3.0)[:, None]
    gate.update(chain_batch(goal_right=True))
    assert gate.accepted_ == [True] and gate.scores_[0][1] == np.inf
    np.testing.assert_array_equal(gate.greedy_actions(states), 1)  # heads for the goal the model knows
    accepted = gate.regressors_
    # A misleading batch turns the learner left; in the model every left path fails: not accepted.
    gate.update(chain_batch(goal_right=False))
    assert gate.accepted_ == [True, False]
    new, old = gate.scores_[1]
    assert new == 100.0 and old < new
    np.testing.assert_array_equal(fqi.greedy_actions(states), 0)
    assert gate.regressors_ is accepted
    np.testing.assert_array_equal(gate.greedy_actions(states), 1)
    assert not np.array_equal(gate.q_values(states), gate.exploring_q_values(states))
    np.testing.assert_array_equal(gate.exploring_q_values(states), fqi.q_values(states))
    # The right goal again: the learner comes back, and a policy as good is accepted (no worse).
    gate.update(chain_batch(goal_right=True))
    assert gate.accepted_ == [True, False, True]
    assert all(a is b for a, b in zip(gate.regressors_, fqi.regressors_, strict=True))
    assert gate.n_updates_ == fqi.n_updates_ == 24  # read through from the learner
    gate.fit(chain_batch(goal_right=False))  # from scratch: the first fit is accepted, whatever it scores
    assert gate.accepted_ == [True] and gate.n_updates_ == 8
    np.testing.assert_array_equal(gate.greedy_actions(states), 0)


class SplitChainModel(BaseEstimator):
    """A two-member chain ensemble that agrees on action 1 (s + 1) and splits on action 0: member 0
    jumps to s + 4, member 1 steps to s - 1. The mean, s + 1.5, is what neither member believes."""

    n_members = 2

    def fit(self, obs, actions, next_obs):
        return self

    def predict_member(self, obs, actions, member):
        left = np.where(member == 0, 4.0, -1.0)
        return obs + np.where(actions == 1, 1.0, left)[:, None]

    def predict(self, obs, actions):
        both = [self.predict_member(obs, actions, np.full(len(obs), k)) for k in range(self.n_members)]
        return np.mean(both, axis=0), np.std(both, axis=0)


def test_an_ensemble_gate_rolls_out_each_member_alone_and_rejects_what_only_their_mean_rates_better() -> None:
    starts = np.arange(-2.0, 3.0)[:, None]
    kwargs = {"horizon": 10, "failure_cost": 100.0}
    # Left in member 0 jumps into the goal (one cost from -2, which lands on 2); in member 1 it walks into failure.
    np.testing.assert_array_equal(rollout_cost(SplitChainModel(), starts, left, chain_outcome, members=np.zeros(5, int), **kwargs),
                                  [1.0, 0.0, 0.0, 0.0, 0.0])  # fmt: skip
    np.testing.assert_array_equal(rollout_cost(SplitChainModel(), starts, left, chain_outcome, members=np.ones(5, int), **kwargs),
                                  100.0)  # fmt: skip
    # In the mean model (s + 1.5 a step) left beats right (s + 1) from every start but the goal's neighbour.
    mean_left = rollout_cost(SplitChainModel(), starts, left, chain_outcome, **kwargs)
    mean_right = rollout_cost(SplitChainModel(), starts, right, chain_outcome, **kwargs)
    np.testing.assert_array_equal(mean_left, [3.0, 2.0, 1.0, 1.0, 0.0])
    np.testing.assert_array_equal(mean_right, [4.0, 3.0, 2.0, 1.0, 0.0])
    with pytest.raises(TypeError, match="predict_member"):
        rollout_cost(ChainModel(), starts, left, chain_outcome, members=np.zeros(5, int), **kwargs)
    # The gate: the learner turns left on the misleading batch; scored member by member, rejected.
    fqi = FittedQIteration(ExtraTreesRegressor(n_estimators=10, random_state=0), 2, objective="cost",
                           n_iterations=8, action_encoding="per_action")  # fmt: skip
    gate = AcceptanceGatedFQI(fqi, SplitChainModel(), chain_outcome, lambda batch, rng: starts, random_state=0, **kwargs)
    gate.update(chain_batch(goal_right=True))
    gate.update(chain_batch(goal_right=False))
    np.testing.assert_array_equal(fqi.greedy_actions(starts), 0)
    assert gate.scores_[1] == (np.mean([0.2, 100.0]), 2.0)  # (new, accepted): members' mean of the starts' mean
    assert gate.accepted_ == [True, False]
    np.testing.assert_array_equal(gate.greedy_actions(starts), 1)


@pytest.mark.parametrize(("quorum", "accepted"), [(None, True), (0.5, True), (0.6, False), (1.0, False)])
def test_a_quorum_rejects_a_policy_that_one_members_score_carries(quorum, accepted) -> None:
    """Left on the misleading batch reaches the goal in member 0 (0.2) and fails in member 1 (3.0, a
    cheap failure): its mean (1.6) beats right's 2.0, but in one member of the two only."""
    starts = np.arange(-2.0, 3.0)[:, None]
    fqi = FittedQIteration(ExtraTreesRegressor(n_estimators=10, random_state=0), 2, objective="cost",
                           n_iterations=8, action_encoding="per_action")  # fmt: skip
    gate = AcceptanceGatedFQI(fqi, SplitChainModel(), chain_outcome, lambda batch, rng: starts, horizon=10,
                              failure_cost=3.0, random_state=0, quorum=quorum)  # fmt: skip
    gate.update(chain_batch(goal_right=True))
    gate.update(chain_batch(goal_right=False))
    np.testing.assert_array_equal(fqi.greedy_actions(starts), 0)
    new, old = gate.member_scores_[1]
    np.testing.assert_allclose(new, [0.2, 3.0])
    np.testing.assert_allclose(old, [2.0, 2.0])
    assert gate.scores_[1] == (pytest.approx(1.6), 2.0) and gate.accepted_ == [True, accepted]
    np.testing.assert_array_equal(gate.greedy_actions(starts), 0 if accepted else 1)


@pytest.mark.parametrize(
    ("acceptance", "match"),
    [({"modle": "gp"}, r"\[acceptance.modle\] unknown key; allowed: \["),
     ({"model": "tree"}, r"\[acceptance.model\] expected one of \['gp', 'ensemble'\], got 'tree'"),
     ({"n_starts": 0}, r"\[acceptance.n_starts\] expected an integer >= 1"),
     ({"params": 3}, r"\[acceptance.params\] expected a table"),
     ({"params": {"max_exactt": 10}}, "acceptance params: .*max_exactt"),
     ({"starts": "test"}, r"\[acceptance.starts\] expected one of \['visited', 'evaluation'\], got 'test'"),
     ({"quorum": 0.6}, r"\[acceptance.quorum\] a quorum of members needs model = 'ensemble'"),
     ({"model": "ensemble", "quorum": 1.5}, r"\[acceptance.quorum\] expected a finite number > 0 and <= 1")],
)  # fmt: skip
def test_bad_acceptance_config_names_what_is_allowed(acceptance, match) -> None:
    with pytest.raises(ValueError, match=match):  # the schema's checks, then the model's own when built
        Experiment(ExperimentConfig(task=MOUNTAIN_CAR, learner=LEARNERS["trees"].replace(acceptance=acceptance)))


def chain_plan_outcome(states):
    """`chain_batch`'s costs for the planners: 0 into s >= 3, 1 into s <= -3 (both terminal), 0.1 elsewhere."""
    s = states[:, 0]
    return np.where(s >= 3, 0.0, np.where(s <= -3, 1.0, 0.1)), np.abs(s) >= 3


def test_a_gated_lookahead_plans_greedily_on_the_accepted_q_and_explores_on_the_learners_own() -> None:
    fqi = FittedQIteration(ExtraTreesRegressor(n_estimators=10, random_state=0), 2, objective="cost",
                           n_iterations=8, action_encoding="per_action")  # fmt: skip
    gate = AcceptanceGatedFQI(fqi, ChainModel(), chain_outcome, lambda batch, rng: rng.integers(-2, 3, (20, 1)),
                              horizon=10, failure_cost=100.0, random_state=0)  # fmt: skip
    search = {"horizon": 3, "n_candidates": 2, "n_elites": 1, "n_iterations": 1}
    mb = ModelBasedFQI(gate, ChainModel(), chain_plan_outcome, synthetic_ratio=0, lookahead=search, random_state=0)
    mb.update(chain_batch(goal_right=True))
    mb.update(chain_batch(goal_right=False))  # the misleading batch: the learner turns left, the gate keeps right
    assert gate.accepted_ == [True, False]
    states = np.arange(-2.0, 3.0)[:, None]
    seed = [0, fqi.n_updates_]

    def plans(q, guide=None, **far):
        return lookahead_q(ChainModel(), states, 2, chain_plan_outcome, np.random.default_rng(seed), gamma=fqi.gamma,
                           value=lambda s: q(s).min(axis=1), tau=np.inf, guide=guide, **search, **far)  # fmt: skip

    np.testing.assert_array_equal(mb.q_values(states), plans(gate.q_values))
    np.testing.assert_array_equal(mb.exploring_q_values(states), plans(gate.exploring_q_values))
    assert not np.allclose(mb.q_values(states), mb.exploring_q_values(states))  # so the lines above tell them apart
    # Guided, each plan follows the greedy policy of the Q it reads.
    mb.lookahead = {**search, "guided": True}
    np.testing.assert_array_equal(mb.q_values(states), plans(gate.q_values, gate.greedy_actions))
    np.testing.assert_array_equal(mb.exploring_q_values(states), plans(gate.exploring_q_values, fqi.greedy_actions))
    assert not np.array_equal(gate.greedy_actions(states), fqi.greedy_actions(states))
    # guide_horizon: the guide followed 6 steps, to the chain's ends, not the search's 3.
    mb.lookahead = {**search, "guided": True, "guide_horizon": 6}
    np.testing.assert_array_equal(mb.q_values(states), plans(gate.q_values, gate.greedy_actions, guide_horizon=6))
    assert not np.array_equal(mb.q_values(states), plans(gate.q_values, gate.greedy_actions))
    mb.fit(chain_batch(goal_right=False))  # from scratch: the gate's history too
    assert gate.accepted_ == [True] and gate.n_updates_ == 8


def test_an_imagining_learner_behind_the_gate_is_vetted_once_an_update_on_its_final_fit() -> None:
    fqi = FittedQIteration(ExtraTreesRegressor(n_estimators=10, random_state=0), 2, objective="cost",
                           n_iterations=8, action_encoding="per_action", value_bounds=(0.0, 2.0))  # fmt: skip
    gate = AcceptanceGatedFQI(fqi, ChainModel(), chain_outcome, lambda batch, rng: rng.integers(-2, 3, (20, 1)),
                              horizon=10, failure_cost=100.0, random_state=0)  # fmt: skip
    imagination = {"n_episodes": 4, "horizon": 6, "search": {"horizon": 3, "n_candidates": 2, "n_elites": 1,
                                                             "n_iterations": 1}}  # fmt: skip
    mb = ModelBasedFQI(gate, ChainModel(), chain_plan_outcome, synthetic_ratio=0, imagination=imagination,
                       random_state=0)  # fmt: skip
    plain = ModelBasedFQI(FittedQIteration(ExtraTreesRegressor(n_estimators=10, random_state=0), 2, objective="cost",
                                           n_iterations=8, action_encoding="per_action", value_bounds=(0.0, 2.0)),
                          ChainModel(), chain_plan_outcome, synthetic_ratio=0, imagination=imagination, random_state=0)
    plain.update(chain_batch(goal_right=True))
    mb.update(chain_batch(goal_right=True))
    # The first imagination plans on the learner's own first fit, before the gate has accepted any:
    # the same episodes as without the gate.
    for name in ("obs", "action", "next_obs", "terminal"):
        np.testing.assert_array_equal(getattr(mb.synthetic_, name), getattr(plain.synthetic_, name))
    mb.update(chain_batch(goal_right=False))
    assert len(gate.accepted_) == 2 and fqi.n_updates_ == 32  # two fits of 8 iterations an update, one vetted
    # The misleading batch alone turns the learner left (the test above); the imagined episodes,
    # costed by the task (the goal at +3), keep its final fit heading right, and the gate takes it.
    states = np.arange(-2.0, 3.0)[:, None]
    np.testing.assert_array_equal(fqi.greedy_actions(states), 1)
    assert gate.accepted_ == [True, True]
    np.testing.assert_array_equal(gate.q_values(states), fqi.q_values(states))


def test_an_acceptance_gated_experiment_gates_inside_its_model() -> None:
    learner = LEARNERS["nfq-qbatch-lookahead"].replace(acceptance={"n_starts": 10})
    exp = Experiment(ExperimentConfig(task=MOUNTAIN_CAR, learner=learner))
    assert isinstance(exp.fqi, ModelBasedFQI) and isinstance(exp.fqi.fqi, AcceptanceGatedFQI)
    assert exp.fqi.greedy_plans
    exp.close()


def test_with_a_decision_period_the_gate_scores_decisions_in_control_steps() -> None:
    """Held 2 control steps (0.1 s on the mountain car), a model step is a decision: the evaluation's 300
    steps are 150 decisions, and a decision outside the goal costs 2 steps of the test cost."""
    gate = gate_of(LEARNERS["trees"].replace(acceptance={"model": "gp"}, decision_period=0.1))
    assert gate.horizon == 150
    cost, terminal, failed = gate.outcome(np.array([[-0.5, 0.0], [0.8, 0.0], [-1.3, 0.0]]))
    np.testing.assert_array_equal(cost[:2], [2.0, 0.0])
    assert terminal.tolist() == [False, True, True] and failed.tolist() == [False, False, True]


def test_gated_experiment_explores_with_the_learner_and_evaluates_the_accepted_policy() -> None:
    # 5 trees, 10 starts from each source: the rollouts predict Q once a step (300 steps where they never arrive).
    learner = LEARNERS["trees"].replace(regressor={"type": "extra_trees", "n_estimators": 5}, acceptance={"n_starts": 10})
    config = ExperimentConfig(task=MOUNTAIN_CAR, learner=learner, episodes=2, seed=1)
    assert ExperimentConfig.from_json(config.to_json()) == config
    exp = Experiment(config)
    for _ in range(2):
        exp.run_episode(evaluate=False)
    gate = exp.fqi
    assert isinstance(gate, AcceptanceGatedFQI) and gate.accepted_[0] and len(gate.accepted_) == 2
    assert exp.exploration.q_function == gate.exploring_q_values
    assert np.all(np.isfinite(gate.scores_[1]))
    assert all(a is b for a, b in zip(gate.regressors_, gate.fqi.regressors_, strict=True)) == gate.accepted_[1]
