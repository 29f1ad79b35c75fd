"""Learners on small, seeded budgets: determinism across processes, and learning tests."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys

import gymnasium
import numpy as np
import pytest

from brl_mujoco.config import ExperimentConfig, LearnerFileError, shipped_learners
from brl_mujoco.data import collect_episodes
from brl_mujoco.envs.registry import get_spec
from brl_mujoco.envs.task_maths import cost_to_go_bounds, curriculum_start, failure_hint_states
from brl_mujoco.experiment import Experiment, best_episode

LEARNERS = shipped_learners()

DETERMINISM = """
import json, sys, numpy as np, dataclasses
from brl_mujoco.config import ExperimentConfig, load_learner
from brl_mujoco.experiment import Experiment
learner = dataclasses.replace(load_learner(sys.argv[1]), iterations_per_episode=2)
if learner.regressor.type == "neural":
    learner = learner.replace(regressor={**learner.to_dict()["regressor"], "n_epochs": 30})
exp = Experiment(ExperimentConfig("brl/MountainCar-v0", learner, episodes=2, seed=7, eval_every=100))
for _ in range(2):
    exp.run_episode(evaluate=False)
obs = exp.spec.evaluation.start_states[:200]
print(json.dumps({"batch": exp.batch.digest(), "actions": exp.fqi.greedy_actions(obs).tolist(),
                  "q": exp.fqi.q_values(obs).round(12).tolist()}))
"""


@pytest.mark.parametrize("learner", ["nfq-qbatch", "trees"])
def test_same_seed_gives_identical_batch_and_policy_across_processes(learner):
    runs = [json.loads(subprocess.run([sys.executable, "-c", DETERMINISM, learner], capture_output=True,
                                      text=True, check=True).stdout) for _ in range(2)]  # fmt: skip
    assert runs[0] == runs[1]
    assert len(set(runs[0]["actions"])) == 2, "the learned policy is not constant"


def test_config_round_trips_through_json():
    assert len(LEARNERS) >= 12
    for name, learner in LEARNERS.items():
        config = ExperimentConfig("brl/PendulumSwingup-v0", learner, episodes=3, seed=2)
        assert ExperimentConfig.from_json(config.to_json()) == config, name


@pytest.mark.parametrize(("key", "value"), [("episodes", 0), ("eval_every", 0), ("eval_every", 2.5)])
def test_experiment_refuses_a_bad_budget_or_evaluation_period(key, value):
    config = ExperimentConfig("brl/CartPoleBalance-v0", LEARNERS["trees"], **{key: value})
    with pytest.raises(ValueError, match=rf"ExperimentConfig: {key} must be an integer >= 1.*got {value}"):
        Experiment(config)


def test_metrics_count_interaction_and_keep_the_best():
    learner = dataclasses.replace(LEARNERS["trees"], iterations_per_episode=1)
    exp = Experiment(ExperimentConfig("brl/CartPoleBalance-v0", learner, episodes=2, seed=0))
    metrics = exp.run()
    assert [m.episode for m in metrics] == [1, 2]
    assert metrics[-1].interaction_seconds == pytest.approx(len(exp.batch) * 0.02)
    assert exp.best is best_episode(metrics)  # the run's one selection rule (validation cost first)
    assert np.isfinite(metrics[-1].fqi_loss) and 0 <= metrics[-1].success_rate <= 1


def test_a_decision_period_holds_actions_and_learns_one_row_per_decision():
    learner = dataclasses.replace(LEARNERS["trees"], iterations_per_episode=1, decision_period=0.06)
    exp = Experiment(ExperimentConfig("brl/CartPoleBalance-v0", learner, episodes=2, seed=0))
    assert exp.config.action_repeat == 3  # 60 ms in 20 ms control steps
    metrics = exp.run()
    decisions = exp.batch.decisions(3, exp.config.gamma)  # raises if an action changed inside a hold
    assert len(exp.batch) > 2 * len(decisions)  # the batch keeps every control step...
    assert metrics[-1].interaction_seconds == pytest.approx(len(exp.batch) * 0.02)
    fitted_rows = sum(int(r.estimators_[0].tree_.n_node_samples[0]) for r in exp.fqi.regressors_)
    assert fitted_rows == len(decisions)  # ...and the FQI fits one row per decision (one tree set per action)
    assert exp.fqi.gamma == pytest.approx(exp.config.gamma**3) and exp.evaluator.action_repeat == 3
    assert ExperimentConfig.from_json(exp.config.to_json()).action_repeat == 3


@pytest.mark.parametrize(("task", "gamma", "repeat"), [("brl/MountainCar-v0", 0.95, 1), ("brl/CartPoleBalance-v0", 0.98, 3),
                                                       ("brl/PendulumSwingup-v0", 0.9, 1)])  # fmt: skip
def test_one_learner_file_resolves_its_seconds_with_each_tasks_control_period(task, gamma, repeat):
    """discount_horizon 1 s and decision_period 0.06 s: gamma = 1 - dt / 1 s, decisions in whole steps."""
    config = ExperimentConfig(task, LEARNERS["nfq-qbatch"])
    assert config.gamma == pytest.approx(gamma) and config.action_repeat == repeat
    assert config.decisions(0.6) == round(0.6 / (config.control_period * repeat))


def test_hint_to_goal_states_are_goal_states_inside_the_working_set():
    exp = Experiment(ExperimentConfig("brl/RobotDribble-v0", LEARNERS["nfq-qbatch"], episodes=1))
    try:
        hints, spec = exp.fqi.hint_states, exp.spec
        assert len(hints) == LEARNERS["nfq-qbatch"].hint_to_goal == 100
        assert spec.goal.contains(hints).all() and spec.working.contains(hints).all()  # not ball-lost states
    finally:
        exp.close()
    # CartPoleBalance's goal does not end the episode and bounds only the angle and the position: its
    # hints are the goal's states at rest (the velocities from the start box, 0), not ones about to leave it.
    exp = Experiment(ExperimentConfig("brl/CartPoleBalance-v0", LEARNERS["nfq-qbatch"], episodes=1))
    try:
        hints, spec = exp.fqi.hint_states, exp.spec
        assert len(hints) == 100 and spec.goal.contains(hints).all()
        velocities = [spec.features.index("angular_velocity"), spec.features.index("velocity")]
        np.testing.assert_array_equal(hints[:, velocities], 0.0)
        assert np.ptp(hints[:, spec.features.index("position")]) > 0.05  # spread over the goal's width
    finally:
        exp.close()


def test_failure_hint_states_lie_just_past_the_working_tables_own_edges():
    spec = get_spec("brl/MountainCar-v0")  # [working] sets position >= -1.2 only
    states = failure_hint_states(spec, 300, np.random.default_rng(0))
    assert states.shape == (300, 2) and not spec.working.contains(states).any()
    depth = spec.working.low[0] - states[:, 0]
    assert np.all((depth > 0) & (depth <= 0.05 * 2.2))  # 5% of the working range [-1.2, 1.0] deep
    # The velocity's edges are the observation box's, not a failure the task sets: spread inside them.
    assert spec.working.contains(np.column_stack([np.zeros(300), states[:, 1]])).all() and np.ptp(states[:, 1]) > 10
    pendulum = get_spec("brl/PendulumSwingup-v0")  # a wrapping angle, no [working] table
    with pytest.raises(ValueError, match="needs a failure edge"):
        failure_hint_states(pendulum, 10, np.random.default_rng(0))


def test_hint_to_failure_labels_failure_hints_with_the_failure_cost_and_the_fit_learns_it():
    learner = dataclasses.replace(LEARNERS["nfq-qbatch"], hint_to_failure=100, iterations_per_episode=3)
    exp = Experiment(ExperimentConfig("brl/MountainCar-v0", learner, episodes=1, seed=0))
    try:
        fqi, spec = exp.fqi, exp.spec
        np.testing.assert_array_equal(fqi.hint_targets, np.repeat([0.0, spec.failure_cost], 100))
        assert spec.goal.contains(fqi.hint_states[:100]).all() and not spec.working.contains(fqi.hint_states[100:]).any()
        exp.run_episode(evaluate=False)  # the random episode: it never fails
        assert not exp.batch.terminal.any()
        left_edge = fqi.hint_states[100:][fqi.hint_states[100:, 0] < spec.working.low[0]]
        q = fqi.q_values(left_edge)
        assert np.abs(q - spec.failure_cost).mean() < 0.15  # learned from the hints alone
    finally:
        exp.close()
    with pytest.raises(LearnerFileError, match=r"\[hint_to_failure\] expected an integer >= 0, got -1"):
        learner.replace(hint_to_failure=-1)


@pytest.mark.parametrize("task", ["brl/MountainCar-v0", "brl/CartPoleBalance-v0"])
def test_cost_to_go_bounds_hold_every_observed_return_and_reach_the_learner(task):
    """Every discounted return observed from a state of random episodes lies in the bounds (on the
    mountain car [0, 0.01 / 0.05 + 1]: step costs forever, then a failure), and bounded_values
    hands them to the FQI."""
    spec, gamma = get_spec(task), ExperimentConfig(task, LEARNERS["nfq-qbatch"]).gamma
    low, high = cost_to_go_bounds(spec, gamma)
    if task == "brl/MountainCar-v0":
        assert (low, high) == (0.0, pytest.approx(0.01 / 0.05 + 1.0))
    env = gymnasium.make(task)
    try:
        batch = collect_episodes(env, lambda obs, rng: rng.integers(0, spec.n_actions, len(obs)), 5, seed=0)
    finally:
        env.close()
    for episode in batch.episodes():
        returns = np.zeros(len(episode))
        following = 0.0
        for t in range(len(episode) - 1, -1, -1):
            following = returns[t] = episode.cost[t] + gamma * following
        assert np.all((low <= returns) & (returns <= high))
    with pytest.raises(ValueError, match=r"discount in \[0, 1\)"):
        cost_to_go_bounds(spec, 1.0)
    exp = Experiment(ExperimentConfig(task, dataclasses.replace(LEARNERS["nfq-qbatch"], bounded_values=True)))
    try:
        assert exp.fqi.value_bounds == (low, high)
    finally:
        exp.close()
    exp = Experiment(ExperimentConfig(task, LEARNERS["nfq-qbatch"]))
    try:
        assert exp.fqi.value_bounds is None
    finally:
        exp.close()


def test_start_curriculum_widens_the_training_starts_from_the_goal_to_the_task_start_box():
    """RobotDribble's task file asks for a 20-episode reverse curriculum; every learner follows it."""
    from brl_mujoco.experiment import episode_seed

    # Random actions in every episode (random_episodes=5): no Q-function queries while collecting.
    learner = LEARNERS["trees"].replace(iterations_per_episode=1, random_episodes=5, action_encoding="input",
                                        regressor={"type": "extra_trees", "n_estimators": 5})  # fmt: skip
    config = ExperimentConfig("brl/RobotDribble-v0", learner, episodes=4, seed=3)
    exp = Experiment(config)
    try:
        for _ in range(4):
            exp.run_episode(evaluate=False)
        spec, starts = exp.spec, exp.batch.obs[exp.batch.episode_bounds()[0]]
        n = spec.start_curriculum
        assert n == 20
        centre = np.zeros(spec.n_features)
        centre[spec.features.index("ball_x")] = 0.35  # the goal box within the working set: ball held, at target
        for k in range(4):
            x = np.random.default_rng([episode_seed(3, k), 1]).uniform(spec.start.low, spec.start.high)
            np.testing.assert_allclose(starts[k], centre + (k + 1) / n * (x - centre), atol=1e-6)
        target = np.abs(starts[:4, [spec.features.index("target_x"), spec.features.index("target_y")]])
        assert np.all(target.max(axis=1) <= 3.0 * np.arange(1, 5) / n + 1e-6)  # within (k + 1) / n of the 3 m box
    finally:
        exp.close()
    assert curriculum_start(spec, n, np.random.default_rng(0)) is None  # then the task's own reset
    assert curriculum_start(get_spec("brl/MountainCar-v0"), 0, np.random.default_rng(0)) is None  # no curriculum


def first_solved(fqi, batch, evaluator, n_episodes) -> int | None:
    """Replays the growing-batch loop on fixed data: FQI after each episode, then evaluate."""
    from brl_mujoco.agents import GreedyPolicy

    for k in range(n_episodes):
        fqi.update(batch.select_episodes(np.arange(k + 1)))
        if evaluator(GreedyPolicy(fqi)).success_rate >= 0.95:
            return k + 1
    return None


def test_nfq_qbatch_solves_mountain_car_and_no_later_than_q_learning_on_the_same_data():
    """NFQ + Q-Batch reaches X+ from >= 95% of CLS2's 1000 starts within 4 episodes (seed 1);
    NFQ + Q-learning, fitted after each episode on exactly the same episodes, needs at least as
    many (it could need fewer: the test would then fail)."""
    config = ExperimentConfig("brl/MountainCar-v0", LEARNERS["nfq-qbatch"], episodes=4, seed=1, stop_when_solved=True)
    exp = Experiment(config)
    exp.run()
    assert exp.best.success_rate >= 0.95, [m.success_rate for m in exp.metrics]
    solved_qbatch = next(m.episode for m in exp.metrics if m.success_rate >= 0.95)

    from brl_mujoco.learn import FittedQIteration, q_learning

    baseline = FittedQIteration(
        exp.fqi.regressor, exp.fqi.n_actions, objective="cost", update_rule=q_learning, gamma=exp.fqi.gamma,
        n_iterations=exp.fqi.n_iterations, action_features=exp.fqi.action_features, hint_states=exp.fqi.hint_states,
    )  # fmt: skip
    solved_q = first_solved(baseline, exp.batch, exp.evaluator, exp.batch.n_episodes)
    assert solved_q is None or solved_qbatch <= solved_q, (solved_qbatch, solved_q)


def test_nfq_qbatch_lookahead_solves_mountain_car_from_the_random_episode_alone():
    """nfq-qbatch-lookahead after the random episode alone (seed 7): its plans, each scored in every
    ensemble member alone (particles), reach X+ from every one of the first 100 CLS2 starts. The same
    plans scored in the members' mean do not (a path one member sends off the left edge can look
    safe in their mean), and the fitted Q's own greedy policy reaches X+ from at most 80%."""
    from brl_mujoco.agents import GreedyPolicy
    from brl_mujoco.evaluate import Evaluator

    learner = LEARNERS["nfq-qbatch-lookahead"]
    exp = Experiment(ExperimentConfig("brl/MountainCar-v0", learner, episodes=1, seed=7))
    evaluator = Evaluator("brl/MountainCar-v0", exp.spec.evaluation.start_states[:100])
    try:
        exp.run_episode(evaluate=False)
        particles = evaluator(GreedyPolicy(exp.fqi))
        exp.fqi.lookahead = {**exp.fqi.lookahead, "particles": False}
        mean = evaluator(GreedyPolicy(exp.fqi))
        fitted = evaluator(GreedyPolicy(exp.fqi.fqi))
    finally:
        exp.close()
        evaluator.close()
    assert learner.model.lookahead.particles is True
    assert particles.success_rate == 1.0, particles.summary()
    assert mean.success_rate < 1.0, mean.summary()
    assert fitted.success_rate <= 0.8, fitted.summary()


def test_extra_trees_fqi_solves_mountain_car():
    """Ernst's Extra-Trees FQI (50 trees, one forest per action) reaches X+ from >= 95% of the
    1000 starts within 12 episodes (seed 0)."""
    config = ExperimentConfig("brl/MountainCar-v0", LEARNERS["trees"], episodes=12, seed=0, eval_every=1)
    exp = Experiment(config)
    for _ in range(config.episodes):
        m = exp.run_episode()
        if m.success_rate >= 0.95:
            break
    assert exp.best.success_rate >= 0.95, [m.success_rate for m in exp.metrics]
