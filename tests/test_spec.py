"""Malformed task specs fail at load, naming the file, the key and what is allowed."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from brl_mujoco.envs.spec import TaskSpecError, load_spec
from brl_mujoco.paths import tasks_dir

GOOD = (tasks_dir() / "mountain_car.toml").read_text()


def write(tmp_path: Path, text: str) -> Path:
    (tmp_path / "data").mkdir(exist_ok=True)
    (tmp_path / "data" / "cls2-mountaincar-evaluation.init").write_text(
        (tasks_dir() / "data" / "cls2-mountaincar-evaluation.init").read_text()
    )
    path = tmp_path / "task.toml"
    path.write_text(text)
    return path


def test_shipped_mountain_car_spec_matches_cls2(tmp_path):
    spec = load_spec(write(tmp_path, GOOD))
    assert spec.features == ("position", "velocity") and spec.control_period == 0.05 and spec.horizon == 300
    np.testing.assert_array_equal(spec.actions, [[-4.0], [4.0]])
    assert spec.evaluation.start_states.shape == (1000, 2) and spec.evaluation.failure_cost == 1000.0
    assert spec.goal.contains(np.array([0.7, 0.0])) and not spec.goal.contains(np.array([0.69, 0.0]))
    assert not spec.working.contains(np.array([-1.21, 0.0]))


@pytest.mark.parametrize(
    "old, new, key, allowed",
    [
        ('domain = "mountain_car"', 'domain = "moon_car"', "domain", "known domains"),
        ("horizon = 300", "horizon = 0", "horizon", "integer >= 1"),
        ("horizon = 300", 'horizon = "long"', "horizon", "integer >= 1"),
        ("control_period = 0.05", "control_period = -1.0", "control_period", "positive"),
        ("position = [-1.2, 1.0]", "position = [1.0, -1.2]", "observation.position", "low <= high"),
        ("position = [-1.2, 1.0]", "speed = [-1.2, 1.0]", "observation.speed", "allowed"),
        ("values = [[-4.0], [4.0]]", "values = [[-4.0, 1.0], [4.0, 1.0]]", "actions.values", "length 1"),
        ("values = [[-4.0], [4.0]]", "values = [[4.0]]", "actions.values", "at least 2"),
        ("[actions]", '[actions]\nheading = "face_ball"', "actions.heading", "one of ['commanded']"),
        ("version = 0", "version = 1", "history", "must list 2 strings, 'v0: ...' to 'v1: ...'"),
        ("version = 0", 'version = 0\nhistory = ["first"]', "history", "one per version"),
        ("[actions]", "[actions]\nrepeat = 2", "actions.repeat", "allowed: ['heading', 'labels', 'values']"),
        ("terminal = true", "terminal = 1", "goal.terminal", "true or false"),
        ("step = 0.01", "step = nan", "costs.step", "number"),
        ("step = 0.01", "stepp = 0.01", "costs.stepp", "allowed"),
        ("position = [-0.75, -0.25]", "position = [-0.75, inf]", "start", "finite"),
        ('file = "data/cls2-mountaincar-evaluation.init"', 'file = "data/none.init"', "evaluation.file", "cannot read"),
        ("action_noise = 1.0", "action_noise = -1.0", "stochastic", ">= 0"),
        ("[costs]", "[costz]", "costz", "allowed"),
        ("[goal]", "[goall]", "goall", "allowed"),
    ],
)
def test_malformed_spec_names_file_key_and_allowed(tmp_path, old, new, key, allowed):
    assert old in GOOD
    path = write(tmp_path, GOOD.replace(old, new, 1))
    with pytest.raises(TaskSpecError) as err:
        load_spec(path)
    message = str(err.value)
    assert str(path) in message and f"[{key}]" in message and allowed in message, message


def test_face_ball_heading_needs_non_negative_turn_caps(tmp_path):
    good = (tasks_dir() / "robot_receive_pass.toml").read_text()
    spec = load_spec(write(tmp_path, good))
    assert spec.heading == "face_ball" and np.all(spec.actions[:, 2] >= 0)
    for old, new, allowed in [("[0.8, 1.5, 1]", "[0.8, 1.5, -1]", "must be >= 0"),
                              ('heading = "face_ball"', 'heading = "face_goal"', "['commanded', 'face_ball']")]:
        assert old in good
        with pytest.raises(TaskSpecError, match=r"\[actions\.(values|heading)\]") as err:
            load_spec(write(tmp_path, good.replace(old, new, 1)))
        assert allowed in str(err.value)


def test_toml_syntax_error_is_a_spec_error(tmp_path):
    with pytest.raises(TaskSpecError, match="cannot be read as TOML"):
        load_spec(write(tmp_path, GOOD + "\n[[[broken"))


def test_evaluation_from_seed_is_reproducible(tmp_path):
    text = GOOD.replace('file = "data/cls2-mountaincar-evaluation.init"', "seed = 3\ncount = 50")
    a, b = load_spec(write(tmp_path, text)), load_spec(write(tmp_path, text))
    np.testing.assert_array_equal(a.evaluation.start_states, b.evaluation.start_states)
    assert a.evaluation.start_states.shape == (50, 2)
    assert np.all(a.start.contains(a.evaluation.start_states))
