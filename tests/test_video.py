"""Videos: Gymnasium's RecordVideo on our ids, and `brl replay --video` on a real tiny run."""

from __future__ import annotations

import io
import os

os.environ.setdefault("MUJOCO_GL", "egl")  # before dm_control is imported anywhere

import sys
from pathlib import Path

import gymnasium as gym
import imageio.v3 as iio
import numpy as np
import pytest
from gymnasium.wrappers import RecordVideo

import brl_mujoco
from brl_mujoco.cli import main
from brl_mujoco.data import load_batch
from brl_mujoco.gallery import TaskCamera
from brl_mujoco.record import RecordingVerificationError
from brl_mujoco.replay import VIDEO_HEIGHT, VIDEO_WIDTH, record_policy, verify_video
from brl_mujoco.rundir import RunDir

TASK = "brl/CartPoleBalance-v0"  # a policy after one episode drops the pole within a second: a short video


def moving(frames: np.ndarray) -> bool:
    """Whether a body moved between the first frame and the last: pixels changed beyond compression noise."""
    return int((np.abs(frames[0].astype(int) - frames[-1]).max(axis=-1) > 30).sum()) >= 5


# 9 frames: moviepy 2.2 drops the last frame of some lengths (it sums 1/fps per frame in floating
# point; moviepy issue 2507), and 9 at 20 (MountainCar) and at 50 (CartPole) frames a second is not one of them.
@pytest.mark.parametrize("env_id", ["brl/MountainCar-v0", TASK])
def test_record_video_writes_every_frame_of_an_episode(env_id, tmp_path, gl_available):
    steps, width, height = 8, 96, 64
    env = gym.make(env_id, render_mode="rgb_array", max_episode_steps=steps, width=width, height=height)
    folder = tmp_path / "videos"
    env = RecordVideo(env, str(folder), episode_trigger=lambda episode: episode == 0, disable_logger=True)
    env.reset(seed=0)
    first = env.render()
    done, n = False, 0
    while not done:
        _, _, terminated, truncated, _ = env.step(0)  # push left all along: the car or the cart moves
        done, n = terminated or truncated, n + 1
    env.close()

    assert n == steps, "the episode ended before its time limit"
    (video,) = folder.iterdir()
    assert video.name == "rl-video-episode-0.mp4" and video.stat().st_size > 1000
    frames = iio.imread(video, index=None)
    assert frames.shape == (steps + 1, height, width, 3)  # the start state and one per step
    assert np.abs(frames[0].astype(int) - first).mean() < 8, "the first frame is not the start state"
    assert moving(frames)


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> Path:
    """A tiny real run: one episode of cart-pole balancing."""
    path = tmp_path_factory.mktemp("run") / "run"
    with pytest.raises(SystemExit) as exit_:
        main(["train", TASK, "--episodes", "1", "--seed", "0", "--out", str(path), "--no-progress",
              "--set", "learner.regressor.n_epochs=20"])  # fmt: skip
    assert exit_.value.code == 0 and (path / "recordings" / "best-policy.rrd").is_file()
    return path


def start_frame(config, state) -> np.ndarray:
    env = gym.make(config.task)
    try:
        env.reset(seed=config.seed, options={"initial_state": list(state)})
        return TaskCamera(env, VIDEO_WIDTH, VIDEO_HEIGHT).render()
    finally:
        env.close()


@pytest.fixture(scope="module")
def best_video(run, gl_available) -> tuple[Path, str]:
    """`brl replay RUN --best --video`: the video's default path and what the command printed."""
    with pytest.MonkeyPatch.context() as mp:
        printed = io.StringIO()
        mp.setattr(sys, "stdout", printed)
        with pytest.raises(SystemExit) as exit_:
            main(["replay", str(run), "--best", "--video"])
    assert exit_.value.code == 0
    return run / "recordings" / "best-policy.mp4", printed.getvalue()


def test_replay_best_video_films_the_recorded_rollout(run, best_video, tmp_path):
    path, printed = best_video
    assert printed.strip() == str(path)

    rrd = RunDir.open(run)
    config = rrd.read_config()
    _, exp, _ = rrd.load_best_policy()
    try:  # the same rollout recorded for Rerun: its length
        recorded = record_policy(config, exp.fqi, tmp_path / "best.rrd")
    finally:
        exp.close()
    frames = iio.imread(path, index=None)
    assert frames.shape == (recorded["frames"], VIDEO_HEIGHT, VIDEO_WIDTH, 3)
    starts = brl_mujoco.get_spec(config.task).evaluation.start_states
    assert np.abs(frames[0].astype(int) - start_frame(config, starts[0])).mean() < 8
    assert moving(frames)
    assert sorted(p.name for p in path.parent.iterdir()) == ["best-policy.mp4", "best-policy.rrd"]


def test_replay_episode_video_has_a_frame_per_state(run, tmp_path, brl_in_process, gl_available):
    out_path = tmp_path / "episode-1.mp4"
    code, out, err = brl_in_process("replay", run, "--episode", "1", "--video", "--out", out_path)
    assert code == 0 and "differs" not in err, err
    assert out.strip() == str(out_path)
    batch, _ = load_batch(run / "batch.npz")
    steps = len(next(iter(batch.real().episodes())))
    verify_video(out_path, steps + 1)
    with pytest.raises(RecordingVerificationError, match=f"not {steps + 2} of"):
        verify_video(out_path, steps + 2)


class _FailingQ:
    """The run's best Q-function, but its greedy choice fails at the `fail_at`-th decision (a crash mid-write)."""

    def __init__(self, fqi, fail_at: int):
        self.fqi, self.calls, self.fail_at = fqi, 0, fail_at

    def greedy_actions(self, obs):
        self.calls += 1
        if self.calls == self.fail_at:
            raise RuntimeError("policy crashed")
        return self.fqi.greedy_actions(obs)

    def q_values(self, obs):
        return self.fqi.q_values(obs)

    def q_std(self, obs):
        return self.fqi.q_std(obs)


def test_a_failed_or_broken_video_replaces_nothing(run, best_video, tmp_path):
    good = best_video[0].read_bytes()
    frames = len(iio.imread(best_video[0], index=None))
    path = tmp_path / "best.mp4"
    path.write_bytes(good)
    rrd = RunDir.open(run)
    _, exp, _ = rrd.load_best_policy()
    try:
        with pytest.raises(RuntimeError, match="policy crashed"):
            record_policy(rrd.read_config(), _FailingQ(exp.fqi, fail_at=3), path)
    finally:
        exp.close()
    assert path.read_bytes() == good and [p.name for p in tmp_path.iterdir()] == ["best.mp4"]

    # What the check before the rename catches: a file cut short decodes to fewer frames, or not at all.
    cut = tmp_path / "cut.mp4"
    cut.write_bytes(good[: len(good) // 2])
    verify_video(path, frames)
    with pytest.raises(RecordingVerificationError, match="cut.mp4"):
        verify_video(cut, frames)


def test_replay_video_without_the_extra_is_one_line(run, tmp_path, brl_in_process, monkeypatch):
    monkeypatch.setitem(sys.modules, "imageio_ffmpeg", None)  # import imageio_ffmpeg now raises ImportError
    out_path = tmp_path / "v.mp4"
    code, out, err = brl_in_process("replay", run, "--best", "--video", "--out", out_path)
    assert code == 2 and out == ""
    assert err.count("\n") == 1 and err.startswith("brl replay: error: ")
    assert 'pip install "brl_mujoco[video]"' in err
    assert not out_path.exists() and list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    ("args", "needles"),
    [(["--video", "--out", "x.rrd"], ["x.rrd", "must end in .mp4"]),
     (["--out", "x.mp4"], ["x.mp4", "must end in .rrd", "--video"])],
)  # fmt: skip
def test_replay_out_must_match_the_kind(run, brl_in_process, args, needles):
    code, _, err = brl_in_process("replay", run, "--best", *args)
    assert code == 2 and err.startswith("brl replay: error: ")
    for needle in needles:
        assert needle in err
