"""Hand-coded controllers for the soccer-robot tasks (the thesis's reference controllers).

Each controller maps a batch of observations (features in the task's order) to a batch of
discrete action indices of that task's action set: it computes a continuous CAMBADA-style
velocity command (vx, vy, omega in the robot frame) and picks the nearest action, with each
command component scaled by the spread of that component over the action set (so that
1 rad/s and 1 m/s weigh alike only where the set spans them alike).

`evaluate_controller` runs one on a task's fixed evaluation start states with the learners'
`brl_mujoco.evaluate.Evaluator`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from brl_mujoco.envs.domains.soccer import GRAB_X
from brl_mujoco.envs.registry import env_id as registered_id
from brl_mujoco.envs.registry import get_spec
from brl_mujoco.envs.spec import TaskSpec
from brl_mujoco.evaluate import Evaluator

__all__ = [
    "CONTROLLERS", "DribbleController", "Evaluation", "InterceptController", "RotateController",
    "controller_for", "evaluate_controller",
]  # fmt: skip


class _Controller:
    """Shared part: feature lookup and the nearest-action mapping."""

    def __init__(self, spec: TaskSpec, needs: tuple[str, ...]):
        missing = [f for f in needs if f not in spec.features]
        if missing:
            raise ValueError(f"{type(self).__name__} needs features {missing}, which task {spec.name} does not observe")
        self.spec = spec
        self._index = {f: spec.features.index(f) for f in needs}
        spread = spec.actions.max(axis=0) - spec.actions.min(axis=0)
        self._scale = np.where(spread > 0, 1.0 / np.where(spread > 0, spread, 1.0), 0.0)

    def _get(self, obs: np.ndarray, name: str) -> np.ndarray:
        return obs[:, self._index[name]].astype(float)

    def nearest_action(self, commands: np.ndarray) -> np.ndarray:
        """Index of the action nearest to each (N, 3) command (scaled distance)."""
        diff = (commands[:, None, :] - self.spec.actions[None]) * self._scale
        return np.argmin(np.einsum("nak,nak->na", diff, diff), axis=1)

    def command(self, obs: np.ndarray) -> np.ndarray:
        """Continuous (N, 3) robot-frame commands (vx m/s, vy m/s, omega rad/s)."""
        raise NotImplementedError

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """Discrete action indices (N,) for an (N, n_features) observation batch."""
        obs = np.atleast_2d(np.asarray(obs))
        return self.nearest_action(self.command(obs))


class RotateController(_Controller):
    """CAMBADA's `CRotate`: PD on the heading error, p = 3.0, d = 15.

    omega = p e + d (e_t - e_{t-1}) with e in rad and the difference taken per 20 ms control
    cycle (so d = 15 is 0.3 s in continuous terms); the difference is estimated from the
    observed angular velocity, e_t - e_{t-1} = -omega period, which keeps the controller
    stateless. Units: omega in rad/s.
    """

    def __init__(self, spec: TaskSpec, p: float = 3.0, d: float = 15.0):
        super().__init__(spec, ("heading_error", "omega"))
        self.p, self.d = p, d

    def command(self, obs: np.ndarray) -> np.ndarray:
        e, w = self._get(obs, "heading_error"), self._get(obs, "omega")
        out = np.zeros((len(obs), 3))
        out[:, 2] = self.p * e - self.d * w * self.spec.control_period
        return out


class DribbleController(_Controller):
    """Turn towards the target and drive there, limiting accelerations so the ball stays.

    Heading: the rotation PD above on the bearing of the target, capped at `max_omega` and,
    while moving, at `lateral_acceleration` / speed (the ball at 0.35 m needs a sideways
    push to follow a curve). Speed: up to `max_speed` when the target is ahead (scaled by
    cos^2 of the bearing), and no faster than sqrt(2 a d) at distance d from the stop
    point, so braking at `braking` (below the 1.4 m/s^2 of the command layer) arrives slowly.
    """

    def __init__(self, spec: TaskSpec, max_speed: float = 1.5, braking: float = 0.8, max_omega: float = 2.0,
                 lateral_acceleration: float = 1.0, p: float = 3.0, d: float = 15.0):  # fmt: skip
        super().__init__(spec, ("target_x", "target_y", "vx", "omega"))
        self.max_speed, self.braking, self.max_omega = max_speed, braking, max_omega
        self.lateral_acceleration, self.p, self.d = lateral_acceleration, p, d

    def command(self, obs: np.ndarray) -> np.ndarray:
        tx, ty = self._get(obs, "target_x"), self._get(obs, "target_y")
        vx, w = self._get(obs, "vx"), self._get(obs, "omega")
        bearing = np.arctan2(ty, tx)
        distance = np.hypot(tx, ty)
        cap = np.minimum(self.max_omega, self.lateral_acceleration / np.maximum(np.abs(vx), 0.3))
        omega = np.clip(self.p * bearing - self.d * w * self.spec.control_period, -cap, cap)
        speed = np.sqrt(2 * self.braking * np.maximum(distance - 0.1, 0.0))
        speed = np.minimum(self.max_speed, speed) * np.clip(np.cos(bearing), 0.0, 1.0) ** 2
        out = np.zeros((len(obs), 3))
        out[:, 0], out[:, 2] = speed, omega
        return out


class InterceptController(_Controller):
    """Move onto the ball's predicted path, face the ball, and meet it gently.

    The ball's path is predicted as a straight line from its observed position with its
    world velocity (relative velocity plus the robot's). Lateral: drive to where the path
    crosses the line ``x = GRAB_X`` ahead of the robot (or to the ball itself when it is
    slow or moving away). Heading: the rotation PD on the ball's bearing. Forward: a closing
    speed proportional to the distance (so a fast ball is met by backing off, a slow one by
    driving up to it), arriving at about `contact_speed`. Where the task's heading faces the
    ball itself (``heading = "face_ball"``, ReceivePass v1), the nearest action ignores this
    omega: every action's angular component is the same cap.
    """

    def __init__(self, spec: TaskSpec, lateral_gain: float = 3.0, closing_gain: float = 1.0,
                 contact_speed: float = 0.2, p: float = 3.0, d: float = 15.0):  # fmt: skip
        super().__init__(spec, ("ball_x", "ball_y", "ball_vx", "ball_vy", "vx", "vy", "omega"))
        self.lateral_gain, self.closing_gain, self.contact_speed = lateral_gain, closing_gain, contact_speed
        self.p, self.d = p, d

    def command(self, obs: np.ndarray) -> np.ndarray:
        bx, by = self._get(obs, "ball_x"), self._get(obs, "ball_y")
        vx, vy, w = self._get(obs, "vx"), self._get(obs, "vy"), self._get(obs, "omega")
        ux, uy = self._get(obs, "ball_vx") + vx, self._get(obs, "ball_vy") + vy  # ball world velocity, robot frame
        coming = ux < -0.3
        t_cross = np.where(coming, np.maximum(bx - GRAB_X, 0.0) / np.maximum(-ux, 0.3), 0.0)
        y_cross = np.where(coming, by + uy * t_cross, by)
        lateral = np.clip(self.lateral_gain * y_cross, -1.5, 1.5)
        bearing = np.arctan2(by, bx)
        omega = np.clip(self.p * bearing - self.d * w * self.spec.control_period, -1.0, 1.0)
        closing = self.contact_speed + self.closing_gain * np.maximum(bx - GRAB_X, 0.0)
        forward = np.clip(ux + closing, -0.8, 0.8)  # robot speed giving that closing speed
        out = np.zeros((len(obs), 3))
        out[:, 0], out[:, 1], out[:, 2] = forward, lateral, omega
        return out


CONTROLLERS = {"RobotRotate": RotateController, "RobotDribble": DribbleController,
               "RobotReceivePass": InterceptController}  # fmt: skip


def controller_for(task: str) -> _Controller:
    """The hand-coded controller of a task name or id (``"brl/RobotDribble-v0"``)."""
    spec = get_spec(task)
    if spec.name not in CONTROLLERS:
        raise ValueError(f"no hand-coded controller for {spec.name}; available: {sorted(CONTROLLERS)}")
    return CONTROLLERS[spec.name](spec)


@dataclass(frozen=True)
class Evaluation:
    """Outcome of a controller on a task's evaluation start states."""

    task: str
    n_starts: int
    success_rate: float  # reached X+
    failure_rate: float  # left the working set
    mean_steps_to_goal: float  # over the successful starts (nan if none)
    mean_time_to_goal: float  # seconds, same
    test_cost: float  # mean CLS2 test cost: step_cost a step, failure_cost on failure

    def as_dict(self) -> dict:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


def evaluate_controller(task: str, controller=None, *, seed: int = 0, action_repeat: int = 1,
                        start_states: np.ndarray | None = None) -> Evaluation:  # fmt: skip
    """Run `controller` (default: the task's hand-coded one) on the fixed evaluation starts.

    The learners' protocol: `brl_mujoco.evaluate.Evaluator` (one vector environment, every
    start until it terminates or the evaluation horizon ends, CLS2 test costs), with the
    controller's decision period `action_repeat` (a learned policy's `ExperimentConfig.action_repeat`).
    `start_states` (n, n_features) replaces the task's evaluation starts (a held-out set).
    """
    spec = get_spec(task)
    env_id = registered_id(task)
    evaluator = Evaluator(env_id, start_states=start_states, seed=seed, action_repeat=action_repeat)
    try:
        result = evaluator(controller or controller_for(task))
    finally:
        evaluator.close()
    success = result.success
    mean_steps = float(result.steps[success].mean()) if success.any() else float("nan")
    return Evaluation(
        task=env_id, n_starts=len(success), success_rate=result.success_rate, failure_rate=result.failure_rate,
        mean_steps_to_goal=mean_steps, mean_time_to_goal=mean_steps * spec.control_period,
        test_cost=result.mean_test_cost,
    )  # fmt: skip
