"""The oracles: value iteration on a grid, the rollout planner, and the limits file they write."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest

import brl_mujoco
from brl_mujoco.evaluate import Evaluator
from brl_mujoco.oracles import learned_over_oracle, oracle_cost, read_limits
from brl_mujoco.oracles.planner import CartPoleModel, LQRPolicy, RolloutPlanner
from brl_mujoco.oracles.value_iteration import GreedyGridPolicy, simulate_closed_form, value_iteration
from brl_mujoco.results import write_result

# The published mountain-car limit (docs/evaluation.md, the evaluator's convention) and how close a
# coarse grid's greedy policy must come to it: a policy within 2% is what the docs call near the limit.
MOUNTAIN_CAR_LIMIT = 25.97
COARSE_TOLERANCE = 0.02


@pytest.fixture(scope="module")
def mountain_car_value():
    return value_iteration("brl/MountainCar-v0", (80, 80), substeps=10)


def test_value_iteration_reaches_its_fixed_point(mountain_car_value):
    v = mountain_car_value
    assert v.residual < 1e-6
    # The sparse backup agrees with a lookahead from the grid points by the model itself.
    points = v.grid.points()
    rows = np.random.default_rng(0).choice(len(points), 300, replace=False)
    outside = ~v.spec.goal.contains(points[rows])
    lookahead = np.minimum(GreedyGridPolicy(v).q_values(points[rows]).min(axis=1), v.cap)
    np.testing.assert_allclose(lookahead[outside], v.values[rows][outside], atol=1e-6)


def test_mountain_car_policy_solves_evaluation_starts_in_the_evaluator(mountain_car_value):
    starts = brl_mujoco.get_spec("MountainCar").evaluation.start_states[::20]
    evaluator = Evaluator("brl/MountainCar-v0", start_states=starts)
    try:
        result = evaluator(GreedyGridPolicy(mountain_car_value))
    finally:
        evaluator.close()
    assert result.solved and result.failure_rate == 0.0


def test_coarse_grid_policy_is_near_the_published_limit(mountain_car_value):
    spec = mountain_car_value.spec
    costs = simulate_closed_form(spec, GreedyGridPolicy(mountain_car_value), spec.evaluation.start_states, substeps=10)
    assert np.all(costs < spec.evaluation.failure_cost)  # every start reaches X+
    assert abs(costs.mean() / MOUNTAIN_CAR_LIMIT - 1.0) < COARSE_TOLERANCE


def test_value_iteration_refuses_what_it_cannot_model():
    with pytest.raises(ValueError, match="two-dimensional"):
        value_iteration("brl/RobotDribble-v0", (5, 5), model="simulated")
    with pytest.raises(ValueError, match="closed-form"):
        value_iteration("brl/RobotRotate-v0", (5, 5))
    with pytest.raises(ValueError, match="not terminal"):
        value_iteration("brl/CartPoleBalance-v0", (5, 5))
    with pytest.raises(ValueError, match="grid shape"):
        value_iteration("brl/MountainCar-v0", (2, 50))


def test_stochastic_value_takes_the_noise_into_account():
    det = value_iteration("brl/PendulumSwingup-v0", (41, 41), substeps=5)
    noisy = value_iteration("brl/PendulumSwingupStochastic-v0", (41, 41), substeps=5, noise_nodes=3)
    assert noisy.stochastic and not det.stochastic
    assert noisy.residual < 1e-6
    assert not np.allclose(noisy.values, det.values)


def test_cartpole_model_is_the_simulator():
    spec = brl_mujoco.get_spec("CartPoleBalance")
    starts = spec.evaluation.start_states[:4]
    env = gym.make_vec("brl/CartPoleBalance-v0", num_envs=4, vectorization_mode="vector_entry_point")
    model = CartPoleModel(spec, substeps=2)
    try:
        obs, _ = env.reset(options={"initial_state": starts})
        model.reset(starts)
        for a in ([0, 1, 0, 1], [1, 1, 0, 0], [0, 0, 1, 1]):
            obs, *_ = env.step(np.array(a))
            states, _ = model.step(np.array(a))
            np.testing.assert_allclose(obs, states, atol=1e-5)
    finally:
        env.close()


def test_rollout_planner_balances_the_cartpole_with_a_tiny_budget():
    spec = brl_mujoco.get_spec("CartPoleBalance")
    starts = spec.evaluation.start_states[:2]
    planner = RolloutPlanner(spec, CartPoleModel(spec, substeps=1), LQRPolicy(spec), depth=1, block=5, tail=20)
    assert len(planner.sequences) == 1 + spec.n_actions
    seen = []

    def policy(obs):
        seen.append(obs)
        return planner(obs)

    evaluator = Evaluator("brl/CartPoleBalance-v0", start_states=starts, horizon=150)
    try:
        result = evaluator(policy)
    finally:
        evaluator.close()
    assert result.failure_rate == 0.0 and np.all(result.steps == 150)
    assert np.all(np.abs(seen[-1][:, 0]) < 0.2)  # still upright at the end


def test_oracle_cost_reads_a_written_limits_file(tmp_path):
    path = tmp_path / "limits.json"
    assert read_limits(path) == {} and oracle_cost("brl/MountainCar-v0", path) is None
    tasks = {"brl/MountainCar-v0": {"oracle": {"method": "value iteration", "mean_cost": 26.5, "success_rate": 1.0}},
             "brl/RobotRotate-v0": {"oracle": {"method": "value iteration", "mean_cost": None}}}  # fmt: skip
    write_result("limits", {"tasks": tasks}, out=path)
    assert oracle_cost("brl/MountainCar-v0", path) == 26.5
    assert oracle_cost("brl/RobotRotate-v0", path) is None  # not computed
    assert oracle_cost("brl/NoSuchTask-v0", path) is None
    assert learned_over_oracle("brl/MountainCar-v0", 53.0, path) == pytest.approx(2.0)
    assert learned_over_oracle("brl/RobotRotate-v0", 53.0, path) is None
    assert set(read_limits(path)) == set(tasks)


@pytest.mark.parametrize("text", ["{not json", json.dumps({"benchmark": "limits"}), json.dumps([1, 2])])
def test_a_malformed_limits_file_is_refused_naming_it(tmp_path, text):
    path = tmp_path / "limits.json"
    path.write_text(text)
    with pytest.raises(ValueError, match="limits.json"):
        oracle_cost("brl/MountainCar-v0", path)
