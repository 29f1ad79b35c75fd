"""Model learning and planning FQI: planners' stopping rules, the wrapper, and a learning test."""

from __future__ import annotations

import dataclasses
import warnings

import numpy as np
import pytest

from brl_mujoco.build import make_exploration
from brl_mujoco.config import ExperimentConfig, ExplorationConfig, LearnerConfig, shipped_learners
from brl_mujoco.data import Batch
from brl_mujoco.experiment import Experiment

LEARNERS = shipped_learners()
from brl_mujoco.learn.acceptance import AcceptanceGatedFQI
from brl_mujoco.learn.fqi import FittedQIteration
from brl_mujoco.learn.model_based import ModelBasedFQI
from brl_mujoco.learn.planners import cem, imagine, lookahead_q, naive_exploration, random_shooting, simulate


class LineModel:
    """s' = s + 0.1 * (action - 0.5) * 2 in 1-D; std grows with |s| (sure near 0)."""

    def predict(self, obs, actions):
        mean = obs + np.where(actions == 1, 0.1, -0.1)[:, None]
        return mean, 0.05 * np.abs(obs)

    def normalized_std(self, std):
        return std.max(axis=1) / 0.1


def goal_at_one(states):
    goal = states[:, 0] >= 1.0
    return np.where(goal, 0.0, 0.01), goal


def test_rollouts_stop_at_terminal_and_uncertainty() -> None:
    starts = np.array([[0.75], [0.0], [-1.0]])
    actions = np.array([[1] * 5, [0] * 5, [0] * 5])
    paths = simulate(LineModel(), starts, actions, goal_at_one, tau=0.62)
    # 0.75 -> 0.85 -> 0.95 -> 1.05 enters the goal: kept, terminal, stops.
    assert paths.length[0] == 3 and paths.terminal[0]
    # From 0 leftwards the model stays sure (normalised std 0.5 |s|) for all 5 steps.
    assert paths.length[1] == 5 and not paths.terminal[1]
    # From -1: the steps from -1, -1.1, -1.2 (normalised std 0.6 <= 0.62) are kept, from -1.3 not.
    assert paths.length[2] == 3
    batch = paths.to_batch()
    assert batch.n_synthetic == len(batch) == 11 and batch.n_episodes == 3
    assert batch.terminal.sum() == 1 and batch.truncated.sum() == 2
    assert np.all(batch.cost[batch.terminal] == 0.0)
    # The box stops rollouts too (but not where a terminal set is entered).
    boxed = simulate(LineModel(), starts, actions, goal_at_one, tau=10, low=np.array([-1.05]), high=np.array([1.0]))
    assert boxed.length.tolist() == [3, 5, 0]


def test_optimism_lowers_the_cost_of_the_steps_the_model_is_unsure_of() -> None:
    starts = np.array([[0.0], [-3.0], [0.95]])
    actions = np.array([[1, 1, 1], [1, 1, 1], [1, 1, 1]])
    plain = simulate(LineModel(), starts, actions, goal_at_one, tau=10)
    hopeful = simulate(LineModel(), starts, actions, goal_at_one, tau=10, optimism=0.02)
    np.testing.assert_array_equal(hopeful.states, plain.states)  # the paths are the same; only their costs change
    # From 0: normalised std 0.5 |s| at s = 0, 0.1, 0.2 lowers each step's 0.01 by 0.02 times it.
    np.testing.assert_allclose(hopeful.cost[0], [0.01, 0.009, 0.008])
    # From -3 the std (1.5, 1.45, 1.4) is capped at 1: every step costs 0.01 - 0.02.
    np.testing.assert_allclose(hopeful.cost[1], [-0.01] * 3)
    # A step into a terminal set keeps its cost: 0.95 -> 1.05 is the goal (0), with no bonus.
    assert hopeful.length[2] == 1 and hopeful.terminal[2] and hopeful.cost[2, 0] == 0.0
    for bad in (-0.1, True, "0.1"):
        with pytest.raises(ValueError, match="optimism must be a number >= 0"):
            simulate(LineModel(), starts, actions, goal_at_one, optimism=bad)


def test_planners_generate_valid_synthetic_batches() -> None:
    rng = np.random.default_rng(0)
    starts = rng.uniform(-0.5, 0.9, size=(8, 1))
    naive = naive_exploration(LineModel(), starts, 2, goal_at_one, rng, horizon=6, tau=10)
    assert naive.n_episodes == 16 and np.all(naive.synthetic)
    assert sorted(np.bincount(naive.action[naive.step == 0]).tolist()) == [8, 8]  # every action from every start
    for planner in (random_shooting, cem):
        best = planner(LineModel(), starts, 2, goal_at_one, rng, horizon=12, n_candidates=32, tau=10)
        assert best.n_episodes == 8 and np.all(best.synthetic)
        # Planning towards the goal: every start within reach (6 net right steps of 12) gets there.
        first = best.obs[best.step == 0, 0]
        reached = best.terminal[np.r_[np.flatnonzero(best.step == 0)[1:] - 1, len(best) - 1]]
        assert np.all(reached[first >= 0.4]) and (first >= 0.4).sum() >= 2, planner.__name__


def test_lookahead_q_plans_from_each_first_action() -> None:
    gamma = 0.9
    q = lookahead_q(LineModel(), np.array([[0.85], [-1.0]]), 2, goal_at_one, np.random.default_rng(0), horizon=4,
                    n_candidates=40, gamma=gamma, tau=10)  # fmt: skip
    # From 0.85, right: 0.95, then 1.05 enters the goal (terminal, cost 0); left: 0.75, then three rights.
    np.testing.assert_allclose(q[0], [0.01 * (1 + gamma + gamma**2), 0.01])
    # From -1 the goal is out of reach: both first actions cost 4 steps.
    np.testing.assert_allclose(q[1], [0.01 * (1 + gamma + gamma**2 + gamma**3)] * 2)
    # With a value, a path cut by the horizon adds gamma^H V(s_H): V(s) = -s favours the right.
    q = lookahead_q(LineModel(), np.array([[-1.0]]), 2, goal_at_one, np.random.default_rng(0), horizon=2,
                    n_candidates=40, gamma=gamma, value=lambda s: -s[:, 0], tau=10)  # fmt: skip
    np.testing.assert_allclose(q[0], [0.01 * (1 + gamma) + gamma**2 * 1.0, 0.01 * (1 + gamma) + gamma**2 * 0.8])


class SplitModel:
    """Two 1-D "members" that disagree about action 1 (+0.6 or -0.6); both take action 0 to s - 0.05."""

    n_members = 2

    def predict_member(self, obs, actions, member):
        right = np.where(member == 0, 0.6, -0.6)
        return obs + np.where(actions == 1, right, -0.05)[:, None]

    def predict(self, obs, actions):
        both = [self.predict_member(obs, actions, np.full(len(obs), k)) for k in range(2)]
        return np.mean(both, axis=0), np.std(both, axis=0)

    def normalized_std(self, std):
        return std.max(axis=1)


def goal_or_fall(states):
    """Goal s >= 1 (cost 0), failure s <= 0 (cost 2), both terminal; 0.01 a step between."""
    goal, fall = states[:, 0] >= 1.0, states[:, 0] <= 0.0
    return np.where(goal, 0.0, np.where(fall, 2.0, 0.01)), goal | fall


def test_particles_score_a_plan_in_every_member_not_in_their_mean() -> None:
    """From s = 0.5, action 1 reaches the goal in one member and falls in the other; its mean goes nowhere."""
    kwargs = {"horizon": 1, "n_candidates": 1, "n_elites": 1, "gamma": 0.9, "value": lambda s: 1 - s[:, 0],
              "tau": np.inf}  # fmt: skip
    obs = np.array([[0.5]])
    mean = lookahead_q(SplitModel(), obs, 2, goal_or_fall, np.random.default_rng(0), **kwargs)
    # In the mean model action 1 stays at 0.5 (0.01 + 0.9 V(0.5)), action 0 goes to 0.45: 1 looks better.
    np.testing.assert_allclose(mean[0], [0.01 + 0.9 * 0.55, 0.01 + 0.9 * 0.5])
    particles = lookahead_q(SplitModel(), obs, 2, goal_or_fall, np.random.default_rng(0), particles=True, **kwargs)
    # Per member, action 1 ends in the goal (0) or the fall (2): a mean of 1, so action 0 is the plan.
    np.testing.assert_allclose(particles[0], [0.01 + 0.9 * 0.55, 1.0])
    with pytest.raises(ValueError, match="tau=inf and optimism=0"):
        simulate(SplitModel(), obs, np.array([[1]]), goal_or_fall, members=np.array([0]))
    with pytest.raises(TypeError, match="predict_member"):
        simulate(LineModel(), obs, np.array([[1]]), goal_at_one, tau=np.inf, members=np.array([0]))


def test_a_guide_scores_each_first_action_followed_by_its_policy_closed_loop() -> None:
    gamma, value = 0.9, lambda s: 1 - s[:, 0]
    one_random = {"n_candidates": 1, "n_elites": 1, "n_iterations": 1, "gamma": gamma, "value": value}
    obs = np.array([[0.65], [0.0]])

    def right(s):
        return np.ones(len(s), np.int64)

    guided = lookahead_q(LineModel(), obs, 2, goal_at_one, np.random.default_rng(0), horizon=4, tau=10, guide=right,
                         **one_random)  # fmt: skip
    # From 0.65, right then right: 0.75, 0.85, 0.95, then 1.05 is the goal (cost 0, terminal);
    # left first: 0.55, then 0.65, 0.75, 0.85 at the horizon, valued 1 - 0.85.
    steps = 0.01 * (1 + gamma + gamma**2)
    np.testing.assert_allclose(guided[0], [steps + 0.01 * gamma**3 + gamma**4 * 0.15, steps])
    # From 0 the goal is out of reach: four steps and V at 0.2 (left first) or 0.4 (right first).
    np.testing.assert_allclose(guided[1], [steps + 0.01 * gamma**3 + gamma**4 * (1 - s) for s in (0.2, 0.4)])
    # One random candidate alone rates no first action better, and some worse (the guide is optimal here).
    unguided = lookahead_q(LineModel(), obs, 2, goal_at_one, np.random.default_rng(0), horizon=4, tau=10, **one_random)
    assert np.all(guided <= unguided + 1e-15) and np.any(guided < unguided - 1e-6)
    # A guide_horizon past the search's follows the guide until it arrives: from 0.05, right first
    # takes 10 steps to 1.05 (the 10th free), left first 12.
    far = lookahead_q(LineModel(), np.array([[0.05]]), 2, goal_at_one, np.random.default_rng(0), horizon=4, tau=10,
                      guide=right, guide_horizon=12, **one_random)  # fmt: skip
    np.testing.assert_allclose(far[0], [0.01 * np.sum(gamma ** np.arange(11)), 0.01 * np.sum(gamma ** np.arange(9))])
    # With particles the guide acts in each member on that member's own states: from 0.3, action 1
    # takes member 0 to 0.9 (then the guide pushes on, +0.6: the goal) and member 1 to -0.3 (a fall).
    split = lookahead_q(SplitModel(), np.array([[0.3]]), 2, goal_or_fall, np.random.default_rng(0), horizon=2,
                        tau=np.inf, particles=True, guide=lambda s: (s[:, 0] > 0.8).astype(np.int64),
                        **one_random)  # fmt: skip
    assert split[0, 1] == pytest.approx(np.mean([0.01 + gamma * 0.0, 2.0]))


def test_imagined_episodes_follow_the_policy_closed_loop_and_branch_every_other_action() -> None:
    def right(s):
        return np.ones(len(s), np.int64)

    rng = np.random.default_rng(0)
    starts = np.array([[0.75], [0.35], [-0.5]])
    batch = imagine(LineModel(), starts, right, 2, goal_at_one, rng, horizon=4)
    paths = [batch.select_episodes([k]) for k in range(3)]
    # 0.75 -> 0.85 -> 0.95 -> 1.05, the goal: 3 steps, the last free and terminal.
    np.testing.assert_allclose(paths[0].next_obs[:, 0], [0.85, 0.95, 1.05], atol=1e-6)  # float32 rows
    assert paths[0].cost.tolist() == [0.01, 0.01, 0.0] and paths[0].terminal.tolist() == [False, False, True]
    # The other two are cut by the horizon (4 steps): truncated, so their last targets bootstrap.
    for path, start in zip(paths[1:], (0.35, -0.5), strict=True):
        np.testing.assert_allclose(path.obs[:, 0], start + 0.1 * np.arange(4), atol=1e-6)
        assert path.truncated.tolist() == [False] * 3 + [True] and not path.terminal.any()
    # Then action 0 from each of the 11 visited states: one-step episodes, bootstrapping.
    branches = batch.select_episodes(np.arange(3, batch.n_episodes))
    assert batch.n_episodes == 3 + 11 and len(batch) == 22 and batch.n_synthetic == 22
    np.testing.assert_allclose(branches.obs, np.concatenate([p.obs for p in paths]))
    np.testing.assert_allclose(branches.next_obs, branches.obs - 0.1, atol=1e-6)
    assert np.all(branches.action == 0) and np.all(branches.truncated) and np.all(branches.step == 0)
    assert len(imagine(LineModel(), starts, right, 2, goal_at_one, rng, horizon=4, branch=False)) == 11
    # The box: from -0.5 leftwards, -0.7 lies outside [-0.65, 1]; so does no branch (-0.4).
    boxed = imagine(LineModel(), starts[2:], lambda s: np.zeros(len(s), np.int64), 2, goal_at_one, rng, horizon=4,
                    low=np.array([-0.65]), high=np.array([1.0]))  # fmt: skip
    np.testing.assert_allclose(boxed.next_obs[:, 0], [-0.6, -0.4], atol=1e-6)
    assert boxed.truncated.all() and boxed.n_episodes == 2
    # In an ensemble each path follows one member, drawn per path: from 0.5 action 1 takes member 0
    # to the goal (1.1) and member 1 to a fall (-0.1), never their mean (0.5); action 0 goes to 0.45 in both.
    split = imagine(SplitModel(), np.full((20, 1), 0.5), right, 2, goal_or_fall, np.random.default_rng(3), horizon=3)
    members = np.random.default_rng(3).integers(0, 2, 20)
    first = split.select_episodes(np.arange(20))
    np.testing.assert_allclose(first.next_obs[:, 0], np.where(members == 0, 1.1, -0.1), atol=1e-6)
    assert set(members) == {0, 1} and first.terminal.all() and first.cost.tolist() == [0.0 if m == 0 else 2.0
                                                                                         for m in members]
    np.testing.assert_allclose(split.next_obs[20:, 0], 0.45, atol=1e-6)
    with pytest.raises(TypeError, match="branch must be True or False"):
        imagine(LineModel(), starts, right, 2, goal_at_one, rng, branch=1)


def _wrapped_trees(value_bounds: tuple[float, float] | None = None, **kwargs) -> tuple[ModelBasedFQI, Batch]:
    from sklearn.ensemble import ExtraTreesRegressor

    from brl_mujoco.learn.models import GPTransitionModel

    rng = np.random.default_rng(1)
    obs = np.cumsum(rng.normal(0, 0.05, size=(61, 1)), axis=0)
    act = rng.integers(0, 2, 60)
    real = Batch.from_episode(obs, act, np.full(60, 0.01), truncated=True)
    fqi = FittedQIteration(ExtraTreesRegressor(n_estimators=5, random_state=0), 2, objective="cost",
                           action_encoding="per_action", n_iterations=2, value_bounds=value_bounds)  # fmt: skip
    kwargs = {"synthetic_ratio": 2.0, **kwargs}
    mb = ModelBasedFQI(fqi, GPTransitionModel(n_actions=2, random_state=0), goal_at_one, horizon=5, tau=0.8,
                       random_state=0, **kwargs)  # fmt: skip
    return mb, real


def test_a_lookahead_learner_acts_on_plans_in_its_model() -> None:
    from brl_mujoco.agents import GreedyPolicy

    one_step = {"horizon": 1, "n_candidates": 1, "n_elites": 1, "n_iterations": 1}
    mb, real = _wrapped_trees(lookahead=one_step)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        mb.update(real)
    obs = real.obs[:7]
    # A one-step plan: Q(s, a) = cost(s') + gamma min_a' Q_fitted(s', a') at the model's s' (0 if terminal).
    expected = np.empty((7, 2))
    for a in range(2):
        nxt, _ = mb.model_.predict(obs, np.full(7, a))
        cost, terminal = goal_at_one(nxt)
        expected[:, a] = cost + np.where(terminal, 0.0, mb.fqi.gamma * mb.fqi.q_values(nxt).min(axis=1))
    np.testing.assert_allclose(mb.q_values(obs), expected)
    np.testing.assert_array_equal(mb(obs), mb.q_values(obs))
    np.testing.assert_array_equal(GreedyPolicy(mb)(obs), expected.argmin(axis=1))
    assert not np.allclose(mb.q_values(obs), mb.fqi.q_values(obs))  # the plans, not the fitted Q
    # Optimism: the exploring plans (and the exploring policy) see each uncertain step 0.05 x its
    # normalised std cheaper (terminal steps excepted); the greedy plans are unchanged.
    mb.lookahead = {**one_step, "optimism": 0.05}
    explore = expected.copy()
    for a in range(2):
        nxt, std = mb.model_.predict(obs, np.full(7, a))
        explore[:, a] -= np.where(goal_at_one(nxt)[1], 0.0, 0.05 * np.minimum(mb.model_.normalized_std(std), 1.0))
    np.testing.assert_allclose(mb.q_values(obs), expected)
    np.testing.assert_allclose(mb.exploring_q_values(obs), explore)
    assert (explore.argmin(axis=1) != expected.argmin(axis=1)).any()  # so the policy check below tells them apart
    exploring, _ = make_exploration(ExplorationConfig("epsilon_greedy", {"epsilon": 0.0}), mb, spec=None)
    np.testing.assert_array_equal(exploring(obs, np.random.default_rng(0)), explore.argmin(axis=1))
    with pytest.raises(ValueError, match="lookahead optimism must be a number >= 0, got -1"):
        _wrapped_trees(lookahead={"optimism": -1})
    # `greedy` sets the greedy plans' search alone: here one step, while the exploring plans look 6 ahead.
    six = {"horizon": 6, "n_candidates": 8, "optimism": 0.05}
    mb.lookahead = six
    six_step = mb.exploring_q_values(obs)
    mb.lookahead = {**six, "greedy": one_step}
    np.testing.assert_allclose(mb.q_values(obs), expected)
    np.testing.assert_array_equal(mb.exploring_q_values(obs), six_step)
    assert not np.allclose(six_step, explore)  # so the line above tells the searches apart
    with pytest.raises(ValueError, match="lookahead greedy must be a dict with keys from"):
        _wrapped_trees(lookahead={"greedy": {"optimism": 0.1}})
    # `policies` names the policies that plan; the other acts on the fitted Q.
    mb.lookahead = six
    six_greedy = mb.q_values(obs)
    fitted = mb.fqi.q_values(obs)
    mb.lookahead = {**six, "policies": "greedy"}
    np.testing.assert_array_equal(mb.q_values(obs), six_greedy)
    np.testing.assert_array_equal(mb.exploring_q_values(obs), fitted)
    assert mb.greedy_plans  # so a saved policy is replayed with its model, not read off the regressors
    mb.lookahead = {**six, "policies": "exploring"}
    assert not mb.greedy_plans
    np.testing.assert_array_equal(mb.q_values(obs), fitted)
    np.testing.assert_array_equal(mb.exploring_q_values(obs), six_step)
    assert not np.allclose(six_greedy, fitted)  # so the lines above tell plans from the fitted Q
    with pytest.raises(ValueError, match=r"policies must be one of \['both', 'greedy', 'exploring'\], got 'all'"):
        _wrapped_trees(lookahead={"policies": "all"})
    with pytest.raises(ValueError, match="optimism shapes the exploring plans; with policies 'greedy' there are none"):
        _wrapped_trees(lookahead={"policies": "greedy", "optimism": 0.01})
    with pytest.raises(ValueError, match="greedy sets the greedy plans' search; with policies 'exploring' there are"):
        _wrapped_trees(lookahead={"policies": "exploring", "greedy": {"horizon": 3}})
    # Longer plans are stochastic searches, but reseeded per update: the same observations, the same Q.
    mb.lookahead = {"horizon": 6, "n_candidates": 8}
    np.testing.assert_array_equal(mb.q_values(obs), mb.q_values(obs))
    with pytest.raises(ValueError, match="lookahead must be None or a dict with keys from"):
        _wrapped_trees(lookahead={"depth": 3})
    # Particles need an ensemble's members; the GP model has none.
    with pytest.raises(ValueError, match="particles needs an ensemble model"):
        _wrapped_trees(lookahead={"greedy": {"particles": True}})
    with pytest.raises(TypeError, match="particles must be True or False, got 'yes'"):
        _wrapped_trees(lookahead={"particles": "yes"})
    # `guided`: the plans also score the fitted Q's greedy policy after each first action.
    mb.lookahead = {"horizon": 4, "n_candidates": 1, "n_elites": 1, "n_iterations": 1, "guided": True}
    seed = [mb.random_state, mb.fqi.n_updates_]
    np.testing.assert_array_equal(mb.q_values(obs), lookahead_q(
        mb.model_, obs, 2, goal_at_one, np.random.default_rng(seed), horizon=4, n_candidates=1, n_elites=1,
        n_iterations=1, gamma=mb.fqi.gamma, value=lambda s: mb.fqi.q_values(s).min(axis=1), tau=np.inf,
        guide=mb.fqi.greedy_actions))  # fmt: skip
    with pytest.raises(TypeError, match="guided must be True or False, got 1"):
        _wrapped_trees(lookahead={"greedy": {"guided": 1}})
    _wrapped_trees(lookahead={"guide_horizon": 30, "greedy": {"guided": True}})  # the greedy search is guided
    with pytest.raises(ValueError, match="guide_horizon sets the guide's rollout, but no planning search is guided"):
        _wrapped_trees(lookahead={"guide_horizon": 30, "policies": "exploring", "greedy": {}})
    with pytest.raises(ValueError, match="lookahead: guide_horizon must be an integer >= 1, got 0"):
        _wrapped_trees(lookahead={"guided": True, "guide_horizon": 0})
    mb.lookahead = {"horizon": 0}
    with pytest.raises(ValueError, match="horizon must be an integer >= 1, got 0"):
        mb.q_values(obs)
    fqi = FittedQIteration(mb.fqi.regressor, 2, objective="reward", action_encoding="per_action")
    with pytest.raises(ValueError, match="objective='cost'"):
        ModelBasedFQI(fqi, mb.model, goal_at_one, lookahead={})


IMAGINATION = {"n_episodes": 6, "horizon": 8, "search": {"horizon": 2, "n_candidates": 4, "n_elites": 2,
                                                         "n_iterations": 1}}
BOUNDED = {"value_bounds": (0.0, 0.2), "synthetic_ratio": 0}  # imagination restarts from the upper bound


def test_an_imagining_learner_fits_on_the_real_batch_then_plans_on_that_q_and_fits_again() -> None:
    box = {"start_low": np.array([0.8]), "start_high": np.array([0.9])}  # the goal (1) two steps away
    mb, _ = _wrapped_trees(imagination=IMAGINATION, **BOUNDED, **box)
    rng = np.random.default_rng(1)  # a walk on LineModel's line, through the box: the GP learns it there
    act = (rng.random(60) < 0.6).astype(np.int64)
    obs = np.concatenate([[0.2], 0.2 + np.cumsum(np.where(act == 1, 0.1, -0.1))])[:, None]
    real = Batch.from_episode(obs, act, np.full(60, 0.01), truncated=True)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        mb.update(real)
    assert mb.fits_per_update(1) == 2 and mb.n_updates_ == len(mb.losses_) == 4  # two passes of 2 iterations
    # The same steps one by one: FQI on the real batch, imagine with its Q's plans, FQI on both.
    twin, _ = _wrapped_trees(imagination=IMAGINATION, **BOUNDED, **box)
    twin.model_ = mb.model_
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        twin.fqi.update(real)
        imagined = twin.imagine(real)
        twin.fqi.restart(0.2)  # the second fit afresh from the upper bound (value_bounds)
        twin.fqi.update(real.append(imagined))
    for name in ("obs", "action", "cost", "next_obs", "terminal", "truncated", "episode_id"):
        np.testing.assert_array_equal(getattr(mb.synthetic_, name), getattr(imagined, name))
    np.testing.assert_array_equal(mb.q_values(real.obs), twin.q_values(real.obs))
    assert mb.synthetic_.n_synthetic == len(mb.synthetic_) > 6
    # Six paths: three from the start box, three from real states; each first action is the greedy
    # one of the plans on the Q fitted on the real batch (the plans' seed: [random_state, iterations so far]).
    starts = mb.synthetic_.obs[mb.synthetic_.step == 0][:6]
    assert np.all((starts[:3] >= 0.8) & (starts[:3] <= 0.9)) and np.isin(starts[3:], real.obs).all()
    first_fit, _ = _wrapped_trees(value_bounds=BOUNDED["value_bounds"])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        first_fit.fqi.update(real)
    plans = lookahead_q(mb.model_, starts, 2, goal_at_one, np.random.default_rng([0, 2]), gamma=mb.fqi.gamma,
                        value=lambda s: first_fit.fqi.q_values(s).min(axis=1), tau=np.inf,
                        **IMAGINATION["search"])  # fmt: skip
    np.testing.assert_array_equal(mb.synthetic_.action[mb.synthetic_.step == 0][:6], plans.argmin(axis=1))
    assert np.all(plans[:3, 1] < plans[:3, 0])  # from the box, right is the plan
    # The evaluated policy is the fitted Q's own: no plans at decision time.
    np.testing.assert_array_equal(mb.q_values(real.obs[:5]), mb.fqi.q_values(real.obs[:5]))
    # "visited_box": the other half uniform in the box the real states span, not at those states.
    spread, _ = _wrapped_trees(imagination={**IMAGINATION, "starts": "visited_box"}, **BOUNDED, **box)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        spread.update(real)
    starts = spread.synthetic_.obs[spread.synthetic_.step == 0][3:6]
    assert np.all((starts >= real.obs.min()) & (starts <= real.obs.max())) and not np.isin(starts, real.obs).any()
    # max_real_episodes 1: a second real episode ends the imagination; that update is one fit on the
    # real batch alone, continuing from the last (real + imagined) fit, as the FQI's own update.
    capped, _ = _wrapped_trees(imagination={**IMAGINATION, "max_real_episodes": 1}, **BOUNDED, **box)
    two = real.append(Batch.from_episode(obs[::-1], 1 - act[::-1], np.full(60, 0.01), truncated=True))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        capped.update(real)
        np.testing.assert_array_equal(capped.q_values(real.obs), mb.q_values(real.obs))  # imagined, as mb
        assert capped.fits_per_update(1) == 2 and capped.fits_per_update(2) == 1
        capped.update(two)
        mb.fqi.update(two)
    assert len(capped.synthetic_) == 0 and capped.n_updates_ == len(capped.losses_) == 6
    np.testing.assert_array_equal(capped.q_values(two.obs), mb.q_values(two.obs))
    from sklearn.ensemble import ExtraTreesRegressor

    for fqi, match in ((FittedQIteration(ExtraTreesRegressor(), 2, objective="cost"), "needs an FQI with value_bounds"),
                       (FittedQIteration(ExtraTreesRegressor(), 2, objective="reward", value_bounds=(0, 1)),
                        "needs an FQI with objective='cost'")):  # fmt: skip
        with pytest.raises(ValueError, match=match):
            ModelBasedFQI(fqi, mb.model, goal_at_one, synthetic_ratio=0, imagination=IMAGINATION)


@pytest.mark.parametrize(
    ("imagination", "extra", "error", "match"),
    [({"n_episode": 3}, {}, ValueError, "imagination must be None or a dict with keys from"),
     ({"n_episodes": 0}, {}, ValueError, "n_episodes"), ({"horizon": 2.5}, {}, ValueError, "horizon"),
     ({"branch": 1}, {}, TypeError, "imagination branch must be True or False"),
     ({"search": {"horizn": 3}}, {}, ValueError, "imagination search must be a dict with keys from"),
     ({"search": {"guide_horizon": 3}}, {}, ValueError, "imagination search: guide_horizon"),
     ({"search": {"particles": True}}, {}, ValueError, "particles needs an ensemble model"),
     ({"starts": "box"}, {}, ValueError, "imagination starts must be one of"),
     ({"max_real_episodes": 0}, {}, ValueError, r"max_real_episodes must be an integer >= 1 \(or None\), got 0"),
     ({}, {"synthetic_ratio": 1}, ValueError, "synthetic_ratio must be 0")],
)  # fmt: skip
def test_bad_imagination_names_what_is_allowed(imagination, extra, error, match) -> None:
    with pytest.raises(error, match=match):
        _wrapped_trees(imagination=imagination, **{**BOUNDED, **extra})


def test_the_imagined_learner_imagines_from_the_tasks_start_box_and_acts_on_its_fitted_q() -> None:
    base = LEARNERS["nfq-qbatch-imagined"]
    table = base.to_dict()
    table["model"]["imagination"].update(n_episodes=4, horizon=1.0)  # 20 steps of the mountain car's 50 ms
    table["regressor"]["n_epochs"], table["iterations_per_episode"], table["acceptance"]["n_starts"] = 20, 1, 5
    learner = LearnerConfig.from_dict(table)
    exp = Experiment(ExperimentConfig("brl/MountainCar-v0", learner, episodes=1, seed=0))
    try:
        m = exp.run_episode(evaluate=False)
    finally:
        exp.close()
    mb, spec = exp.fqi, exp.spec
    assert isinstance(mb, ModelBasedFQI) and mb.fits_per_update(1) == 2 and not mb.greedy_plans
    assert mb.fits_per_update(4) == 2 and mb.fits_per_update(5) == 1  # it imagines at its first 4 updates only
    imagined = mb.synthetic_
    starts = imagined.obs[imagined.step == 0][:4]  # the paths come first, then the one-step branches
    assert np.all((starts[:2] >= spec.start.low) & (starts[:2] <= spec.start.high))
    assert mb.imagination["starts"] == "visited_box"  # the others in the box the real states span
    assert np.all((starts[2:] >= exp.batch.obs.min(axis=0)) & (starts[2:] <= exp.batch.obs.max(axis=0)))
    assert imagined.n_synthetic == len(imagined) > 4 and exp.batch.n_synthetic == 0 and m.transitions == len(exp.batch)
    obs = exp.batch.obs[:10]
    np.testing.assert_array_equal(mb.q_values(obs), mb.fqi.q_values(obs))  # the fitted Q acts: no model at run time
    if base.acceptance:  # the gate's ensemble is the imagination's: the same config, seed and real batch
        gate = mb.fqi
        assert isinstance(gate, AcceptanceGatedFQI) and gate.accepted_ == [True]
        assert gate.quorum == 0.6  # a majority of 5 members
        actions = exp.batch.action[:10]
        np.testing.assert_array_equal(gate.model_.predict(obs, actions)[0], mb.model_.predict(obs, actions)[0])


def test_wrapper_plans_on_real_transitions_only() -> None:
    from brl_mujoco.learn.models import GPTransitionModel

    mb, real = _wrapped_trees()
    fake = Batch.from_episode(np.vstack([real.obs[:10], real.next_obs[9:10]]) + 5, real.action[:10], np.zeros(10),
                              synthetic=True)  # fmt: skip
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        mb.update(real.append(fake))
    assert mb.model_.estimators_[0].X_train_.shape[0] == 60  # the model saw the real rows only
    assert 0 < len(mb.synthetic_) <= 120 and mb.synthetic_.n_synthetic == len(mb.synthetic_)
    assert mb.n_updates_ == 2 and len(mb.losses_) == 2 and mb.regressors_ is mb.fqi.regressors_
    obs = real.obs[:3]
    assert mb.q_values(obs).shape == (3, 2) and mb.greedy_actions(obs).shape == (3,)
    np.testing.assert_array_equal(mb.q_values(obs), mb.fqi.q_values(obs))  # no lookahead: the fitted Q
    assert mb.n_actions == 2  # other attributes come from the wrapped FQI
    with pytest.raises(ValueError, match="planner"):
        ModelBasedFQI(mb.fqi, GPTransitionModel(), goal_at_one, planner="mcts")


def test_with_a_decision_period_the_model_learns_and_costs_whole_decisions() -> None:
    table = LEARNERS["model-based-gp"].to_dict()
    table["model"].update(synthetic_ratio=1, horizon=0.75)  # 5 decisions of 0.15 s
    table.update(decision_period=0.15, iterations_per_episode=1, regressor={"type": "extra_trees", "n_estimators": 5})
    exp = Experiment(ExperimentConfig("brl/MountainCar-v0", LearnerConfig.from_dict(table), episodes=1, seed=0))
    gamma = exp.config.gamma
    assert exp.config.action_repeat == 3 and exp.fqi.horizon == 5
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            exp.run_episode(evaluate=False)
        decisions = exp.batch.decisions(3, gamma)
        assert exp.fqi.model_.estimators_[0].X_train_.shape[0] == len(decisions) < len(exp.batch)
        assert exp.fqi.gamma == pytest.approx(gamma**3)
        synthetic, spec = exp.fqi.synthetic_, exp.spec
        assert len(synthetic) > 0
        # A synthetic decision costs what a real one costs: the step cost over the hold...
        hold = 1 + gamma + gamma**2
        outside = ~synthetic.terminal
        assert np.allclose(synthetic.cost[outside], spec.step_cost * hold)
        assert np.allclose(decisions.cost[~decisions.terminal], spec.step_cost * hold)
        # ...and a terminal one its terminal cost, once: past the left wall (failure), in the goal, neither.
        cost, terminal = exp.fqi.outcome(np.array([[-1.3, 0.0], [0.8, 1.0], [-0.5, 0.0]]))
        assert terminal.tolist() == [True, True, False]
        np.testing.assert_allclose(cost, [spec.failure_cost, spec.goal_cost, spec.step_cost * hold])
    finally:
        exp.close()


def _episodes_to(config: ExperimentConfig, rate: float, max_episodes: int) -> tuple[int | None, list[float]]:
    """Episodes until the greedy policy reaches X+ from `rate` of the evaluation starts (None: never)."""
    exp = Experiment(dataclasses.replace(config, episodes=max_episodes))
    rates = []
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            while exp.episode < max_episodes:
                m = exp.run_episode(evaluate=True)
                rates.append(m.success_rate)
                assert m.interaction_seconds == pytest.approx(len(exp.batch) * exp.spec.control_period)
                assert exp.batch.n_synthetic == 0  # the experiment's batch stays real
                if m.success_rate >= rate:
                    return m.episode, rates
    finally:
        exp.close()
    return None, rates


@pytest.mark.slow
def test_model_based_solves_mountain_car_with_fewer_real_episodes() -> None:
    learner = LEARNERS["model-based-gp"]
    config = ExperimentConfig("brl/MountainCar-v0", learner, seed=0)
    solved_at, rates = _episodes_to(config, 0.95, 4)
    assert solved_at is not None, f"model-based success rates per episode: {rates}"
    # Model-free, same learner and seed: not solved within the same number of real episodes.
    free = ExperimentConfig("brl/MountainCar-v0", dataclasses.replace(learner, model=None), seed=0)
    free_at, free_rates = _episodes_to(free, 0.95, solved_at)
    assert free_at is None, f"model-free reached 95% at episode {free_at} ({free_rates}); model-based at {solved_at}"
