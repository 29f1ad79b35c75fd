"""A one-image gallery of the task families: one rendered frame per deterministic task.

`render_task_gallery` is what made ``docs/images/tasks.png``. It renders through MuJoCo's
offscreen GL context, so the caller must choose the backend with ``MUJOCO_GL`` (``egl`` or
``osmesa`` headless) before dm_control is first imported; this module sets nothing global.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

import gymnasium as gym
import numpy as np
from matplotlib.figure import Figure

from brl_mujoco.data.atomic import atomic_path
from brl_mujoco.envs.registry import list_tasks

__all__ = ["COLUMNS", "LABEL_HEIGHT", "render_task_gallery"]

COLUMNS = 4  # tiles per row
LABEL_HEIGHT = 28  # pixels of caption strip under each frame
_DPI = 100  # figure size is given in pixels / _DPI, so the PNG is exactly the tiled size


@dataclass(frozen=True)
class _View:
    """Where to start a task for its frame, and how to look at it.

    ``camera`` names one of the model's cameras (None: the environment's own `render`, the
    model's first camera). A ``distance`` instead gives a free camera aimed at the mean of
    the ``lookat`` bodies, for scenes whose fixed cameras show the subject too small.
    """

    initial_state: tuple[float, ...]
    camera: str | None = None
    lookat: tuple[str, ...] = ()
    distance: float = 0.0
    azimuth: float = 90.0
    elevation: float = -45.0


# States chosen to show what each task is about: the car partway up the left slope, poles
# swung out to the side (a pole at an angle shows the task better than one hanging straight), the
# soccer robot turned from its target heading (seen from above, so the target's heading bar
# shows beside the robot), away from its target, or facing a rolling ball.
_VIEWS: dict[str, _View] = {
    "MountainCar": _View((-0.9, 0.0)),
    "PendulumSwingup": _View((2.2, 0.0)),
    "CartPoleBalance": _View((0.25, 0.0, 0.3, 0.0), camera="track_cart"),
    "CartPoleSwingup": _View((1.3, 0.0, -0.3, 0.0), camera="track_cart"),
    "RobotRotate": _View((1.2, 0.0), lookat=("robot",), distance=2.2, elevation=-75.0),
    "RobotDribble": _View(
        (1.6, 0.9, 0.0, 0.0, 0.0, 0.35, 0.0), lookat=("robot", "world"), distance=3.5, elevation=-50.0
    ),
    "RobotReceivePass": _View(
        (2.6, 0.6, -2.5, 0.2, 0.0, 0.0, 0.0), lookat=("robot", "ball"), distance=3.8, elevation=-45.0
    ),
}


def _frame(env_id: str, view: _View, width: int, height: int) -> np.ndarray:
    """One RGB frame of `env_id` reset (seed 0) to the view's start state."""
    env = gym.make(env_id, render_mode="rgb_array", width=width, height=height)
    try:
        env.reset(seed=0, options={"initial_state": list(view.initial_state)})
        physics = env.unwrapped.physics
        try:
            if view.distance:
                from dm_control.mujoco.engine import MovableCamera

                lookat = np.mean([physics.named.data.xpos[b] for b in view.lookat], axis=0)
                camera = MovableCamera(physics, height=height, width=width)
                camera.set_pose(lookat, view.distance, view.azimuth, view.elevation)
                return camera.render()
            if view.camera is not None:
                return physics.render(height=height, width=width, camera_id=view.camera)
            return env.render()
        except Exception as e:  # GL errors come from several layers (dm_control, EGL, OSMesa, PyOpenGL)
            gl = os.environ.get("MUJOCO_GL")
            raise RuntimeError(f"rendering {env_id} failed with MUJOCO_GL={gl!r}: {e!r}; set MUJOCO_GL to a "
                               "backend this machine has (egl or osmesa headless)") from e  # fmt: skip
    finally:
        env.close()


def render_task_gallery(path: str | os.PathLike[str], *, width: int = 320, height: int = 240) -> Path:
    """Render one frame of every deterministic task and tile them, captioned, into a PNG.

    The tiles run `COLUMNS` to a row in the order of `_VIEWS` (tasks without a view of their
    own follow, from their default start and camera); each frame is `width` x `height`
    pixels with a `LABEL_HEIGHT` caption strip below it, so the image is
    ``COLUMNS * width`` by ``rows * (height + LABEL_HEIGHT)`` pixels. The file is written
    atomically: an interrupted call leaves any old `path` as it was.

    Args:
        path: the PNG to write; its folder is created.
        width: frame width in pixels.
        height: frame height in pixels.

    Returns:
        `path` as a `Path`.

    Raises:
        RuntimeError: ``MUJOCO_GL`` is unset, or rendering failed under its backend.
    """
    if not os.environ.get("MUJOCO_GL"):
        raise RuntimeError("render_task_gallery needs MUJOCO_GL set to a GL backend before dm_control is "
                           "imported (MUJOCO_GL=egl or osmesa headless)")  # fmt: skip
    tasks = [t for t in list_tasks() if not t.stochastic]
    order = list(_VIEWS)
    tasks.sort(key=lambda t: order.index(t.name) if t.name in order else len(order))

    frames = []
    for t in tasks:
        view = _VIEWS.get(t.name)
        if view is None:  # a new task: its default start state, the model's first camera
            view = _View(tuple(t.spec.start.low))
        frames.append((t.name, _frame(t.env_id, view, width, height)))

    rows = math.ceil(len(frames) / COLUMNS)
    tile_h = height + LABEL_HEIGHT
    fig_w, fig_h = COLUMNS * width, rows * tile_h
    # A bare Figure (no pyplot) renders with Agg on savefig and leaves matplotlib's state alone.
    fig = Figure(figsize=(fig_w / _DPI, fig_h / _DPI), dpi=_DPI, facecolor="white")
    for i, (name, frame) in enumerate(frames):
        row, col = divmod(i, COLUMNS)
        left, top = col * width, row * tile_h
        ax = fig.add_axes((left / fig_w, 1 - (top + height) / fig_h, width / fig_w, height / fig_h))
        ax.imshow(frame, interpolation="nearest", aspect="auto")
        ax.set_axis_off()
        fig.text((left + width / 2) / fig_w, 1 - (top + height + LABEL_HEIGHT / 2) / fig_h, name,
                 ha="center", va="center", fontsize=11)  # fmt: skip
    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=_DPI)
    return path
