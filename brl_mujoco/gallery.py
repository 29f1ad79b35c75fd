"""The README's pictures of the tasks: a still of every task and an animated GIF of each task family.

`render_task_gallery` tiles one frame per deterministic task into ``docs/images/tasks.png``;
`render_task_gifs` writes ``docs/images/<Task>.gif``, a few seconds of each task under a simple
controller; ``brl gallery`` runs both. `TaskCamera` renders an environment's current state from
its task's view, for these pictures and for ``brl replay --video``.

Rendering goes through MuJoCo's offscreen GL context, so the caller must choose the backend with
``MUJOCO_GL`` (``egl`` or ``osmesa`` headless) before dm_control is first imported; this module
sets nothing global.
"""

from __future__ import annotations

import itertools
import math
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from matplotlib.figure import Figure

from brl_mujoco.data.atomic import atomic_path
from brl_mujoco.envs.registry import get_spec, list_tasks
from brl_mujoco.envs.spec import TaskSpec

__all__ = [
    "COLUMNS", "GIF_FRAME_SECONDS", "GIF_HOLD_SECONDS", "LABEL_HEIGHT", "RenderError", "TaskCamera",
    "gif_path", "render_task_gallery", "render_task_gifs",
]  # fmt: skip

COLUMNS = 4  # tiles per row
LABEL_HEIGHT = 28  # pixels of caption strip under each frame
_DPI = 100  # figure size is given in pixels / _DPI, so the PNG is exactly the tiled size
GIF_FRAME_SECONDS = 0.1  # simulated (and shown) time between GIF frames: 10 frames a second, in real time
GIF_HOLD_SECONDS = 1.0  # how long a GIF shows its last frame before it loops
_GIF_COLOURS = 128  # one palette shared by every frame of a GIF (a small file, no flicker between frames)


class RenderError(RuntimeError):
    """Rendering failed: ``MUJOCO_GL`` is unset or names a backend this machine lacks."""


@dataclass(frozen=True)
class _View:
    """Where to start a task for its pictures, how to look at it, and what drives its GIF.

    ``camera`` names one of the model's cameras (None: the model's first camera). A
    ``distance`` instead gives a free camera aimed at the mean of the ``lookat`` bodies (followed
    as they move), for scenes whose fixed cameras show the subject too small.

    The GIF starts from ``clip_start`` (default: ``initial_state``) and runs for ``seconds`` or
    to the episode's end. ``controller`` drives it with the task's hand-coded controller
    (`brl_mujoco.baselines`); otherwise each step takes the action nearest to the command
    ``sign(gains . obs) * max |action|`` (no gains: the action nearest to no command at all).
    """

    initial_state: tuple[float, ...]
    camera: str | None = None
    lookat: tuple[str, ...] = ()
    distance: float = 0.0
    azimuth: float = 90.0
    elevation: float = -45.0
    clip_start: tuple[float, ...] | None = None
    controller: bool = False
    gains: tuple[float, ...] = ()
    seconds: float = 4.0


# States chosen to show what each task is about: the car partway up the left slope, poles
# swung out to the side (a pole at an angle shows the task better than one hanging straight), the
# soccer robot turned from its target heading (seen from above, so the target's heading bar
# shows beside the robot), away from its target, or facing a rolling ball. The GIFs: the car
# pushed the way it rolls (pumping energy until it reaches the hilltop), the pendulum likewise
# from hanging almost straight down until it swings up, the balancing pole under a switching
# linear state feedback that rights it and centres the cart, the swing-up pole swinging freely,
# and the robot tasks under their hand-coded controllers.
_VIEWS: dict[str, _View] = {
    "MountainCar": _View((-0.9, 0.0), gains=(0.0, 1.0)),
    "PendulumSwingup": _View((2.2, 0.0), clip_start=(3.0, 0.0), gains=(0.0, 1.0)),
    "CartPoleBalance": _View((0.25, 0.0, 0.3, 0.0), camera="track_cart", gains=(1.0, 0.2, 0.05, 0.1), seconds=2.5),
    "CartPoleSwingup": _View((1.3, 0.0, -0.3, 0.0), camera="track_cart", seconds=3.0),
    "RobotRotate": _View((1.2, 0.0), lookat=("robot",), distance=2.2, elevation=-75.0, controller=True),
    "RobotDribble": _View(
        (1.6, 0.9, 0.0, 0.0, 0.0, 0.35, 0.0), lookat=("robot", "world"), distance=3.5, elevation=-50.0, controller=True
    ),
    "RobotReceivePass": _View(
        (2.6, 0.6, -2.5, 0.2, 0.0, 0.0, 0.0), lookat=("robot", "ball"), distance=3.8, elevation=-45.0, controller=True
    ),
}


def _view_of(spec: TaskSpec) -> _View:
    """The task's view; a task without one of its own: its default start state, the model's first camera."""
    return _VIEWS.get(spec.name) or _View(tuple(spec.start.low))


def _require_gl(what: str) -> None:
    if not os.environ.get("MUJOCO_GL"):
        raise RenderError(f"{what} needs MUJOCO_GL set to a GL backend before dm_control is imported "
                          "(MUJOCO_GL=egl or osmesa headless)")  # fmt: skip


def _render_error(task: str, error: Exception) -> RenderError:
    gl = os.environ.get("MUJOCO_GL")
    return RenderError(f"rendering {task} failed with MUJOCO_GL={gl!r}: {error!r}; set MUJOCO_GL to a "
                       "backend this machine has (egl or osmesa headless)")  # fmt: skip


class TaskCamera:
    """Renders a brl_mujoco environment's current state from its task's view, as the gallery shows it.

    Args:
        env: A `BrlEnv`, possibly wrapped (its physics is read from ``env.unwrapped``); any
            ``render_mode``.
        width: Frame width in pixels (at most the model's offscreen width, 640 by default).
        height: Frame height in pixels.

    Raises:
        RenderError: The GL context could not be made (``MUJOCO_GL`` names no working backend).
    """

    def __init__(self, env: Any, width: int = 320, height: int = 240):
        from dm_control.mujoco.engine import Camera, MovableCamera

        base = getattr(env, "unwrapped", env)
        self._task = base.task_spec.name
        self._physics = base.physics
        self._view = _view_of(base.task_spec)
        try:
            if self._view.distance:
                self._camera = MovableCamera(self._physics, height=height, width=width)
            else:
                camera_id = 0 if self._view.camera is None else self._view.camera
                self._camera = Camera(self._physics, height=height, width=width, camera_id=camera_id)
        except Exception as e:  # GL errors come from several layers (dm_control, EGL, OSMesa, PyOpenGL)
            raise _render_error(self._task, e) from e

    def render(self) -> np.ndarray:
        """The current state as a new RGB ``(height, width, 3)`` uint8 frame."""
        view = self._view
        try:
            if view.distance:
                lookat = np.mean([self._physics.named.data.xpos[b] for b in view.lookat], axis=0)
                self._camera.set_pose(lookat, view.distance, view.azimuth, view.elevation)
            return self._camera.render().copy()  # the camera renders every frame into one buffer
        except Exception as e:  # as in __init__
            raise _render_error(self._task, e) from e


def _frame(env_id: str, view: _View, width: int, height: int) -> np.ndarray:
    """One RGB frame of `env_id` reset (seed 0) to the view's start state."""
    env = gym.make(env_id)
    try:
        env.reset(seed=0, options={"initial_state": list(view.initial_state)})
        return TaskCamera(env, width, height).render()
    finally:
        env.close()


def _deterministic_tasks(tasks: Sequence[str] | None) -> list[Any]:
    """The deterministic tasks named by `tasks` (names or ids, all when None), in the gallery's order."""
    infos = [t for t in list_tasks() if not t.stochastic]
    if tasks is not None:
        names = {get_spec(t).name for t in tasks}  # unknown names raise, listing the known ids
        infos = [t for t in infos if t.name in names]
    order = list(_VIEWS)
    return sorted(infos, key=lambda t: order.index(t.name) if t.name in order else len(order))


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
        RenderError: ``MUJOCO_GL`` is unset, or rendering failed under its backend.
    """
    _require_gl("render_task_gallery")
    frames = [(t.name, _frame(t.env_id, _view_of(t.spec), width, height)) for t in _deterministic_tasks(None)]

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


def gif_path(folder: str | os.PathLike[str], task: str) -> Path:
    """Where `render_task_gifs` puts the GIF of `task` (a name or id; a stochastic twin's is its family's)."""
    return Path(folder) / f"{get_spec(task).name}.gif"


def _clip_policy(spec: TaskSpec, view: _View) -> Callable[[np.ndarray], int]:
    """The policy that drives a task's GIF (see `_View`)."""
    if view.controller:
        from brl_mujoco.baselines import controller_for

        controller = controller_for(spec.name)
        return lambda obs: int(controller(obs[None])[0])
    gains, reach = np.asarray(view.gains, dtype=float), np.abs(spec.actions).max(axis=0)

    def switching(obs: np.ndarray) -> int:
        command = (np.sign(gains @ obs) if gains.size else 0.0) * reach
        return int(np.argmin(np.linalg.norm(spec.actions - command, axis=1)))

    return switching


def _clip_frames(env_id: str, view: _View, width: int, height: int) -> tuple[list[np.ndarray], list[int]]:
    """The frames of a task's GIF and how long each is shown, in milliseconds."""
    env = gym.make(env_id)
    try:
        spec = env.unwrapped.task_spec
        stride = max(1, round(GIF_FRAME_SECONDS / spec.control_period))  # steps between frames
        steps = round(view.seconds / spec.control_period)
        policy = _clip_policy(spec, view)
        start = view.initial_state if view.clip_start is None else view.clip_start
        obs, _ = env.reset(seed=0, options={"initial_state": list(start)})
        camera = TaskCamera(env, width, height)
        frames, shown = [camera.render()], [0]
        for step in range(1, steps + 1):
            obs, _, terminated, truncated, _ = env.step(policy(obs))
            done = terminated or truncated or step == steps
            if step % stride == 0 or done:
                frames.append(camera.render())
                shown.append(step)
            if done:
                break
    finally:
        env.close()
    # Frame i is shown until the state of frame i + 1, in simulated time; the last one is held.
    durations = [round(1000 * (b - a) * spec.control_period) for a, b in itertools.pairwise(shown)]
    return frames, [*durations, round(1000 * GIF_HOLD_SECONDS)]


def _write_gif(path: Path, frames: list[np.ndarray], durations: list[int]) -> None:
    """Write `frames` as a looping GIF with one shared palette (deterministic: no dithering), atomically."""
    from PIL import Image

    # The palette is fitted to the first and last frames together: between them they hold every colour of the
    # scene. An octree keeps the colours of small bodies, which a median cut gives up to the large sky and floor.
    palette = Image.fromarray(np.concatenate([frames[0], frames[-1]])).quantize(
        _GIF_COLOURS, method=Image.Quantize.FASTOCTREE, dither=Image.Dither.NONE
    )
    images = [Image.fromarray(f).quantize(palette=palette, dither=Image.Dither.NONE) for f in frames]
    with atomic_path(path) as tmp:
        images[0].save(tmp, format="GIF", save_all=True, append_images=images[1:], duration=durations, loop=0)


def render_task_gifs(
    folder: str | os.PathLike[str], tasks: Sequence[str] | None = None, *, width: int = 240, height: int = 180
) -> list[Path]:
    """Write an animated GIF of each deterministic task family: ``folder/<Task>.gif`` (`gif_path`).

    Each starts from the task's gallery state and runs a few seconds under a simple controller
    (the robot tasks' hand-coded ones; see `_View`), or to the episode's end, filmed by
    `TaskCamera`: one frame every `GIF_FRAME_SECONDS` of simulated time, shown for that long
    (real time), the last held `GIF_HOLD_SECONDS`. The same call writes the same bytes (seed 0,
    no dithering, one palette per GIF) on a given machine and GL backend. Each file is written
    atomically.

    Args:
        folder: Where to write; created if missing.
        tasks: Task names or ids (a stochastic twin counts as its family); None: every task.
        width: Frame width in pixels.
        height: Frame height in pixels.

    Returns:
        The GIFs written, in the gallery's order.

    Raises:
        ValueError: A task is unknown (the message lists the known ids).
        RenderError: ``MUJOCO_GL`` is unset, or rendering failed under its backend.
    """
    _require_gl("render_task_gifs")
    written = []
    for t in _deterministic_tasks(tasks):
        frames, durations = _clip_frames(t.env_id, _view_of(t.spec), width, height)
        path = gif_path(folder, t.name)
        _write_gif(path, frames, durations)
        written.append(path)
    return written
