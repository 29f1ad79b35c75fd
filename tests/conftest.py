"""Shared fixtures: every registered id, a GL check for rendering tests, the CLI in this process."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # before dm_control is imported anywhere

from collections.abc import Callable
from pathlib import Path

import gymnasium as gym
import pytest

import brl_mujoco  # registers the ids
from brl_mujoco.cli import main


def all_ids() -> list[str]:
    return [t.env_id for t in brl_mujoco.list_tasks()]


@pytest.fixture(scope="session")
def gl_available() -> None:
    """Skip where no GL backend renders at all (as test_envs' render test does)."""
    env = gym.make("brl/MountainCar-v0", render_mode="rgb_array", width=32, height=24)
    env.reset(seed=0)
    try:
        env.render()
    except Exception as e:  # noqa: BLE001  (each backend fails differently)
        pytest.skip(f"no GL backend: {e}")
    finally:
        env.close()


@pytest.fixture
def brl_in_process(capsys: pytest.CaptureFixture[str]) -> Callable[..., tuple[int, str, str]]:
    """`brl ARGS` in this process, as a function of ARGS returning (exit status, stdout, stderr)."""

    def run(*args: str | Path) -> tuple[int, str, str]:
        capsys.readouterr()
        with pytest.raises(SystemExit) as exit_:
            main([str(a) for a in args])
        out, err = capsys.readouterr()
        return exit_.value.code, out, err

    return run


@pytest.fixture(scope="session")
def pendulum_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A tiny real run directory, read only: one NFQ episode of the pendulum (20 Rprop epochs, seed 3)."""
    path = tmp_path_factory.mktemp("run") / "run"
    with pytest.raises(SystemExit) as exit_:
        main(["train", "brl/PendulumSwingup-v0", "--learner", "nfq", "--episodes", "1", "--seed", "3", "--out", str(path),
              "--no-progress", "--set", "learner.regressor.n_epochs=20"])  # fmt: skip
    assert exit_.value.code == 0 and (path / "batch.npz").is_file()
    return path

