"""Gymnasium conformance over every registered id, bad input, divergence, registration."""

from __future__ import annotations

import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest
from conftest import all_ids
from gymnasium.utils.env_checker import check_env

import brl_mujoco
from brl_mujoco.envs.spec import shipped_specs

CLASSIC = ["brl/MountainCar-v0", "brl/PendulumSwingup-v0", "brl/CartPoleBalance-v0", "brl/CartPoleSwingup-v0"]


def rollout(env, seed, n=60, action_seed=0):
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(action_seed)
    out = [obs]
    for _ in range(n):
        obs, _, terminated, truncated, _ = env.step(int(rng.integers(env.action_space.n)))
        out.append(obs)
        if terminated or truncated:
            obs, _ = env.reset()
            out.append(obs)
    return np.array(out)


def test_every_classic_task_is_registered_with_its_twin():
    ids = set(all_ids())
    for task in CLASSIC:
        assert task in ids and task.replace("-v0", "Stochastic-v0") in ids
        assert gym.spec(task).vector_entry_point == "brl_mujoco.envs.vector:BrlVectorEnv"


@pytest.mark.parametrize("env_id", all_ids())
def test_check_env_passes_without_warnings(env_id):
    env = gym.make(env_id)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped, skip_render_check=True)


@pytest.mark.parametrize("env_id", all_ids())
def test_conformance(env_id):
    """dm_control-suite style: determinism, randomised starts, spec conformance, no constant element."""
    env = gym.make(env_id)
    a, b = rollout(env, seed=5), rollout(env, seed=5)
    np.testing.assert_array_equal(a, b)
    starts = np.array([env.reset(seed=s)[0] for s in range(10)])
    assert len(np.unique(starts, axis=0)) == 10, "different seeds must give different starts"
    assert all(env.observation_space.contains(o) for o in a)
    traj = np.concatenate([rollout(env, seed=s, n=100, action_seed=s) for s in range(3)])
    assert np.all(traj.std(axis=0) > 0), "an observation element never changes"


@pytest.mark.parametrize("env_id", [i for i in all_ids() if "Stochastic" in i])
def test_stochastic_twin_differs_and_is_reproducible(env_id):
    noisy, plain = gym.make(env_id), gym.make(env_id.replace("Stochastic", ""))
    start = plain.unwrapped.task_spec.evaluation.start_states[0]
    runs = []
    for env in (noisy, noisy, plain):
        env.reset(seed=1, options={"initial_state": start})
        runs.append([env.step(0)[0] for _ in range(20)])
    np.testing.assert_array_equal(runs[0], runs[1])
    assert np.abs(np.array(runs[0]) - np.array(runs[2])).max() > 1e-4


def test_info_and_episode_end_mountain_car():
    env = gym.make("brl/MountainCar-v0")
    env.reset(options={"initial_state": [0.69, 1.0]})
    _, reward, terminated, truncated, info = env.step(1)
    assert info["entered"] == "goal" and terminated and not truncated and info["cost"] == 0.0 and reward == 0.0
    env.reset(options={"initial_state": [-1.19, -1.5]})
    _, reward, terminated, truncated, info = env.step(0)
    assert info["entered"] == "failure" and terminated and info["cost"] == 1.0
    env.reset(options={"initial_state": [-0.5, 0.0]})
    steps = 0
    while True:  # alternate pushes never leave the valley: the horizon truncates
        steps += 1
        _, reward, terminated, truncated, info = env.step(steps % 2)
        assert reward == -0.01 and info["entered"] is None
        if terminated or truncated:
            break
    assert truncated and not terminated and steps == 300


def test_cartpole_goal_is_not_terminal():
    env = gym.make("brl/CartPoleBalance-v0")
    env.reset(options={"initial_state": [0.0, 0.0, 0.0, 0.0]})
    _, reward, terminated, _, info = env.step(0)
    assert info["entered"] == "goal" and reward == 0.0 and not terminated


@pytest.mark.parametrize(
    "action, error, match",
    [(2, ValueError, r"0\.\.1"), (-1, ValueError, r"0\.\.1"), (0.5, TypeError, r"integer in 0\.\.1"),
     (np.nan, TypeError, "integer"), (np.array([0, 1]), TypeError, "integer"), ("1", TypeError, "integer"),
     (True, TypeError, "integer")],
)  # fmt: skip
def test_bad_actions_are_refused(action, error, match):
    env = gym.make("brl/MountainCar-v0").unwrapped
    env.reset(seed=0)
    with pytest.raises(error, match=match):
        env.step(action)
    env.step(np.int64(1))  # numpy integers are fine
    env.step(np.array(0))


@pytest.mark.parametrize(
    "state, error, match",
    [([0.1], ValueError, r"shape \(2,\)"), ([0.1, 0.2, 0.3], ValueError, "position, velocity"),
     ([np.nan, 0.0], ValueError, "finite"), ([-1.3, 0.0], ValueError, "outside the working set"),
     (["a", 0], TypeError, "2 numbers")],
)  # fmt: skip
def test_bad_initial_states_are_refused(state, error, match):
    env = gym.make("brl/MountainCar-v0").unwrapped
    with pytest.raises(error, match=match):
        env.reset(options={"initial_state": state})
    with pytest.raises(ValueError, match="allowed: \\['initial_state'\\]"):
        env.reset(options={"start": state})


@pytest.mark.parametrize("corruption", ["nan", "huge"])
def test_diverging_simulation_ends_the_episode_with_a_flag(corruption):
    env = gym.make("brl/CartPoleSwingup-v0").unwrapped
    env.reset(seed=0)
    env.physics.data.qvel[:] = np.nan if corruption == "nan" else 1e30
    obs2, reward, terminated, _, info = env.step(0)
    assert info["diverged"] and terminated and info["entered"] == "failure"
    assert np.all(np.isfinite(obs2)) and reward == -env.task_spec.failure_cost
    if corruption == "huge":
        assert info["physics_warnings"], "MuJoCo's warning is reported"


def test_make_with_module_prefix_needs_no_prior_import():
    code = "import gymnasium as g; e = g.make('brl_mujoco:brl/CartPoleBalance-v0'); print(e.reset(seed=0)[0].shape)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "(4,)"


def test_import_does_not_load_torch_or_rerun():
    code = "import sys, brl_mujoco; print('torch' in sys.modules, 'rerun' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["False", "False"]


def test_load_returns_dm_control_environment_and_overrides():
    from dm_control.rl import control

    env = brl_mujoco.load("brl/PendulumSwingup-v0", seed=0, horizon=5)
    assert isinstance(env, control.Environment)
    ts, n = env.reset(), 0
    while not ts.last():
        ts, n = env.step(1), n + 1
    assert n == 5
    with pytest.raises(ValueError, match="overridable"):
        brl_mujoco.load("brl/PendulumSwingup-v0", gravity=1.0)
    with pytest.raises(ValueError, match="must be an integer >= 1"):
        brl_mujoco.load("brl/PendulumSwingup-v0", horizon=0)
    with pytest.raises(ValueError, match="unknown task.*known"):
        brl_mujoco.load("brl/Nope-v0")


def test_documentation_page_has_the_tables():
    doc = gym.make("brl/MountainCar-v0").unwrapped.__doc__
    for needle in ("| index | feature | unit |", "position", "push right", "Episode end", "Version history", "1000 fixed"):
        assert needle in doc


def test_list_tasks_covers_every_spec():
    names = {t.name for t in brl_mujoco.list_tasks()}
    assert names == {s.name for s in shipped_specs()}


def test_render_rgb_array_if_gl_available():
    env = gym.make("brl/CartPoleSwingup-v0", render_mode="rgb_array")
    env.reset(seed=0)
    try:
        frame = env.render()
    except Exception as e:  # noqa: BLE001  (no GL backend raises differently per backend; rendering is optional)
        pytest.skip(f"no GL backend: {e}")
    assert frame.shape == (240, 320, 3) and frame.std() > 0


def test_readme_task_table_lists_every_id():
    from pathlib import Path

    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    for env_id in all_ids():
        assert f"`{env_id}`" in readme, f"{env_id} missing from the README's task table"


@pytest.mark.parametrize("spec", shipped_specs(), ids=lambda s: s.name)
def test_single_state_outcome_matches_the_batched_rule(spec):
    """`Outcome.of` on one state (the single env's scalar path) equals its batched numpy path,
    on states inside, outside and on the border of every set, NaN and divergence included."""
    from brl_mujoco.envs.task import Outcome

    rng = np.random.default_rng(0)
    lo = np.where(np.isfinite(spec.working.low), spec.working.low, -10.0)
    hi = np.where(np.isfinite(spec.working.high), spec.working.high, 10.0)
    span = hi - lo
    states = rng.uniform(lo - 0.2 * span, hi + 0.2 * span, (400, spec.n_features))
    edges = np.stack([np.where(np.isfinite(spec.goal.low), spec.goal.low, lo),
                      np.where(np.isfinite(spec.goal.high), spec.goal.high, hi), lo, hi])  # fmt: skip
    states = np.concatenate([states, edges, np.full((1, spec.n_features), np.nan)])
    diverged = rng.random(len(states)) < 0.05
    batched = Outcome.of(spec, states, diverged)
    assert {0, 2} <= set(batched.entered.tolist())  # in-set and failed states both covered
    for i, state in enumerate(states):
        one = Outcome.of(spec, state, bool(diverged[i]))
        assert (one.entered, one.cost, one.terminal) == (batched.entered[i], batched.cost[i], batched.terminal[i])


def test_env_id_names_the_registered_twin_and_version():
    from brl_mujoco.envs.registry import env_id, get_spec

    version = get_spec("RobotReceivePass").version
    assert env_id("RobotReceivePassStochastic") == f"brl/RobotReceivePassStochastic-v{version}"
    assert env_id("brl/MountainCar-v0") == "brl/MountainCar-v0"
