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


# -- reward="horizon": a failure never beats surviving -----------------------------------------


def episode(env, policy, start, seed=0):
    """(rewards, costs, ended by failure) of one episode of `policy(obs, t)` from `start`."""
    obs, _ = env.reset(seed=seed, options={"initial_state": start})
    rewards, costs, t = [], [], 0
    while True:
        obs, reward, terminated, truncated, info = env.step(policy(obs, t))
        rewards.append(reward)
        costs.append(info["cost"])
        t += 1
        if terminated or truncated:
            return np.array(rewards), np.array(costs), info["entered"] == "failure"


def balance(obs, t):
    """A linear state feedback that keeps the pole up near the centre from small angles."""
    angle, omega, x, v = obs
    return int(20 * angle + 3 * omega + 0.5 * x + 1.0 * v > 0)


CARTPOLE_POLICIES = {
    "left": lambda obs, t: 0,
    "right": lambda obs, t: 1,
    "alternate": lambda obs, t: t % 2,
    "balance": balance,
    "balance then left": lambda obs, t: balance(obs, t) if t < 120 else 0,
    "balance then alternate": lambda obs, t: balance(obs, t) if t < 60 else t % 2,
}


def test_horizon_reward_on_a_failing_step_is_the_documented_one_and_costs_stay_cls2():
    from brl_mujoco.envs.gym_adapter import horizon_failure_cost, max_discount

    plain, shaped = gym.make("brl/CartPoleBalance-v0"), gym.make("brl/CartPoleBalance-v0", reward="horizon")
    spec = shaped.unwrapped.task_spec
    assert horizon_failure_cost(spec) == spec.failure_cost + spec.horizon * spec.step_cost == 3.0
    start = [0.3, 0.0, 0.0, 0.0]
    r_plain, c_plain, failed = episode(plain, CARTPOLE_POLICIES["left"], start)
    r_shaped, c_shaped, _ = episode(shaped, CARTPOLE_POLICIES["left"], start)
    assert failed and r_shaped[-1] == -3.0 and r_plain[-1] == -1.0 == -c_plain[-1]
    np.testing.assert_array_equal(c_plain, c_shaped)  # info["cost"] is CLS2's in both
    np.testing.assert_array_equal(r_shaped[:-1], -c_shaped[:-1])  # only the failing step changes
    np.testing.assert_array_equal(r_plain, -c_plain)  # the default is CLS2's, unchanged
    assert "reward=\"horizon\"" in shaped.unwrapped.__doc__ and "-3 instead" in shaped.unwrapped.__doc__
    assert 0.99 < max_discount(spec) < 1.0
    with pytest.raises(ValueError, match=r"reward must be one of \['cls2', 'horizon'\]"):
        gym.make("brl/CartPoleBalance-v0", reward="shaped")


def test_horizon_reward_every_episode_that_survives_beats_every_one_that_fails():
    """Undiscounted, over episodes of several policies from several starts (X+ visited or not):
    with reward="horizon" each episode that reaches the horizon has a higher return than each
    that fails; with CLS2's rewards failing early is the better return (the reason for it)."""
    starts = [[0.02, 0.0, 0.02, 0.0], [0.3, 0.0, 0.4, 0.0], [-0.45, 0.0, -0.3, 0.0]]
    returns = {}
    for reward in ("cls2", "horizon"):
        env = gym.make("brl/CartPoleBalance-v0", reward=reward)
        returns[reward] = [episode(env, policy, start) for policy in CARTPOLE_POLICIES.values() for start in starts]
    outcomes = [(r.sum(), failed, len(r)) for r, _, failed in returns["horizon"]]
    survived = [ret for ret, failed, _ in outcomes if not failed]
    failed = [ret for ret, failed, _ in outcomes if failed]
    assert survived and failed and max(len(r) for r, _, f in returns["horizon"] if f) > 100
    assert min(survived) > max(failed)
    cls2 = [(r.sum(), f) for r, _, f in returns["cls2"]]
    assert max(ret for ret, f in cls2 if f) > min(ret for ret, f in cls2 if not f)


def test_horizon_reward_makes_later_failure_better_at_the_documented_discounts():
    """Discounted at up to `max_discount` (0.99: Stable-Baselines3's), failing now is worse than
    staying outside X+ for k steps and failing then, for every k, and than never failing."""
    from brl_mujoco.envs.gym_adapter import horizon_failure_cost, max_discount

    for spec in shipped_specs():
        big_f, step = horizon_failure_cost(spec), spec.step_cost
        for gamma in (0.95, 0.99, max_discount(spec) - 1e-9):
            k = np.arange(1, 5 * spec.horizon)
            later = step * (1 - gamma**k) / (1 - gamma) + gamma**k * big_f
            assert np.all(later < big_f) and step / (1 - gamma) < big_f, (spec.name, gamma)


def test_vector_env_takes_the_same_reward_option():
    venv = gym.make_vec("brl/MountainCar-v0", num_envs=2, vectorization_mode="vector_entry_point", reward="horizon")
    venv.reset(options={"initial_state": [[-1.19, -1.5], [-0.5, 0.0]]})
    _, reward, terminated, _, info = venv.step(np.array([0, 0]))
    assert terminated.tolist() == [True, False] and info["cost"].tolist() == [1.0, 0.01]
    assert reward.tolist() == [-(1.0 + 300 * 0.01), -0.01]


# -- episode length: max_episode_steps through Gymnasium's TimeLimit ---------------------------


def steps_until_end(env, start=(-0.5, 0.0)):
    env.reset(options={"initial_state": list(start)})
    steps = 0
    while True:  # alternate pushes never leave the mountain car's valley
        steps += 1
        _, _, terminated, truncated, _ = env.step(steps % 2)
        if terminated or truncated:
            assert truncated and not terminated
            return steps


@pytest.mark.parametrize("env_id", all_ids())
def test_registered_max_episode_steps_is_the_task_horizon(env_id):
    assert gym.spec(env_id).max_episode_steps == brl_mujoco.get_spec(env_id).horizon
    assert gym.make(env_id).spec.max_episode_steps == brl_mujoco.get_spec(env_id).horizon


def test_max_episode_steps_is_honoured_through_time_limit():
    assert steps_until_end(gym.make("brl/MountainCar-v0")) == 300
    assert steps_until_end(gym.make("brl/MountainCar-v0", max_episode_steps=40)) == 40
    longer = gym.make("brl/MountainCar-v0", max_episode_steps=450)  # past the task's horizon
    assert longer.spec.max_episode_steps == 450 and steps_until_end(longer) == 450
    assert steps_until_end(gym.make("brl/MountainCar-v0", horizon=25)) == 25  # horizon= still works
    assert steps_until_end(gym.make("brl/MountainCar-v0", horizon=400, max_episode_steps=400)) == 400
    # Both given: the episode ends at the first of the two (the TimeLimit is outermost).
    assert steps_until_end(gym.make("brl/MountainCar-v0", horizon=25, max_episode_steps=40)) == 25
    assert steps_until_end(gym.make("brl/MountainCar-v0", horizon=60, max_episode_steps=40)) == 40


def test_make_from_the_env_spec_round_trips():
    env = gym.make("brl/CartPoleSwingupStochastic-v0", max_episode_steps=50, reward="horizon")
    again = gym.make(env.spec)
    assert again.spec.id == env.spec.id and again.spec.max_episode_steps == 50
    assert again.spec.kwargs == env.spec.kwargs and again.unwrapped.reward_mode == "horizon"
    np.testing.assert_array_equal(rollout(env, seed=3, n=120), rollout(again, seed=3, n=120))


# -- pickling: in-memory transport (multiprocessing spawn) -------------------------------------


def continue_episode(env, n=40, action_seed=1):
    rng = np.random.default_rng(action_seed)
    out = []
    for _ in range(n):
        obs, reward, terminated, truncated, info = env.step(int(rng.integers(env.action_space.n)))
        out.append(np.concatenate([obs, [reward, terminated, truncated, info["cost"]]]))
        if terminated or truncated:
            obs, _ = env.reset()
            out.append(np.concatenate([obs, [0, 0, 0, 0]]))
    return np.array(out)


@pytest.mark.parametrize("env_id", all_ids())
def test_a_pickled_env_carries_on_the_episode_exactly(env_id):
    import copy
    import pickle

    env = gym.make(env_id, reward="horizon")
    pickle.loads(pickle.dumps(gym.make(env_id)))  # before any reset too
    env.reset(seed=7)
    continue_episode(env, n=15)  # mid-episode: physics, step count, generators, command layer
    blob = pickle.dumps(env)
    copied, restored = copy.deepcopy(env), pickle.loads(blob)
    assert restored.spec == env.spec and restored.unwrapped.reward_mode == "horizon"
    expected = continue_episode(env)
    np.testing.assert_array_equal(continue_episode(restored), expected)
    np.testing.assert_array_equal(continue_episode(copied), expected)


def make_balance_env():
    """A module-level env factory: spawned workers import this module, hence brl_mujoco."""
    return gym.make("brl/CartPoleBalanceStochastic-v0")


def test_async_vector_env_with_spawn_matches_sync():
    made = gym.make("brl/CartPoleBalanceStochastic-v0", reward="horizon")  # shipped to its worker pickled
    fns = [make_balance_env, lambda: gym.make("brl_mujoco:brl/CartPoleBalanceStochastic-v0"), lambda: made]
    sync = gym.vector.SyncVectorEnv([make_balance_env, make_balance_env, lambda: pickle_copy(made)])
    spawned = gym.vector.AsyncVectorEnv(fns, context="spawn")
    try:
        runs = []
        for venv in (sync, spawned):
            obs, _ = venv.reset(seed=11)
            rng = np.random.default_rng(0)
            out = [obs]
            for _ in range(80):
                obs, reward, terminated, truncated, _ = venv.step(rng.integers(0, 2, 3))
                out.append(np.column_stack([obs, reward, terminated, truncated]))
            runs.append(np.concatenate([np.asarray(o).reshape(3, -1) for o in out], axis=1))
        np.testing.assert_array_equal(runs[0], runs[1])
        assert len(np.unique(runs[0][:, :4], axis=0)) == 3  # the copies' seeds differ
    finally:
        spawned.close()
        sync.close()


def pickle_copy(obj):
    import pickle

    return pickle.loads(pickle.dumps(obj))
