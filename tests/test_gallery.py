"""The task gallery: one captioned, non-blank frame per deterministic task, and an animated GIF per task family."""

from __future__ import annotations

import itertools
import os

os.environ.setdefault("MUJOCO_GL", "egl")  # before dm_control is imported anywhere

import matplotlib.image as mpimg
import numpy as np
import pytest
from PIL import Image, ImageSequence

import brl_mujoco
from brl_mujoco.cli import main
from brl_mujoco.gallery import (
    COLUMNS,
    GIF_FRAME_SECONDS,
    GIF_HOLD_SECONDS,
    LABEL_HEIGHT,
    gif_path,
    render_task_gallery,
    render_task_gifs,
)

# The gallery's tile order (the README's task table).
ORDER = ("MountainCar", "PendulumSwingup", "CartPoleBalance", "CartPoleSwingup", "RobotRotate", "RobotDribble",
         "RobotReceivePass")  # fmt: skip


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
    with pytest.raises(RuntimeError, match="MUJOCO_GL"):
        render_task_gifs(tmp_path)
    assert list(tmp_path.iterdir()) == []


def gif_frames(path) -> tuple[list[np.ndarray], list[int]]:
    """The decoded RGB frames of a GIF and how long each is shown (ms)."""
    with Image.open(path) as im:
        pairs = [(np.asarray(f.convert("RGB")), f.info["duration"]) for f in ImageSequence.Iterator(im)]
    return [f for f, _ in pairs], [d for _, d in pairs]


def test_brl_gallery_writes_an_animated_gif_the_same_each_time(tmp_path, capsys, gl_available):
    out = tmp_path / "images"
    capsys.readouterr()
    with pytest.raises(SystemExit) as exit_:
        main(["gallery", "--out", str(out), "--task", "MountainCar"])
    printed = capsys.readouterr().out.split()
    gif = out / "MountainCar.gif"
    assert exit_.value.code == 0 and printed == [str(gif)]
    assert [p.name for p in out.iterdir()] == ["MountainCar.gif"], "a temporary file (or tasks.png) was written"
    assert gif_path(out, "brl/MountainCarStochastic-v0") == gif  # a stochastic twin shares its family's GIF

    frames, durations = gif_frames(gif)
    assert len(frames) >= 5 and all(f.shape == (180, 240, 3) for f in frames)  # the default size
    assert gif.stat().st_size < 500_000
    # The car moves: consecutive frames differ (the GIF writer merges equal ones), the last is far from the first.
    assert all(not np.array_equal(a, b) for a, b in itertools.pairwise(frames))
    assert (np.abs(frames[0].astype(int) - frames[-1]).max(axis=-1) > 30).sum() > 20
    # Real time: a frame every GIF_FRAME_SECONDS (the last step may come sooner), then the end held.
    assert all(0 < d <= round(1000 * GIF_FRAME_SECONDS) for d in durations[:-1])
    assert durations[:-2] == [round(1000 * GIF_FRAME_SECONDS)] * (len(durations) - 2)
    assert durations[-1] == round(1000 * GIF_HOLD_SECONDS)

    again = render_task_gifs(tmp_path / "again", ["brl/MountainCar-v0"])
    assert again == [tmp_path / "again" / "MountainCar.gif"] and again[0].read_bytes() == gif.read_bytes()


def test_brl_gallery_rejects_an_unknown_task_before_writing(tmp_path, capsys):
    capsys.readouterr()
    with pytest.raises(SystemExit) as exit_:
        main(["gallery", "--out", str(tmp_path / "images"), "--task", "Nope"])
    err = capsys.readouterr().err
    assert exit_.value.code == 2 and err.startswith("brl gallery: error: unknown task 'Nope'")
    assert "brl/MountainCar-v0" in err and not (tmp_path / "images").exists()
    with pytest.raises(ValueError, match="unknown task 'Nope'"):
        render_task_gifs(tmp_path / "images", ["Nope"])
    assert not (tmp_path / "images").exists()
