"""The task gallery: one captioned, non-blank frame per deterministic task, written atomically."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # before dm_control is imported anywhere

import gymnasium as gym
import matplotlib.image as mpimg
import numpy as np
import pytest

import brl_mujoco
from brl_mujoco.gallery import COLUMNS, LABEL_HEIGHT, render_task_gallery

# The gallery's tile order (the README's task table).
ORDER = ("MountainCar", "PendulumSwingup", "CartPoleBalance", "CartPoleSwingup", "RobotRotate", "RobotDribble",
         "RobotReceivePass")  # fmt: skip


@pytest.fixture(scope="module")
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


def test_gallery_tiles_one_visible_frame_per_deterministic_task(tmp_path, gl_available):
    width, height = 160, 120
    names = ORDER
    assert sorted(t.name for t in brl_mujoco.list_tasks() if not t.stochastic) == sorted(ORDER)
    out = render_task_gallery(tmp_path / "images" / "tasks.png", width=width, height=height)

    assert out == tmp_path / "images" / "tasks.png" and out.is_file()
    assert sorted(p.name for p in out.parent.iterdir()) == ["tasks.png"], "a temporary file was left behind"
    image = mpimg.imread(out)[..., :3]
    rows = -(-len(names) // COLUMNS)
    assert COLUMNS == 4 and rows == 2
    assert image.shape[:2] == (rows * (height + LABEL_HEIGHT), COLUMNS * width)

    tiles = []
    for i in range(len(names)):
        row, col = divmod(i, COLUMNS)
        top, left = row * (height + LABEL_HEIGHT), col * width
        frame = image[top : top + height, left : left + width]
        caption = image[top + height : top + height + LABEL_HEIGHT, left : left + width]
        # A blank or failed render is one colour; a real scene has sky, floor and bodies.
        assert frame.reshape(-1, 3).std(axis=0).max() > 0.02, f"tile {i} ({names[i]}) is a constant colour"
        assert caption.min() < 0.5, f"tile {i} ({names[i]}) has no caption text"
        tiles.append(frame)
    for i in range(len(tiles)):
        for j in range(i + 1, len(tiles)):
            assert not np.array_equal(tiles[i], tiles[j]), f"tiles {i} and {j} are the same image"


def test_gallery_needs_mujoco_gl(monkeypatch, tmp_path):
    monkeypatch.delenv("MUJOCO_GL", raising=False)
    with pytest.raises(RuntimeError, match="MUJOCO_GL"):
        render_task_gallery(tmp_path / "tasks.png")
    assert not (tmp_path / "tasks.png").exists()
