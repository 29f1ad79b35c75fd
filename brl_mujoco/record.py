"""Rerun recordings (``.rrd``) of rollouts: the scene, the body motion and the learner's view.

A recording holds the model's geometry once (static), every moving body's pose per frame, and
the learner's side of each step as time series, with a default blueprint that puts the 3D view
beside the plots. It is logged by its own `rerun.RecordingStream` (never the global one, no
viewer, no GL, no display) into memory and written to its file in one go when it is closed, so
a headless training run writes recordings, several can be written in one process, and a failed
write (a full disk) raises `OSError` like any other file write. (Rerun's own file writer only
logs a failed write, leaves the file without its footer, and can then hang the process.) View
one with ``rerun FILE.rrd``.

Timelines: ``step`` (sequence: the frame index, 0 for the start state) and ``sim_time``
(duration, seconds of MuJoCo time, ``data.time``).

Entity paths (parts escaped by `entity_path`, e.g. ``series/q/push\\ left``):

| path | content | when |
|---|---|---|
| ``world`` | ``ViewCoordinates`` right-handed, z up (MuJoCo's convention) | static |
| ``world/<body>`` | ``Transform3D``: the body's world pose (``xpos``, ``xquat``) | per frame; static for bodies welded to the world |
| ``world/<body>/<geom>`` | ``Transform3D`` of the geom in its body's frame, and its shape: ``Boxes3D``, ``Ellipsoids3D`` (spheres, ellipsoids), ``Capsules3D``, ``Cylinders3D``, ``Mesh3D`` (meshes, planes as a quad) | static |
| ``series/action`` | ``Scalars``: the action index chosen at the frame | per decision |
| ``series/cost`` | ``Scalars``: the cost paid on the step that reached the frame | per step |
| ``series/q/<action label>`` | ``Scalars``: Q(s, a) for every action at the frame's state | when given |
| ``series/q_std/<action label>`` | ``Scalars``: predictive std of Q (GP learners) | when given |
| ``series/observation/<feature>`` | ``Scalars``: the observation | when given |
| ``events`` | ``TextLog``: goal or failure set entered | when it happens |
| ``config`` | ``TextDocument``: the learner config as JSON | static, when given |

Bodies and geoms are named by their MJCF names (``body_<id>``, ``geom_<id>`` when unnamed);
the world body is ``world``, so ground geoms live under ``world/world/``. Geoms with zero
alpha, height fields and SDF geoms are not drawn. Colours are the geom's ``rgba``, or its
material's where the geom keeps MuJoCo's default rgba, times the mean colour of the material's
texture (so a checker floor is drawn in its average colour).

Frame alignment in `record_rollout` (Gymnasium's): frame ``t`` shows state ``s_t`` with
``Q(s_t, .)`` and the action ``a_t`` taken from it; the cost of that step is logged at frame
``t + 1``, with the state it led to. An episode of ``T`` steps has ``T + 1`` frames.
"""

from __future__ import annotations

import importlib.util
import json
import math
import os
import shutil
import subprocess
import sys
import uuid
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any, Self

import mujoco
import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from brl_mujoco.validation import check_integer, is_integer

__all__ = [
    "RecordingVerificationError",
    "RecordingWriteError",
    "RolloutRecorder",
    "entity_path",
    "read_component",
    "record_rollout",
    "summarize_recording",
    "verify_recording",
]

STEP_TIMELINE = "step"
SIM_TIME_TIMELINE = "sim_time"

# MuJoCo's compiled default geom rgba: a geom still carrying it takes its material's colour.
_DEFAULT_GEOM_RGBA = np.array([0.5, 0.5, 0.5, 1.0])
# Size used for an infinite plane (size 0 along an axis), in multiples of the model extent.
_INFINITE_PLANE_EXTENTS = 5.0


class RecordingVerificationError(RuntimeError):
    """`rerun rrd verify` rejected a recording (its output is in the message)."""


class RecordingWriteError(OSError):
    """A recording written to disk that does not verify (`verify_recording`): it must not be kept."""


def entity_path(*parts: str) -> str:
    """The Rerun entity path of the given parts, each escaped (as they appear when read back).

    Example: ``entity_path("series", "q", "push left") == "/series/q/push\\\\ left"``.
    """
    return rr.new_entity_path(list(parts))


def _xyzw(quat_wxyz: np.ndarray) -> np.ndarray:
    """MuJoCo's (w, x, y, z) quaternion in Rerun's (x, y, z, w) order."""
    return np.asarray(quat_wxyz, dtype=np.float64)[..., [1, 2, 3, 0]]


def _finite_vector(name: str, value: Any, length: int | None, what: str = "") -> np.ndarray:
    """`value` as a finite 1-D float64 array of `length` (when given), or a clear error."""
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be a 1-D array of numbers, got {value!r}") from None
    if array.ndim != 1:
        raise ValueError(f"{name} must be 1-D, got shape {array.shape}")
    if length is not None and array.shape[0] != length:
        raise ValueError(f"{name} must have {length} entries{what}, got {array.shape[0]}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} must be finite, got {array}")
    return array


def _finite_scalar(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise TypeError(f"{name} must be a number, got {value!r} ({type(value).__name__})")
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value}")
    return value


def _json_default(value: Any) -> Any:
    """JSON for the numpy and path values a config commonly holds; anything else is an error."""
    if isinstance(value, np.ndarray | np.generic):
        return value.tolist()
    if isinstance(value, os.PathLike):
        return os.fspath(value)
    if isinstance(value, set | frozenset | tuple):
        return list(value)
    raise TypeError(f"config value {value!r} ({type(value).__name__}) is not JSON serializable")


def _name(model: mujoco.MjModel, obj: mujoco.mjtObj, index: int, fallback: str) -> str:
    return mujoco.mj_id2name(model, obj, index) or f"{fallback}_{index}"


def _geom_colour(model: mujoco.MjModel, geom: int) -> np.ndarray:
    """The geom's RGBA in 0..255: its own rgba, else its material's (times its texture's mean)."""
    rgba = model.geom_rgba[geom].astype(np.float64)
    mat = int(model.geom_matid[geom])
    if mat >= 0 and np.allclose(rgba, _DEFAULT_GEOM_RGBA):
        rgba = model.mat_rgba[mat].astype(np.float64)
        tex = int(model.mat_texid[mat, int(mujoco.mjtTextureRole.mjTEXROLE_RGB)])
        if tex >= 0 and model.tex_nchannel[tex] >= 3:
            start = int(model.tex_adr[tex])
            n = int(model.tex_width[tex] * model.tex_height[tex])
            channels = int(model.tex_nchannel[tex])
            pixels = model.tex_data[start : start + n * channels].reshape(n, channels)
            rgba[:3] *= pixels[:, :3].mean(axis=0) / 255.0
    return np.round(np.clip(rgba, 0.0, 1.0) * 255).astype(np.uint8)


def _mesh(model: mujoco.MjModel, mesh: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Vertices (in the geom frame: MuJoCo already re-centred them), faces and vertex normals."""
    v0, nv = int(model.mesh_vertadr[mesh]), int(model.mesh_vertnum[mesh])
    f0, nf = int(model.mesh_faceadr[mesh]), int(model.mesh_facenum[mesh])
    vertices = np.asarray(model.mesh_vert[v0 : v0 + nv], dtype=np.float32)
    faces = np.asarray(model.mesh_face[f0 : f0 + nf], dtype=np.uint32)
    # Area-weighted vertex normals from the faces: MuJoCo's own normals are per face corner.
    a, b, c = (vertices[faces[:, k]] for k in range(3))
    face_normals = np.cross(b - a, c - a)
    normals = np.zeros_like(vertices)
    for k in range(3):
        np.add.at(normals, faces[:, k], face_normals)
    lengths = np.linalg.norm(normals, axis=1, keepdims=True)
    normals = np.divide(normals, lengths, out=np.zeros_like(normals), where=lengths > 0)
    return vertices, faces, normals


def _geom_archetype(model: mujoco.MjModel, geom: int) -> Any | None:
    """The Rerun archetype drawing one geom in its own frame, or None for geoms not drawn."""
    kind = mujoco.mjtGeom(int(model.geom_type[geom]))
    size = model.geom_size[geom].astype(np.float64)
    colour = _geom_colour(model, geom)
    solid = rr.components.FillMode.Solid
    match kind:
        case mujoco.mjtGeom.mjGEOM_BOX:
            return rr.Boxes3D(half_sizes=[size], colors=[colour], fill_mode=solid)
        case mujoco.mjtGeom.mjGEOM_SPHERE:
            return rr.Ellipsoids3D(radii=[size[0]], colors=[colour], fill_mode=solid)
        case mujoco.mjtGeom.mjGEOM_ELLIPSOID:
            return rr.Ellipsoids3D(half_sizes=[size], colors=[colour], fill_mode=solid)
        case mujoco.mjtGeom.mjGEOM_CAPSULE:
            # MuJoCo's capsule is centred with half-length size[1]; Rerun's starts at the origin.
            return rr.Capsules3D(lengths=[2 * size[1]], radii=[size[0]], translations=[[0.0, 0.0, -size[1]]],
                                 colors=[colour], fill_mode=solid)  # fmt: skip
        case mujoco.mjtGeom.mjGEOM_CYLINDER:
            return rr.Cylinders3D(lengths=[2 * size[1]], radii=[size[0]], colors=[colour], fill_mode=solid)
        case mujoco.mjtGeom.mjGEOM_PLANE:
            infinite = _INFINITE_PLANE_EXTENTS * max(float(model.stat.extent), 1.0)
            hx, hy = (s if s > 0 else infinite for s in size[:2])
            corners = np.array([[-hx, -hy, 0], [hx, -hy, 0], [hx, hy, 0], [-hx, hy, 0]], dtype=np.float32)
            return rr.Mesh3D(vertex_positions=corners, triangle_indices=[[0, 1, 2], [0, 2, 3]],
                             vertex_normals=np.tile([0.0, 0.0, 1.0], (4, 1)), albedo_factor=colour)  # fmt: skip
        case mujoco.mjtGeom.mjGEOM_MESH:
            vertices, faces, normals = _mesh(model, int(model.geom_dataid[geom]))
            return rr.Mesh3D(vertex_positions=vertices, triangle_indices=faces, vertex_normals=normals,
                             albedo_factor=colour)  # fmt: skip
        case _:  # height fields and SDFs: not drawn (no task uses them yet)
            return None


def _default_blueprint() -> rrb.Blueprint:
    """The 3D scene (with the config in a tab) beside the learner's time series."""
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Tabs(rrb.Spatial3DView(name="scene", origin="world"), rrb.TextDocumentView(name="config", origin="config")),
            rrb.Vertical(
                rrb.TimeSeriesView(name="Q-values", origin="series/q"),
                rrb.TimeSeriesView(name="Q std", origin="series/q_std"),
                rrb.TimeSeriesView(name="cost", origin="series/cost"),
                rrb.TimeSeriesView(name="action", origin="series/action"),
                rrb.TimeSeriesView(name="observation", origin="series/observation"),
            ),
            column_shares=[3, 2],
        ),
        rrb.TimePanel(timeline=STEP_TIMELINE),
    )


class RolloutRecorder:
    """Writes one rollout of a MuJoCo model to a Rerun ``.rrd`` file.

    The geometry is logged at construction; call `log_step` once per frame and `close` (or use
    the recorder as a context manager) to write the file: the recording is held in memory until
    then, and a recorder that was not closed writes nothing.

    Args:
        path: The ``.rrd`` file to write when closed (its folder is created at construction; an
            existing file is replaced).
        model: The MuJoCo model whose bodies and geoms are drawn.
        application_id: Rerun application id (recordings with the same id share blueprints).
        recording_name: Name shown in the viewer's recording list (default: the file stem).
        action_labels: One label per discrete action; fixes the action count, checked against
            ``action`` and the length of ``q_values``/``q_std``. Without it the first
            ``q_values`` fixes the count and the labels are the indices.
        observation_labels: One label per observation entry (default: the indices).
        config: The learner config, logged as a JSON text document (must be JSON-serializable;
            numpy values, paths and tuples are converted).

    Raises:
        TypeError: On a model that is not an ``MjModel`` or a config that is not JSON.
        ValueError: On empty or duplicate labels.
    """

    def __init__(self, path: str | os.PathLike[str], model: mujoco.MjModel, *, application_id: str = "brl_mujoco",
                 recording_name: str | None = None, action_labels: Sequence[str] | None = None,
                 observation_labels: Sequence[str] | None = None, config: Mapping[str, Any] | None = None) -> None:  # fmt: skip
        if not isinstance(model, mujoco.MjModel):
            raise TypeError(f"model must be a mujoco.MjModel, got {type(model).__name__}")
        self.path = Path(path)
        self.model = model
        self.action_labels = self._labels("action_labels", action_labels)
        self.observation_labels = self._labels("observation_labels", observation_labels)
        config_text = None
        if config is not None:
            if not isinstance(config, Mapping):
                raise TypeError(f"config must be a mapping (dict), got {type(config).__name__}")
            config_text = json.dumps(config, indent=2, sort_keys=True, default=_json_default)

        self.path.parent.mkdir(parents=True, exist_ok=True)
        # A fresh recording id each time: the default id is shared by the whole process.
        self._rec: rr.RecordingStream | None = rr.RecordingStream(application_id, recording_id=uuid.uuid4())
        rec = self._rec
        # Only our two timelines: wall-clock and tick timelines would make files differ run to run.
        rec.set_log_time_enabled(False)
        rec.set_log_tick_enabled(False)
        self._memory = rec.memory_recording()  # as `rec.save(path, default_blueprint=...)` would, in memory
        rec.send_blueprint(_default_blueprint(), make_active=False, make_default=True)
        rec.send_recording_name(recording_name or self.path.stem)

        self._bodies = [_name(model, mujoco.mjtObj.mjOBJ_BODY, b, "body") for b in range(model.nbody)]
        self._bodies[0] = "world"
        self._body_paths = [entity_path("world", name) for name in self._bodies]
        # Bodies welded to the world (and not mocap) never move: one static pose is enough.
        fixed = (model.body_weldid == 0) & (model.body_mocapid < 0)
        self._moving = np.flatnonzero(~fixed)
        self._fixed = np.flatnonzero(fixed)[1:]  # body 0 is the world frame itself
        self._q_paths: list[str] = []
        self._q_std_paths: list[str] = []
        self._observation_paths: list[str] | None = None
        self._frames = 0

        rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        self._log_geometry()
        if config_text is not None:
            rec.log("config", rr.TextDocument(config_text, media_type=rr.MediaType.TEXT), static=True)
        if self.action_labels is not None:
            self._declare_action_series(len(self.action_labels))

    @staticmethod
    def _labels(name: str, labels: Sequence[str] | None) -> tuple[str, ...] | None:
        if labels is None:
            return None
        if isinstance(labels, str):
            raise TypeError(f"{name} must be a sequence of strings, not one string {labels!r}")
        labels = tuple(str(label) for label in labels)
        if not labels or any(not label for label in labels) or len(set(labels)) != len(labels):
            raise ValueError(f"{name} must be distinct non-empty strings, got {labels}")
        return labels

    # -- static content ---------------------------------------------------------------------

    def _log_geometry(self) -> None:
        model, rec = self.model, self._require_open()
        for geom in range(model.ngeom):
            if model.geom_rgba[geom, 3] <= 0:  # invisible by design (e.g. collision-only sites)
                continue
            shape = _geom_archetype(model, geom)
            if shape is None:
                continue
            body = int(model.geom_bodyid[geom])
            path = entity_path("world", self._bodies[body], _name(model, mujoco.mjtObj.mjOBJ_GEOM, geom, "geom"))
            pose = rr.Transform3D(translation=model.geom_pos[geom], quaternion=rr.Quaternion(xyzw=_xyzw(model.geom_quat[geom])))  # fmt: skip
            rec.log(path, pose, shape, static=True)

    def _declare_action_series(self, n_actions: int) -> None:
        """Legend names of the per-action series, logged once (static)."""
        labels = self.action_labels or tuple(str(i) for i in range(n_actions))
        self.action_labels = labels
        self._q_paths = [entity_path("series", "q", label) for label in labels]
        self._q_std_paths = [entity_path("series", "q_std", label) for label in labels]
        rec = self._require_open()
        for label, q_path, std_path in zip(labels, self._q_paths, self._q_std_paths):
            rec.log(q_path, rr.SeriesLines(names=[f"Q {label}"]), static=True)
            rec.log(std_path, rr.SeriesLines(names=[f"std {label}"]), static=True)
        rec.log("series/action", rr.SeriesPoints(names=["action"], marker_sizes=[3.0]), static=True)

    def _require_open(self) -> rr.RecordingStream:
        if self._rec is None:
            raise RuntimeError(f"recording {self.path} is closed")
        return self._rec

    # -- per frame --------------------------------------------------------------------------

    def log_step(self, step: int, sim_time: float, data: mujoco.MjData, *, action: int | None = None,
                 cost: float | None = None, q_values: np.ndarray | None = None, q_std: np.ndarray | None = None,
                 observation: np.ndarray | None = None) -> None:  # fmt: skip
        """Log one frame: every moving body's pose in `data`, and the given series values.

        Args:
            step: Frame index on the ``step`` timeline (a non-negative integer).
            sim_time: Simulation time in seconds on the ``sim_time`` timeline.
            data: The MuJoCo data of `model` after kinematics (``xpos``/``xquat`` current, as after
                ``mj_step``, ``mj_forward`` or ``mj_kinematics``).
            action: The action index chosen at this frame.
            cost: The cost to plot at this frame.
            q_values: Q(s, a) of every action at this frame's state.
            q_std: Predictive standard deviation of every Q-value (GP learners).
            observation: The observation at this frame.

        Raises:
            RuntimeError: If the recorder is closed.
            TypeError, ValueError: On a bad step, time, data, action or a non-finite or wrongly
                sized array (nothing of the frame is logged then).
        """
        rec = self._require_open()
        check_integer(step, "step", 0)
        sim_time = _finite_scalar("sim_time", sim_time)
        if not isinstance(data, mujoco.MjData):
            raise TypeError(f"data must be a mujoco.MjData, got {type(data).__name__}")
        if data.xpos.shape[0] != self.model.nbody or data.qpos.shape[0] != self.model.nq:
            raise ValueError(f"data does not belong to the recorded model ({data.xpos.shape[0]} bodies, "
                             f"{data.qpos.shape[0]} qpos; the model has {self.model.nbody} and {self.model.nq})")  # fmt: skip
        # Validate everything before logging anything, so a bad call leaves no half frame.
        n_actions = len(self.action_labels) if self.action_labels is not None else None
        if q_values is not None:
            q_values = _finite_vector("q_values", q_values, n_actions, " (one per action)")
            n_actions = q_values.shape[0]
        if q_std is not None:
            q_std = _finite_vector("q_std", q_std, n_actions, " (one per action)")
            if np.any(q_std < 0):
                raise ValueError(f"q_std must be non-negative, got {q_std}")
            n_actions = q_std.shape[0]
        if action is not None:
            if isinstance(action, np.ndarray) and action.shape == ():
                action = action.item()
            if not is_integer(action):
                raise TypeError(f"action must be an integer index, got {action!r} ({type(action).__name__})")
            if action < 0 or (n_actions is not None and action >= n_actions):
                raise ValueError(f"action must be in 0..{(n_actions or 1) - 1}, got {action}")
        if cost is not None:
            cost = _finite_scalar("cost", cost)
        if observation is not None:
            n_obs = len(self.observation_labels) if self.observation_labels is not None else None
            observation = _finite_vector("observation", observation, n_obs, " (one per observation label)")
            if self.observation_labels is None:
                self.observation_labels = tuple(str(i) for i in range(observation.shape[0]))
            if self._observation_paths is None:
                self._observation_paths = [entity_path("series", "observation", f) for f in self.observation_labels]
        if self.action_labels is None and n_actions is not None:
            self._declare_action_series(n_actions)

        rec.set_time(STEP_TIMELINE, sequence=int(step))
        rec.set_time(SIM_TIME_TIMELINE, duration=sim_time)
        if self._frames == 0:
            for body in self._fixed:
                self._log_body(rec, data, int(body), static=True)
        for body in self._moving:
            self._log_body(rec, data, int(body), static=False)
        if action is not None:
            rec.log("series/action", rr.Scalars(float(action)))
        if cost is not None:
            rec.log("series/cost", rr.Scalars(cost))
        if q_values is not None:
            for q_path, value in zip(self._q_paths, q_values):
                rec.log(q_path, rr.Scalars(value))
        if q_std is not None:
            for std_path, value in zip(self._q_std_paths, q_std):
                rec.log(std_path, rr.Scalars(value))
        if observation is not None:
            for obs_path, value in zip(self._observation_paths, observation):
                rec.log(obs_path, rr.Scalars(value))
        self._frames += 1

    def _log_body(self, rec: rr.RecordingStream, data: mujoco.MjData, body: int, *, static: bool) -> None:
        pose = rr.Transform3D(translation=data.xpos[body], quaternion=rr.Quaternion(xyzw=_xyzw(data.xquat[body])))
        rec.log(self._body_paths[body], pose, static=static)

    def log_event(self, step: int, sim_time: float, text: str, *, level: str = "INFO") -> None:
        """Log a text event (e.g. "entered goal") at a frame on the ``events`` entity."""
        rec = self._require_open()
        rec.set_time(STEP_TIMELINE, sequence=int(step))
        rec.set_time(SIM_TIME_TIMELINE, duration=_finite_scalar("sim_time", sim_time))
        rec.log("events", rr.TextLog(str(text), level=level))

    @property
    def frames(self) -> int:
        """How many frames `log_step` has logged."""
        return self._frames

    def close(self) -> None:
        """Finish the recording (its footer included) and write it to `path`. Closing twice does nothing.

        Raises:
            OSError: The file could not be written (a full disk, a read-only folder); it may then
                be partly written, so write to a temporary name and move it into place after.
        """
        if self._rec is None:
            return
        rec, self._rec = self._rec, None
        rec.flush()
        data = self._memory.drain_as_bytes()  # the stream, its footer and manifest
        rec.disconnect()
        with open(self.path, "wb") as fh:
            fh.write(data)

    def __enter__(self) -> Self:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:  # fmt: skip
        self.close()


def _q_at(q_function: Callable[[np.ndarray], Any], obs: np.ndarray, n_actions: int) -> tuple[np.ndarray, np.ndarray | None]:
    """Q-values (and std) of one observation from a batch Q-function, with shape checks."""
    result = q_function(np.asarray(obs)[None])
    if not isinstance(result, tuple) or len(result) != 2:
        raise TypeError(f"q_function must return (q, std or None), got {type(result).__name__}")
    q, std = result
    q = np.asarray(q, dtype=np.float64)
    if q.shape != (1, n_actions):
        raise ValueError(f"q_function must return q of shape (1, {n_actions}) for one observation, got {q.shape}")
    if std is not None:
        std = np.asarray(std, dtype=np.float64)
        if std.shape != (1, n_actions):
            raise ValueError(f"q_function must return std of shape (1, {n_actions}) or None, got {std.shape}")
        std = std[0]
    return q[0], std


def record_rollout(env: Any, policy: Callable[[np.ndarray], Any], path: str | os.PathLike[str], *,
                   seed: int | None = None, initial_state: Any = None, max_steps: int | None = None,
                   q_function: Callable[[np.ndarray], Any] | None = None,
                   config: Mapping[str, Any] | None = None) -> dict[str, Any]:  # fmt: skip
    """Run one episode of a brl_mujoco environment and record it to `path`.

    Frame ``t`` holds state ``s_t``, its observation, ``Q(s_t, .)`` and the action ``policy``
    chose there; the step's cost is logged at frame ``t + 1`` (see the module docstring).

    Args:
        env: A `BrlEnv`, possibly wrapped: the wrapper is stepped, the physics read from
            ``env.unwrapped``.
        policy: ``policy(obs) -> action``.
        path: The ``.rrd`` file to write.
        seed: Seed of ``env.reset``.
        initial_state: A start state in the task's features (``reset`` option).
        max_steps: Stop after this many steps (default: at the episode's end).
        q_function: ``q_function(obs_batch) -> (q, std or None)`` with ``q`` of shape
            ``(m, n_actions)``; its values at every frame are logged.
        config: The learner config to store in the recording.

    Returns:
        ``{"steps", "frames", "total_cost", "entered" (None, "goal" or "failure"),
        "terminated", "truncated", "sim_time", "path"}``.

    Raises:
        TypeError: If `env` is not a brl_mujoco environment.
        ValueError: On a bad `max_steps`, or bad values from `policy` or `q_function`.
    """
    base = getattr(env, "unwrapped", env)
    if not (hasattr(base, "physics") and hasattr(base, "task_spec")):
        raise TypeError(f"env must be a brl_mujoco environment (BrlEnv, possibly wrapped), got {type(base).__name__}")
    if max_steps is not None:
        check_integer(max_steps, "max_steps", note="or None")
    spec = base.task_spec
    options = None if initial_state is None else {"initial_state": initial_state}
    obs, _ = env.reset(seed=seed, options=options)
    physics = base.physics
    model, data = physics.model.ptr, physics.data.ptr
    name = f"{spec.env_id(getattr(base, 'stochastic', False))} seed={seed}"
    steps, total_cost, entered = 0, 0.0, None
    terminated = truncated = False
    cost: float | None = None
    with RolloutRecorder(path, model, recording_name=name, action_labels=spec.action_labels,
                         observation_labels=spec.features, config=config) as recorder:  # fmt: skip
        while True:
            done = terminated or truncated or (max_steps is not None and steps >= max_steps)
            q = std = None
            if q_function is not None:
                q, std = _q_at(q_function, obs, spec.n_actions)
            action = None if done else policy(obs)
            recorder.log_step(steps, float(data.time), data, action=action, cost=cost, q_values=q, q_std=std,
                              observation=obs)  # fmt: skip
            if entered is not None:
                recorder.log_event(steps, float(data.time), f"entered {entered}", level="WARN" if entered == "failure" else "INFO")  # fmt: skip
            if done:
                break
            obs, _, terminated, truncated, info = env.step(action)
            cost = float(info["cost"])
            total_cost += cost
            entered = info.get("entered")
            steps += 1
        frames = recorder.frames
    return {"steps": steps, "frames": frames, "total_cost": total_cost, "entered": entered,
            "terminated": bool(terminated), "truncated": bool(truncated), "sim_time": float(data.time),
            "path": str(path)}  # fmt: skip


def _rerun_cli() -> list[str]:
    """The command that runs the Rerun CLI shipped in the rerun-sdk wheel."""
    spec = importlib.util.find_spec("rerun_cli")
    if spec is not None and spec.origin is not None:
        binary = Path(spec.origin).parent / ("rerun.exe" if sys.platform.startswith("win") else "rerun")
        if binary.is_file():
            return [str(binary)]
    found = shutil.which("rerun")
    if found:
        return [found]
    return [sys.executable, "-m", "rerun"]


def verify_recording(path: str | os.PathLike[str], *, timeout: float = 120.0) -> None:
    """Check a recording with ``rerun rrd verify`` (footer included).

    Raises:
        FileNotFoundError: If `path` does not exist.
        RecordingVerificationError: If the check fails; the message carries its output.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no recording at {path}")
    command = [*_rerun_cli(), "rrd", "verify", str(path)]
    try:
        done = subprocess.run(command, capture_output=True, text=True, timeout=timeout, check=False)
    except (OSError, subprocess.TimeoutExpired) as error:
        raise RecordingVerificationError(f"could not run {' '.join(command)}: {error}") from error
    if done.returncode != 0:
        raise RecordingVerificationError(f"`rerun rrd verify` rejected {path} (exit {done.returncode}):\n"
                                         f"{done.stdout}{done.stderr}".rstrip())  # fmt: skip


def summarize_recording(path: str | os.PathLike[str]) -> dict[str, dict[str, Any]]:
    """What a recording holds, per entity path (for tests and tools that do not import rerun).

    Returns:
        ``{entity_path: {"rows": temporal rows, "static_rows": static rows, "timelines":
        sorted timeline names, "components": sorted component columns}}``, entity paths as
        Rerun writes them (leading slash, escaped parts: see `entity_path`).
    """
    from rerun.chunk import RrdReader

    summary: dict[str, dict[str, Any]] = {}
    for chunk in RrdReader(Path(path)).stream():
        entry = summary.setdefault(chunk.entity_path, {"rows": 0, "static_rows": 0, "timelines": set(), "components": set()})
        entry["static_rows" if chunk.is_static else "rows"] += chunk.num_rows
        entry["timelines"].update(chunk.timeline_names)
        names = chunk.to_record_batch().schema.names
        entry["components"].update(n for n in names if ":" in n)
    for entry in summary.values():
        entry["timelines"] = sorted(entry["timelines"])
        entry["components"] = sorted(entry["components"])
    return summary


def read_component(path: str | os.PathLike[str], entity: str, component: str, *,
                   index: str = STEP_TIMELINE) -> tuple[np.ndarray, list[Any]]:  # fmt: skip
    """The values of one component column of one entity, ordered by an index timeline.

    Args:
        path: The recording.
        entity: Its entity path as `summarize_recording` reports it (e.g. ``/world/pole``).
        component: The column, e.g. ``"Transform3D:quaternion"`` or ``"Scalars:scalars"``.
        index: The timeline to order by (``step`` or ``sim_time``); static rows are skipped.

    Returns:
        The index values (int64: step, or nanoseconds for ``sim_time``) and the rows' values
        (each a list, as Rerun stores batches).
    """
    from rerun.chunk import RrdReader

    times: list[int] = []
    values: list[Any] = []
    for chunk in RrdReader(Path(path)).stream():
        if chunk.entity_path != entity or chunk.is_static:
            continue
        batch = chunk.to_record_batch()
        if component not in batch.schema.names:
            continue
        column = batch.column(component).to_pylist()
        index_column = batch.column(index).cast("int64").to_pylist()
        for t, v in zip(index_column, column):
            if v is not None:
                times.append(t)
                values.append(v)
    order = np.argsort(np.asarray(times, dtype=np.int64), kind="stable")
    return np.asarray(times, dtype=np.int64)[order], [values[i] for i in order]
