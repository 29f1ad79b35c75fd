"""Recordings of a run: a training episode replayed from the saved batch, the best policy's rollout.

Both write a Rerun ``.rrd`` file (`brl_mujoco.record.record_rollout`), or, to a path ending in
``.mp4``, a video of the same rollout filmed by `brl_mujoco.gallery.TaskCamera` (`VIDEO_WIDTH`
x `VIDEO_HEIGHT`, H.264, one frame per control step at the task's real-time rate; it needs the
``video`` extra's imageio-ffmpeg). `brl train --record-every` and `brl replay [--video]` put
them in the run directory's ``recordings/`` folder.

A recording is written to a temporary name, checked (``rerun rrd verify``; a video is decoded
whole and must hold every frame at its size) and only then moved into place: a failed write
(`OSError`, a full disk) or a file that does not check out
(`brl_mujoco.record.RecordingWriteError`) leaves the file it would have replaced as it was.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from brl_mujoco.config import ExperimentConfig
from brl_mujoco.data import Batch
from brl_mujoco.data.atomic import atomic_path
from brl_mujoco.rundir import RunDir, RunDirError

__all__ = [
    "VIDEO_HEIGHT",
    "VIDEO_SUFFIX",
    "VIDEO_WIDTH",
    "VideoUnavailableError",
    "episode_recording_path",
    "record_policy",
    "record_training_episode",
    "recording_is_complete",
    "verify_video",
]

VIDEO_SUFFIX = ".mp4"  # a recording path ending so is written as a video
VIDEO_WIDTH, VIDEO_HEIGHT = 320, 240  # frame size of a video (multiples of 16, as H.264 wants)


class VideoUnavailableError(RuntimeError):
    """Writing a video needs the ``video`` extra (imageio-ffmpeg), which is not installed."""


def recording_is_complete(path: str | os.PathLike[str]) -> bool:
    """Whether `path` is a recording that `rerun rrd verify` accepts (footer included)."""
    from brl_mujoco.record import RecordingVerificationError, verify_recording

    try:
        verify_recording(path)
    except (OSError, RecordingVerificationError):
        return False
    return True


def _write_verified(
    path: str | os.PathLike[str],
    write: Callable[[Path], dict[str, Any]],
    verify: Callable[[Path, dict[str, Any]], None] | None = None,
) -> dict[str, Any]:
    """`write(tmp)` a recording to a temporary beside `path`, check it, and only then move it onto `path`.

    `verify(tmp, result)` raises `RecordingVerificationError` on a bad file (default: ``rerun rrd verify``).
    """
    from brl_mujoco.record import RecordingVerificationError, RecordingWriteError, verify_recording

    with atomic_path(path) as tmp:
        result = write(tmp)
        try:
            if verify is None:
                verify_recording(tmp)
            else:
                verify(tmp, result)
        except (FileNotFoundError, RecordingVerificationError) as e:
            raise RecordingWriteError(f"{path}: the recording came out incomplete, so it replaced nothing "
                                      f"({' '.join(str(e).split())})") from None  # fmt: skip
    return result


def _imageio_ffmpeg() -> Any:
    """The imageio_ffmpeg module, or `VideoUnavailableError` naming the extra to install."""
    try:
        import imageio_ffmpeg
    except ImportError:
        raise VideoUnavailableError(
            'writing an .mp4 video needs imageio-ffmpeg: pip install "brl_mujoco[video]"'
        ) from None
    return imageio_ffmpeg


def verify_video(
    path: str | os.PathLike[str], frames: int, width: int = VIDEO_WIDTH, height: int = VIDEO_HEIGHT
) -> None:
    """Check that the video at `path` decodes whole to `frames` frames of `width` x `height` pixels.

    Raises:
        FileNotFoundError: If `path` does not exist.
        RecordingVerificationError: If it does not decode, or holds other frames.
        VideoUnavailableError: imageio-ffmpeg is not installed.
    """
    from brl_mujoco.record import RecordingVerificationError

    ffmpeg = _imageio_ffmpeg()
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no video at {path}")
    reader = ffmpeg.read_frames(str(path))
    try:
        size = next(reader)["size"]
        count = sum(1 for _ in reader)
    except (OSError, RuntimeError, StopIteration, KeyError) as e:  # what imageio-ffmpeg raises for a bad file
        raise RecordingVerificationError(f"ffmpeg could not decode {path}: {e}") from None
    finally:
        reader.close()
    if tuple(size) != (width, height) or count != frames:
        raise RecordingVerificationError(f"{path} decodes to {count} frames of {size[0]}x{size[1]}, "
                                         f"not {frames} of {width}x{height}")  # fmt: skip


@dataclass
class _Rollout:
    """One rollout of a run, as both kinds of recording play it: the environment, the policy, the start."""

    env: Any
    policy: Callable[[np.ndarray], Any]
    seed: int | None
    initial_state: Any
    max_steps: int
    q_function: Callable[[np.ndarray], Any] | None = None


def _film(rollout: _Rollout, path: Path) -> dict[str, Any]:
    """Play `rollout` as `record_rollout` does, writing each state's frame to the video `path`.

    Frame ``t`` shows state ``s_t`` (frame 0 the start state), as in a Rerun recording.
    """
    from brl_mujoco.gallery import TaskCamera

    ffmpeg = _imageio_ffmpeg()
    env, base = rollout.env, rollout.env.unwrapped
    options = None if rollout.initial_state is None else {"initial_state": rollout.initial_state}
    obs, _ = env.reset(seed=rollout.seed, options=options)
    camera = TaskCamera(env, VIDEO_WIDTH, VIDEO_HEIGHT)
    writer = ffmpeg.write_frames(str(path), (VIDEO_WIDTH, VIDEO_HEIGHT), fps=1 / base.task_spec.control_period,
                                 codec="libx264", ffmpeg_log_level="error")  # fmt: skip
    writer.send(None)  # starts ffmpeg
    steps, total_cost, entered = 0, 0.0, None
    terminated = truncated = False
    try:
        writer.send(camera.render())
        while not (terminated or truncated or steps >= rollout.max_steps):
            obs, _, terminated, truncated, info = env.step(rollout.policy(obs))
            total_cost += float(info["cost"])
            entered = info.get("entered")
            steps += 1
            writer.send(camera.render())
    finally:
        writer.close()
    return {"steps": steps, "frames": steps + 1, "total_cost": total_cost, "entered": entered,
            "terminated": bool(terminated), "truncated": bool(truncated), "sim_time": float(base.physics.data.time),
            "path": str(path)}  # fmt: skip


def _play(rollout: _Rollout, path: str | os.PathLike[str], config: ExperimentConfig) -> dict[str, Any]:
    """Write `rollout` to `path`, checked and atomically: a video for an .mp4 path, else a Rerun recording."""
    if Path(path).suffix == VIDEO_SUFFIX:
        _imageio_ffmpeg()  # a missing extra fails before anything runs
        return _write_verified(path, lambda tmp: _film(rollout, tmp),
                               lambda tmp, result: verify_video(tmp, result["frames"]))  # fmt: skip
    from brl_mujoco.record import record_rollout

    return _write_verified(path, lambda tmp: record_rollout(
        rollout.env,
        rollout.policy,
        tmp,
        seed=rollout.seed,
        initial_state=rollout.initial_state,
        max_steps=rollout.max_steps,
        q_function=rollout.q_function,
        config=json.loads(config.to_json()),
    ))  # fmt: skip


def episode_recording_path(run: RunDir, episode: int) -> Path:
    """Where `brl train --record-every` and `brl replay --episode` put training episode `episode`."""
    return run.recordings_dir / f"episode-{episode:04d}.rrd"


def record_training_episode(
    config: ExperimentConfig, batch: Batch, episode: int, path: str | os.PathLike[str]
) -> dict[str, Any]:
    """Record training episode `episode` (1-based) of a run by replaying it through the environment.

    `path` ending in ``.mp4`` gets a video, any other a Rerun recording. The environment is
    reset with the episode's own seed (which restores its start state, and the noise of a
    stochastic twin) and stepped with the saved actions. The result's ``"matches"`` says
    whether the replay reproduced the saved start observation and costs.

    Raises:
        RunDirError: there is no such episode in `batch`.
        OSError: the recording could not be written whole (`path` is left as it was).
        VideoUnavailableError: `path` ends in ``.mp4`` and imageio-ffmpeg is not installed.
    """
    import gymnasium as gym

    from brl_mujoco.experiment import episode_seed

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
        start = None if same_start else ep.obs[0].astype(float)
        result = _play(_Rollout(env, lambda _obs: next(actions), seed, start, len(ep)), path, config)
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

    `path` ending in ``.mp4`` gets a video (without the Q-values), any other a Rerun recording.

    Raises:
        RunDirError: `start` is not an evaluation start index.
        OSError: the recording could not be written whole (`path` is left as it was).
        VideoUnavailableError: `path` ends in ``.mp4`` and imageio-ffmpeg is not installed.
    """
    import gymnasium as gym

    from brl_mujoco.envs.registry import get_spec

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
        rollout = _Rollout(env, greedy, config.seed, starts[start], spec.evaluation.horizon,
                           q_function=lambda obs: (fqi.q_values(obs), fqi.q_std(obs)))  # fmt: skip
        result = _play(rollout, path, config)
    finally:
        env.close()
    result["path"] = str(path)
    result["start"] = start
    return result
