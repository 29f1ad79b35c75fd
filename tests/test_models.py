"""Transition models: one-step and 10-step prediction error on held-out transitions.

Data: random-policy episodes of the mountain car and the pendulum swing-up (training from one
seed, held-out episodes from another). Errors are in units of the training deltas' std (one
step) and of the observation box's width (10 steps, open loop with the recorded actions), and
must also beat the "mean delta" predictor that knows nothing of the state.
"""

from __future__ import annotations

import functools
import warnings

import gymnasium as gym
import numpy as np
import pytest

from brl_mujoco.data import collect_episodes
from brl_mujoco.envs.domains import get_domain
from brl_mujoco.envs.registry import get_spec
from brl_mujoco.learn.models import GPTransitionModel, wrap_angle

TASKS = {"brl/MountainCar-v0": 3, "brl/PendulumSwingup-v0": 2}  # training episodes (~400-700 transitions)
# Bounds, with headroom over what the models reach: median one-step error per output in
# units of the delta's std, and median 10-step error in units of the observation box.
ONE_STEP = {"gp": 0.01, "ensemble": 0.06}
TEN_STEP = {"gp": 0.003, "ensemble": 0.015}


@functools.cache
def _data(task: str):
    spec = get_spec(task)
    features = get_domain(spec.domain).FEATURES
    periodic = np.array([features[f].periodic for f in spec.features])
    env = gym.make(task)

    def policy(obs, rng):
        return rng.integers(0, spec.n_actions, len(obs))

    train = collect_episodes(env, policy, TASKS[task], seed=0)
    test = collect_episodes(env, policy, 2, seed=1)
    env.close()
    return spec, periodic, train, test


def _model(kind: str, periodic: np.ndarray, actions: np.ndarray):
    if kind == "gp":
        return GPTransitionModel(periodic=periodic, action_features=actions, random_state=0)
    from brl_mujoco.learn.ensemble import EnsembleTransitionModel

    return EnsembleTransitionModel(n_members=4, hidden_layer_sizes=(32, 32), n_epochs=300, periodic=periodic,
                                   action_features=actions, random_state=0)  # fmt: skip


@functools.cache
def _fitted(task: str, kind: str):
    spec, periodic, train, _test = _data(task)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # L-BFGS iteration cap and bound warnings of the GP fit
        return _model(kind, periodic, spec.actions).fit(train.obs, train.action, train.next_obs)


@pytest.mark.parametrize("kind", ["gp", "ensemble"])
@pytest.mark.parametrize("task", list(TASKS))
def test_one_step_error(task: str, kind: str) -> None:
    _spec, periodic, _train, test = _data(task)
    model = _fitted(task, kind)
    mean, std = model.predict(test.obs, test.action)
    assert mean.shape == std.shape == test.obs.shape
    assert np.all(std >= 0) and np.all(np.abs(mean[:, periodic]) <= np.pi + 1e-9)
    err = np.abs(model.deltas(test.next_obs.astype(float), mean)) / model.delta_scale_
    baseline = np.abs(model.deltas(test.obs.astype(float), test.next_obs) - model.delta_mean_) / model.delta_scale_
    median = np.median(err, axis=0)
    print(f"{task} {kind}: median one-step error / delta std = {np.round(median, 4)}")
    assert np.all(median < ONE_STEP[kind]), median
    assert np.all(median < 0.1 * np.median(baseline, axis=0))
    # Confident where it is right: the held-out steps it is most sure of are predicted well.
    sure = model.normalized_std(std) <= np.median(model.normalized_std(std))
    assert np.median(err[sure]) <= 2 * ONE_STEP[kind]


@pytest.mark.parametrize("kind", ["gp", "ensemble"])
@pytest.mark.parametrize("task", list(TASKS))
def test_ten_step_error(task: str, kind: str) -> None:
    spec, periodic, _train, test = _data(task)
    model = _fitted(task, kind)
    h = 10
    starts, stops = test.episode_bounds()
    rows = np.concatenate([np.arange(a, b - h + 1) for a, b in zip(starts, stops)])  # windows inside episodes
    state = test.obs[rows].astype(float)
    for k in range(h):
        state, _ = model.predict(state, test.action[rows + k])
    truth = test.next_obs[rows + h - 1].astype(float)
    err = np.abs(np.where(periodic, wrap_angle(state - truth), state - truth))
    width = spec.observation_high - spec.observation_low
    median = np.median(err / width, axis=0)
    print(f"{task} {kind}: median 10-step error / observation width = {np.round(median, 4)}")
    assert np.all(median < TEN_STEP[kind]), median


def test_periodic_delta_is_wrapped() -> None:
    # An angle stepping across +-pi moves by 0.2 rad, not by 2 pi - 0.2.
    rng = np.random.default_rng(0)
    obs = np.c_[rng.uniform(-np.pi, np.pi, 60), rng.normal(size=60)]
    nxt = np.c_[wrap_angle(obs[:, 0] + 0.2), obs[:, 1]]
    model = GPTransitionModel(periodic=[True, False], n_actions=2, random_state=0)
    model.fit(obs, np.zeros(60, np.int64), nxt)
    assert np.allclose(model.deltas(obs, nxt)[:, 0], 0.2)
    mean, _ = model.predict(np.array([[np.pi - 0.1, 0.0]]), np.array([0]))
    assert mean[0, 0] == pytest.approx(-np.pi + 0.1, abs=1e-3)


def test_invalid_inputs() -> None:
    model = GPTransitionModel(n_actions=2)
    with pytest.raises(RuntimeError, match="not fitted"):
        model.predict(np.zeros((1, 2)), np.zeros(1, np.int64))
    with pytest.raises(TypeError, match="integers"):
        model.fit(np.zeros((3, 2)), np.zeros(3), np.zeros((3, 2)))
    with pytest.raises(ValueError, match="shape"):
        model.fit(np.zeros((3, 2)), np.zeros(3, np.int64), np.zeros((3, 3)))


def test_ensemble_members_predict_alone_and_average_to_the_mean() -> None:
    test = _data("brl/MountainCar-v0")[3]
    model = _fitted("brl/MountainCar-v0", "ensemble")
    obs, actions = test.obs[:50].astype(float), test.action[:50]
    mean, std = model.predict(obs, actions)
    each = np.stack([model.predict_member(obs, actions, np.full(50, k)) for k in range(model.n_members)])
    np.testing.assert_allclose(each.mean(axis=0), mean, atol=1e-9)
    np.testing.assert_allclose(each.std(axis=0, ddof=1), std, atol=1e-9)
    # Rows in any order and any mix of members: row i is member[i]'s own prediction.
    member = np.random.default_rng(0).integers(0, model.n_members, 50)
    np.testing.assert_allclose(model.predict_member(obs, actions, member), each[member, np.arange(50)], atol=1e-12)
    for bad in (np.full(50, model.n_members), np.zeros(49, np.int64), np.zeros(50)):
        with pytest.raises(ValueError, match="member"):
            model.predict_member(obs, actions, bad)
