"""Soccer robot: drive, ball, grabber, task conformance and the hand-coded controllers.

Expected figures (assets/soccer_robot.xml, 2 ms implicitfast):
- body-frame velocity commands tracked within 5% in steady state; the command layer's
  1.4 m/s^2 limit holds, so a stop from 2 m/s takes v^2 / 2a = 1.43 m;
- a ball rolling at 3 m/s decelerates at a = 3 mu_roll g / (5 r) = 0.455 m/s^2 (thin shell,
  rolling resistance mu_roll = 0.0085 m) and stops after v^2 / 2a = 9.9 m; one launched
  without spin drops to 3/5 of its speed (1.8 m/s) as it starts rolling;
- the grabber keeps the ball driving forward, through a hard stop (4 m/s^2) and turning at
  3 rad/s, and loses it turning at 6 rad/s;
- the ``face_ball`` heading turns the robot onto the ball's bearing at no more than its cap.
"""

from __future__ import annotations

import warnings

import gymnasium as gym
import mujoco
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import brl_mujoco  # noqa: F401
from brl_mujoco.baselines import evaluate_controller
from brl_mujoco.envs.domains import soccer
from brl_mujoco.envs.registry import get_spec
from brl_mujoco.paths import asset_path

ROTATE, DRIBBLE, RECEIVE = (get_spec(n) for n in ("RobotRotate", "RobotDribble", "RobotReceivePass"))
IDS = [spec.env_id(twin) for spec in (ROTATE, DRIBBLE, RECEIVE) for twin in (False, True)]
NO_BALL = [0, 0, 0, 0, 0, 0, 20.0, 0, 0, 0]
HELD = [0, 0, 0, 0, 0, 0, soccer.GRAB_X, 0, 0, 0]


@pytest.fixture(scope="module")
def sim():
    model = mujoco.MjModel.from_xml_path(str(asset_path(soccer.MODEL)))
    return model, mujoco.MjData(model)


def drive(sim, start, commands, **layer_kw) -> np.ndarray:
    """Features after each 20 ms control step of `commands` through the command layer."""
    model, data = sim
    qpos, qvel = soccer.state_from_features(np.asarray(start, dtype=float))
    mujoco.mj_resetData(model, data)
    data.qpos[:], data.qvel[:] = qpos, qvel
    layer = soccer.CommandLayer(1, **layer_kw)
    layer.reset(np.array([0]))
    out = []
    for c in commands:
        data.ctrl[:] = layer(np.asarray(c, dtype=float)[None], data.qpos[None], data.qvel[None])[0]
        mujoco.mj_step(model, data, 10)
        out.append(soccer.features(data.qpos, data.qvel))
    return np.array(out)


def test_features_round_trip():
    rng = np.random.default_rng(0)
    values = rng.uniform(-2, 2, size=(50, len(soccer.FEATURES)))
    values[:, 0] = rng.uniform(-np.pi, np.pi, 50)
    values[:, 6] += 3.0  # ball ahead, clear of the robot
    qpos, qvel = soccer.state_from_features(values)
    np.testing.assert_allclose(soccer.features(qpos, qvel), values, atol=1e-12)
    held_q, _ = soccer.state_from_features(np.array(HELD))
    assert held_q[3] < 0 and held_q[5] < 0  # the levers lift onto a held ball


@pytest.mark.parametrize("command", [(1.5, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 6.0), (1.0, -1.0, 0.0)])
def test_velocity_tracking(sim, command):
    f = drive(sim, NO_BALL, [command] * 150)
    measured = f[-1, [2, 3, 1]]  # vx, vy, omega
    cmd = np.array(command)
    np.testing.assert_allclose(measured, cmd, atol=0.05 * np.abs(cmd).max())


@pytest.mark.parametrize("limit", [1.4, 4.0])
def test_acceleration_limit_and_stop(sim, limit):
    f = drive(sim, NO_BALL, [(2.0, 0.0, 0.0)] * 150 + [(0.0, 0.0, 0.0)] * 150, acceleration=limit)
    accel = np.abs(np.diff(f[:, 2])) / soccer.CONTROL_PERIOD
    assert accel.max() <= limit * 1.05
    stop = f[150:, 2].sum() * soccer.CONTROL_PERIOD
    assert stop == pytest.approx(4.0 / (2 * limit), rel=0.08)


def test_ball_rolls_and_decelerates(sim):
    model, data = sim
    mujoco.mj_resetData(model, data)
    qpos, qvel = soccer.state_from_features(np.array(NO_BALL))
    data.qpos[:], data.qvel[:] = qpos, qvel
    data.qpos[0] = -50.0  # robot out of the way
    data.qpos[7:9] = 0.0
    data.qvel[7], data.qvel[11] = 3.0, 3.0 / soccer.BALL_RADIUS  # kicked rolling: spin v / r about y
    t, v = [], []
    while data.qvel[7] > 1e-3 and data.time < 15:
        mujoco.mj_step(model, data)
        t.append(data.time)
        v.append(data.qvel[7])
    t, v = np.array(t), np.array(v)
    expected = 3 * 0.0085 * 9.81 / (5 * soccer.BALL_RADIUS)
    window = (t > 0.5) & (t < 4.0)
    decel = -np.polyfit(t[window], v[window], 1)[0]
    assert decel == pytest.approx(expected, rel=0.05)
    assert data.qpos[7] == pytest.approx(9 / (2 * expected), rel=0.05)
    assert abs(data.qpos[8]) < 0.01  # straight

    mujoco.mj_resetData(model, data)
    data.qpos[:], data.qvel[:] = qpos, 0.0
    data.qpos[0], data.qpos[7:9] = -50.0, 0.0
    data.qvel[7] = 3.0  # no spin: slides (mu 0.5, about 0.25 s) until it rolls at 3/5 of the speed
    mujoco.mj_step(model, data, 150)
    assert data.qvel[7] == pytest.approx(1.8, abs=0.05)


def _kept(f: np.ndarray) -> bool:
    return bool(np.all((f[:, 6] > 0.25) & (f[:, 6] < 0.45) & (np.abs(f[:, 7]) < 0.12)))


def test_grabber_keeps_ball_driving_forward(sim):
    f = drive(sim, HELD, [(1.0, 0.0, 0.0)] * 150)
    assert _kept(f)
    assert f[-1, 2] == pytest.approx(1.0, rel=0.05)
    assert abs(f[-1, 6] - soccer.GRAB_X) < 0.02


def test_grabber_keeps_ball_through_hard_stop_and_moderate_turn(sim):
    assert _kept(drive(sim, HELD, [(2.0, 0.0, 0.0)] * 150 + [(0.0, 0.0, 0.0)] * 60, acceleration=4.0))
    assert _kept(drive(sim, HELD, [(0.0, 0.0, 3.0)] * 100))


def test_grabber_loses_ball_turning_fast(sim):
    f = drive(sim, HELD, [(0.0, 0.0, 6.0)] * 75)
    assert not _kept(f)


def _bearing(f: np.ndarray) -> np.ndarray:
    return np.arctan2(f[:, 7], f[:, 6])


@pytest.mark.parametrize("cap", [0.5, 1.0])
def test_face_ball_heading_turns_onto_the_ball_within_its_cap(sim, cap):
    ball_left = [0, 0, 0, 0, 0, 0, 2.0, 1.5, 0, 0]  # at rest, 36.9 degrees to the left
    f = drive(sim, ball_left, [(0.0, 0.0, cap)] * 150, heading="face_ball")
    omega = f[:, 1]
    assert omega.max() == pytest.approx(cap, rel=0.05)  # it turns left at the cap, no faster
    assert omega.min() > -0.05 * cap  # and settles without swinging past
    assert abs(_bearing(f)[-1]) < np.deg2rad(1.0)
    # A translation is commanded as given meanwhile: 3 s sideways at 0.4 m/s, still facing the ball
    # within the PD's lag (bearing rate / p, about 0.05 rad), where not turning leaves it at about 53 deg.
    f = drive(sim, ball_left, [(0.0, -0.4, cap)] * 150, heading="face_ball")
    assert abs(_bearing(f)[-1]) < 0.1 and f[-1, 3] == pytest.approx(-0.4, rel=0.05)


def test_face_ball_heading_with_zero_cap_does_not_turn(sim):
    f = drive(sim, [0, 0, 0, 0, 0, 0, 2.0, 1.5, 0, 0], [(0.5, 0.0, 0.0)] * 50, heading="face_ball")
    assert np.abs(f[:, 1]).max() < 1e-3 and f[-1, 2] == pytest.approx(0.5, rel=0.05)


def test_command_layer_refuses_an_unknown_heading():
    with pytest.raises(ValueError, match=r"unknown heading 'north'; allowed: \['commanded', 'face_ball'\]"):
        soccer.CommandLayer(1, heading="north")


@pytest.mark.parametrize("heading", sorted(soccer.HEADINGS))
def test_one_robot_float_paths_give_the_batched_paths_bits(heading):
    """The single environment's float paths (`features`, `CommandLayer(1)`) against the numpy code the vector env runs.

    Last-bit differences must show (`math.atan2` in place of `np.arctan2` differs on a few percent
    of these bearings): half the rows are random, past the speed and rate limits, with negative
    caps and a command memory kept over 50 calls; the other half restart each call already
    turning at about the face-ball PD's rate, under caps above it, so no limit rounds the PD away.
    """
    n, rng = 4000, np.random.default_rng(3)
    near = slice(n // 2, None)
    values = rng.uniform(-3, 3, size=(n, len(soccer.FEATURES)))
    values[near, 6], values[near, 7] = rng.uniform(0.4, 3, n // 2), rng.uniform(-1.5, 1.5, n // 2)  # ball ahead
    pd = soccer.FACE_BALL_P * np.arctan2(values[near, 7], values[near, 6])  # minus the d term, 0.3 omega
    values[near, 1] = pd / 1.3 + rng.uniform(-0.1, 0.1, n // 2)  # omega: within 0.13 of the PD's output
    qpos, qvel = soccer.state_from_features(values)
    qpos[: n // 2, 2] = rng.uniform(-10, 10, n // 2)  # unwrapped headings
    np.testing.assert_array_equal([soccer.features(q, v) for q, v in zip(qpos, qvel)], soccer.features(qpos, qvel))
    commands = rng.uniform(-3, 3, size=(n, 3))
    commands[::7, 2] = 0.0
    commands[near, 2] = rng.uniform(0, 10, n // 2)
    one, batched = soccer.CommandLayer(1, heading=heading), soccer.CommandLayer(2, heading=heading)
    for i, (q, v, c) in enumerate(zip(qpos, qvel, commands)):
        if i % 50 == 0 or i >= n // 2:
            one.reset(np.array([0]))
            batched.reset(np.array([0, 1]))
        ctrl = one(c[None], q[None], v[None])
        np.testing.assert_array_equal(ctrl, batched(np.stack([c, c]), np.stack([q, q]), np.stack([v, v]))[:1])
        np.testing.assert_array_equal(one.velocity[0], batched.velocity[0])


@pytest.mark.parametrize("env_id", IDS)
def test_check_env_without_warnings(env_id):
    env = gym.make(env_id)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    env.close()
    assert not [str(w.message) for w in caught]


@pytest.mark.parametrize("env_id", [DRIBBLE.env_id(True), RECEIVE.env_id(True)])
def test_same_seed_same_trajectory(env_id):
    runs = []
    for _ in range(2):
        env = gym.make(env_id)
        obs, _ = env.reset(seed=7)
        rng = np.random.default_rng(1)
        trace = [obs]
        for _ in range(60):
            obs, *_ = env.step(int(rng.integers(env.action_space.n)))
            trace.append(obs)
        runs.append(np.array(trace))
        env.close()
    np.testing.assert_array_equal(runs[0], runs[1])


@pytest.mark.parametrize("env_id", [DRIBBLE.env_id(), RECEIVE.env_id()])
def test_vector_env_matches_single(env_id):
    from brl_mujoco.baselines import controller_for

    controller = controller_for(env_id)
    starts = gym.make(env_id).unwrapped.task_spec.evaluation.start_states[:3]
    n_steps = 60
    single = []
    actions = np.zeros((n_steps, len(starts)), dtype=np.int64)
    for i, start in enumerate(starts):
        env = gym.make(env_id)
        obs, _ = env.reset(seed=0, options={"initial_state": start})
        trace = []
        for t in range(n_steps):
            actions[t, i] = controller(obs)[0]
            obs, _, terminated, truncated, _ = env.step(int(actions[t, i]))
            trace.append(obs)
            if terminated or truncated:
                break
        single.append(np.array(trace))
        env.close()
    venv = gym.make_vec(env_id, num_envs=len(starts), vectorization_mode="vector_entry_point")
    venv.reset(seed=0, options={"initial_state": starts})
    vector = []
    for t in range(n_steps):
        obs, *_ = venv.step(actions[t])
        vector.append(obs)
    venv.close()
    vector = np.array(vector)
    for i, trace in enumerate(single):
        np.testing.assert_allclose(vector[: len(trace), i], trace, atol=1e-4)


@pytest.mark.parametrize(("env_id", "min_success"), [
    (ROTATE.env_id(), 1.0), (DRIBBLE.env_id(), 0.95), (RECEIVE.env_id(), 0.9),
])  # fmt: skip
def test_hand_coded_controllers_reach_the_goal(env_id, min_success):
    result = evaluate_controller(env_id)
    assert result.success_rate >= min_success
    assert result.failure_rate <= 0.05


def test_evaluate_controller_on_given_start_states():
    starts, env_id = ROTATE.evaluation.start_states, ROTATE.env_id()
    one = evaluate_controller(env_id, start_states=starts[:1])
    repeated = evaluate_controller(env_id, start_states=np.repeat(starts[:1], 3, axis=0))
    several = evaluate_controller(env_id, start_states=starts[:4])
    assert (one.n_starts, repeated.n_starts, several.n_starts) == (1, 3, 4)
    assert repeated.mean_steps_to_goal == one.mean_steps_to_goal
    assert several.mean_steps_to_goal != one.mean_steps_to_goal
    with pytest.raises(ValueError, match="initial_state must have shape"):
        evaluate_controller(env_id, start_states=starts[:2, :1])
