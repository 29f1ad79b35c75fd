"""The dm_control side (`brl_mujoco.load`): clear errors for bad actions, the models' cameras."""

from __future__ import annotations

import gymnasium as gym
import mujoco
import numpy as np
import pytest

import brl_mujoco
from brl_mujoco.envs.domains import get_domain
from brl_mujoco.paths import asset_path

# What is allowed, as both environments say it: the index range and each index's label.
ALLOWED = r"integer in 0\.\.1 \(action spec DiscreteArray\(shape=\(\), num_values=2\): 0 'push left', 1 'push right'\)"
BAD_ACTIONS = [
    (99, r"got 99$"), (-1, r"got -1$"), (2, r"got 2$"), (np.int64(5), r"got 5$"), (np.nan, r"got nan \(float\)"),
    (0.5, r"got 0\.5 \(float\)"), (np.array([0, 1]), r"shape \(2,\)"), (np.array([1]), r"shape \(1,\)"),
    ([1], r"list of shape \(1,\)"), ("1", r"got '1' \(str\)"), (True, r"got True \(bool\)"), (None, r"NoneType"),
]  # fmt: skip


@pytest.mark.parametrize("action, got", BAD_ACTIONS, ids=lambda a: repr(a)[:20])
def test_dm_control_env_refuses_a_bad_action_with_a_value_error_naming_what_is_allowed(action, got):
    env = brl_mujoco.load("brl/CartPoleBalance-v0", seed=0)
    env.reset()
    with pytest.raises(ValueError, match=ALLOWED) as raised:
        env.step(action)
    assert raised.match(got)
    env.step(np.int64(1))  # numpy integers and 0-d arrays are fine
    assert env.step(np.array(0)).reward is not None


@pytest.mark.parametrize("action, got", BAD_ACTIONS, ids=lambda a: repr(a)[:20])
def test_gymnasium_env_gives_the_same_message(action, got):
    env = gym.make("brl/CartPoleBalance-v0")
    env.reset(seed=0)
    with pytest.raises(ValueError, match=ALLOWED) as raised:
        env.unwrapped.step(action)
    assert raised.match(got)
    if not isinstance(action, int | np.integer) or isinstance(action, bool):
        assert raised.type is not ValueError and issubclass(raised.type, TypeError)  # a TypeError as before


def test_soccer_action_error_names_every_label():
    env = brl_mujoco.load("brl/RobotRotate-v0", seed=0)
    env.reset()
    spec = brl_mujoco.get_spec("RobotRotate")
    with pytest.raises(ValueError, match=rf"0\.\.{spec.n_actions - 1}") as raised:
        env.step(spec.n_actions)
    assert all(repr(label) in str(raised.value) for label in spec.action_labels)


def models():
    return sorted({get_domain(t.spec.domain).MODEL for t in brl_mujoco.list_tasks()})


@pytest.mark.parametrize("model_file", models())
def test_every_registered_model_has_at_least_two_cameras(model_file):
    model = mujoco.MjModel.from_xml_path(str(asset_path(model_file)))
    names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_CAMERA, i) for i in range(model.ncam)]
    assert model.ncam >= 2, f"{model_file} has cameras {names}"
    assert all(names) and len(set(names)) == len(names)


def test_cartpole_floor_is_below_a_hanging_pole_and_takes_no_part_in_the_dynamics():
    env = brl_mujoco.load("brl/CartPoleSwingup-v0", seed=0)
    physics = env.physics
    physics.named.data.qpos["hinge"] = np.pi  # hanging down
    physics.forward()
    model = physics.named.model
    pole_bottom = physics.named.data.geom_xpos["pole"][2] - model.geom_size["pole"][1] - model.geom_size["pole"][0]
    assert pole_bottom == pytest.approx(-1.02)
    assert physics.named.data.geom_xpos["floor"][2] < pole_bottom
    assert model.geom_contype["floor"] == 0 and model.geom_conaffinity["floor"] == 0
