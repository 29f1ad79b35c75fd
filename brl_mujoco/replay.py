"""Recordings of a run: a training episode replayed from the saved batch, the best policy's rollout.

Both write a Rerun ``.rrd`` file atomically (`brl_mujoco.record.record_rollout`); `brl train
--record-every` and `brl replay` put them in the run directory's ``recordings/`` folder.

A recording is written to a temporary name, checked with ``rerun rrd verify`` and only then
moved into place: a failed write (`OSError`, a full disk) or a file that does not verify
(`brl_mujoco.record.RecordingWriteError`) leaves the file it would have replaced as it was.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from brl_mujoco.config import ExperimentConfig
from brl_mujoco.data import Batch
from brl_mujoco.data.atomic import atomic_path
from brl_mujoco.rundir import RunDir, RunDirError

__all__ = [
    "episode_recording_path",
    "record_policy",
    "record_training_episode",
    "recording_is_complete",
]


def recording_is_complete(path: str | os.PathLike[str]) -> bool:
    """Whether `path` is a recording that `rerun rrd verify` accepts (footer included)."""
    from brl_mujoco.record import RecordingVerificationError, verify_recording

    try:
        verify_recording(path)
    except (OSError, RecordingVerificationError):
        return False
    return True


def _write_verified(path: str | os.PathLike[str], write: Callable[[Path], dict[str, Any]]) -> dict[str, Any]:
    """`write(tmp)` a recording to a temporary beside `path`, verify it, and only then move it onto `path`."""
    from brl_mujoco.record import RecordingVerificationError, RecordingWriteError, verify_recording

    with atomic_path(path) as tmp:
        result = write(tmp)
        try:
            verify_recording(tmp)
        except (FileNotFoundError, RecordingVerificationError) as e:
            raise RecordingWriteError(f"{path}: the recording came out incomplete, so it replaced nothing "
                                      f"({' '.join(str(e).split())})") from None  # fmt: skip
    return result


def episode_recording_path(run: RunDir, episode: int) -> Path:
    """Where `brl train --record-every` and `brl replay --episode` put training episode `episode`."""
    return run.recordings_dir / f"episode-{episode:04d}.rrd"


def record_training_episode(
    config: ExperimentConfig, batch: Batch, episode: int, path: str | os.PathLike[str]
) -> dict[str, Any]:
    """Record training episode `episode` (1-based) of a run by replaying it through the environment.

    The environment is reset with the episode's own seed (which restores its start state, and
    the noise of a stochastic twin) and stepped with the saved actions. The result's
    ``"matches"`` says whether the replay reproduced the saved start observation and costs.

    Raises:
        RunDirError: there is no such episode in `batch`.
        OSError: the recording could not be written whole (`path` is left as it was).
    """
    import gymnasium as gym

    from brl_mujoco.experiment import episode_seed
    from brl_mujoco.record import record_rollout

    episodes = list(batch.real().episodes())
    if not 1 <= episode <= len(episodes):
        raise RunDirError(f"no training episode {episode}: the run's batch holds episodes 1..{len(episodes)}")
    ep = episodes[episode - 1]
    seed = episode_seed(config.seed, episode - 1)
    env = gym.make(config.task)
    try:
        obs, _ = env.reset(seed=seed)
        same_start = bool(np.array_equal(np.asarray(obs, dtype=np.float32), ep.obs[0]))
        actions = iter(ep.action.tolist())
        result = _write_verified(path, lambda tmp: record_rollout(
            env,
            lambda _obs: next(actions),
            tmp,
            seed=seed,
            initial_state=None if same_start else ep.obs[0].astype(float),
            max_steps=len(ep),
            config=json.loads(config.to_json()),
        ))  # fmt: skip
    finally:
        env.close()
    result["path"] = str(path)
    result["episode"] = episode
    result["matches"] = bool(
        same_start
        and result["steps"] == len(ep)
        and math.isclose(result["total_cost"], float(ep.cost.sum()), rel_tol=1e-9, abs_tol=1e-9)
    )
    return result


def record_policy(config: ExperimentConfig, fqi: Any, path: str | os.PathLike[str], start: int = 0) -> dict[str, Any]:
    """Record the greedy policy of `fqi` from evaluation start state `start`, with its Q-values.

    Raises:
        RunDirError: `start` is not an evaluation start index.
        OSError: the recording could not be written whole (`path` is left as it was).
    """
    import gymnasium as gym

    from brl_mujoco.envs.registry import get_spec
    from brl_mujoco.record import record_rollout

    spec = get_spec(config.task)
    starts = spec.evaluation.start_states
    if not 0 <= start < len(starts):
        raise RunDirError(f"no evaluation start {start}: {config.task} has starts 0..{len(starts) - 1}")
    # The evaluation horizon, past the training one the registered TimeLimit would cut at.
    env = gym.make(config.task, horizon=spec.evaluation.horizon, max_episode_steps=spec.evaluation.horizon)
    period, held = config.action_repeat, {"step": 0, "action": 0}

    def greedy(obs: np.ndarray) -> int:  # chooses every `period` steps, as in evaluation
        if held["step"] % period == 0:
            held["action"] = int(fqi.greedy_actions(np.asarray(obs)[None])[0])
        held["step"] += 1
        return held["action"]

    try:
        result = _write_verified(path, lambda tmp: record_rollout(
            env,
            greedy,
            tmp,
            seed=config.seed,
            initial_state=starts[start],
            max_steps=spec.evaluation.horizon,
            q_function=lambda obs: (fqi.q_values(obs), fqi.q_std(obs)),
            config=json.loads(config.to_json()),
        ))  # fmt: skip
    finally:
        env.close()
    result["path"] = str(path)
    result["start"] = start
    return result
