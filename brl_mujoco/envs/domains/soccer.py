"""CAMBADA-style soccer robot with a FIFA size-5 ball (assets/soccer_robot.xml).

Frames and conventions:

- The task target is fixed in the world: position at the origin, heading 0 (world +x). The
  robot is placed relative to it, so the features (everything in the robot frame) describe
  the whole state: ``heading_error = wrap(0 - heading)`` gives the heading and the target's
  position in the robot frame gives the robot's position.
- The robot frame: x forward (towards the grabber), y to the left, z up.
- The ball's velocity features are relative to the robot: ball velocity minus robot velocity
  (both linear, world frame) expressed in the robot frame. A ball held in the grabber has
  ball position about (0.35, 0) and relative velocity about (0, 0.35 omega).

`state_from_features` completes what the features leave out: the ball lies on the floor
rolling without slipping (spin = z x v / r), the grabber levers rest where their rollers just
touch the ball (or at their stop), rollers still. A task that does not observe the ball gets
the `DEFAULTS` ball, parked 20 m ahead of the robot where it never matters.

Commands: ``(vx, vy, omega)`` in the robot frame (m/s, m/s, rad/s), turned into wheel speeds
by `CommandLayer` once per 20 ms control cycle, as CAMBADA's low-level controller does. A task
chooses how the heading is set (`HEADINGS`, its spec's ``[actions] heading``): ``"commanded"``,
omega as given; or ``"face_ball"``, omega from the rotation PD on the ball's bearing, as
CAMBADA's behaviours pair a translation with a heading controller, the third component then
capping |omega|.
"""

from __future__ import annotations

import math

import numpy as np

from brl_mujoco.envs.domains.base import BrlPhysics, Feature, wrap_angle

__all__ = [
    "ACTION_DIM", "BALL_RADIUS", "CONTROL_PERIOD", "DEFAULTS", "FEATURES", "GRAB_X", "HEADINGS", "MODEL", "REPLICA_SPACING",
    "CommandLayer", "Physics", "features", "state_from_features", "wheel_speeds",
]  # fmt: skip

MODEL = "soccer_robot.xml"
ACTION_DIM = 3
REPLICA_SPACING = 100.0  # m; > field (18 m) plus a parked ball (20 m): replicas never meet

FEATURES = {
    "heading_error": Feature("rad", "target heading minus robot heading, wrapped", periodic=True),
    "omega": Feature("rad/s", "robot angular velocity"),
    "vx": Feature("m/s", "robot velocity along its forward axis"),
    "vy": Feature("m/s", "robot velocity along its left axis"),
    "target_x": Feature("m", "target position ahead of the robot centre (robot frame)"),
    "target_y": Feature("m", "target position left of the robot centre (robot frame)"),
    "ball_x": Feature("m", "ball centre ahead of the robot centre (robot frame); held: about 0.35"),
    "ball_y": Feature("m", "ball centre left of the robot centre (robot frame)"),
    "ball_vx": Feature("m/s", "ball velocity minus robot velocity, along the robot's forward axis"),
    "ball_vy": Feature("m/s", "ball velocity minus robot velocity, along the robot's left axis"),
}
# Values for the features a task omits (the framework's default is 0): no ball in play.
DEFAULTS = {"ball_x": 20.0}

# Geometry shared with the MJCF (keep in sync with assets/soccer_robot.xml).
BALL_RADIUS = 0.11
BALL_REST_HEIGHT = BALL_RADIUS - 5e-4  # its resting penetration into the floor: the contact is on from the start
ROBOT_RADIUS = 0.24
GRAB_X = ROBOT_RADIUS + BALL_RADIUS  # ball centre ahead of the robot centre when held
WHEEL_RADIUS = 0.05
WHEEL_DISTANCE = 0.2
WHEEL_AXES = np.deg2rad([30.0, 150.0, 270.0])  # axle directions; drive directions are +90 degrees
CONTROL_PERIOD = 0.02  # s, CAMBADA's control cycle (every task uses it)
# How a command's angular component sets the heading (a task spec's ``[actions] heading``).
HEADINGS = {
    "commanded": "omega is the command's angular component (rad/s)",
    "face_ball": "omega turns the robot to face the ball (rotation PD p 3, d 15 on its bearing), "
                 "|omega| capped at the command's angular component (rad/s, >= 0)",
}  # fmt: skip
FACE_BALL_P, FACE_BALL_D = 3.0, 15.0  # CAMBADA's CRotate gains (d per control cycle)

_LEVER_PIVOT = np.array([0.2, 0.0, 0.17])  # x, z in the robot frame (y is +-0.068)
_LEVER_ARM = np.array([0.0888, 0.0, 0.0406])  # pivot to roller centre at lever angle 0
_LEVER_Y = 0.068
_LEVER_MIN = np.deg2rad(-40.0)
_ROLLER_RADIUS = 0.03

# qpos / qvel layout (joint order of the MJCF)
_QX, _QY, _QYAW = 0, 1, 2
_Q_LEVER_L, _Q_ROLLER_L, _Q_LEVER_R, _Q_ROLLER_R = 3, 4, 5, 6
_QB = slice(7, 10)  # ball x, y, z
_QB_QUAT = slice(10, 14)
_VB = slice(7, 10)
_VB_ANG = slice(10, 13)
NQ, NV = 14, 13


def _rotate(c, s, x, y):  # arrays or floats
    """(x, y) rotated by the angle whose cosine and sine are (c, s)."""
    return c * x - s * y, s * x + c * y


def features(qpos: np.ndarray, qvel: np.ndarray) -> np.ndarray:
    """All domain features (in `FEATURES` order) from batched qpos (..., 14) and qvel (..., 13)."""
    if qpos.ndim == 1:
        return np.array(_features_one(qpos.tolist(), qvel.tolist()))
    theta = qpos[..., _QYAW]
    c, s = np.cos(theta), np.sin(theta)
    px, py = qpos[..., _QX], qpos[..., _QY]
    vxw, vyw = qvel[..., _QX], qvel[..., _QY]
    vx, vy = _rotate(c, -s, vxw, vyw)
    tx, ty = _rotate(c, -s, -px, -py)
    bx, by = _rotate(c, -s, qpos[..., 7] - px, qpos[..., 8] - py)
    bvx, bvy = _rotate(c, -s, qvel[..., 7] - vxw, qvel[..., 8] - vyw)
    return np.stack([wrap_angle(-theta), qvel[..., _QYAW], vx, vy, tx, ty, bx, by, bvx, bvy], axis=-1)


def _features_one(qpos: list[float], qvel: list[float]) -> list[float]:
    """`features` of one robot in Python floats: the same operations in the same order, so the
    same bits (tests/test_soccer.py), without numpy's per-call cost, which was most of a single
    environment's step."""
    theta = qpos[_QYAW]
    c, s = math.cos(theta), math.sin(theta)
    px, py = qpos[_QX], qpos[_QY]
    vxw, vyw = qvel[_QX], qvel[_QY]
    vx, vy = _rotate(c, -s, vxw, vyw)
    tx, ty = _rotate(c, -s, -px, -py)
    bx, by = _rotate(c, -s, qpos[7] - px, qpos[8] - py)
    bvx, bvy = _rotate(c, -s, qvel[7] - vxw, qvel[8] - vyw)
    return [(-theta + math.pi) % (2 * math.pi) - math.pi, qvel[_QYAW], vx, vy, tx, ty, bx, by, bvx, bvy]


def _lever_angles(ball_x: np.ndarray, ball_y: np.ndarray) -> np.ndarray:
    """Lever angles (..., 2) at which each roller just presses on a ball at (ball_x, ball_y) on the floor.

    0 (the stop) where the ball does not reach the roller there; otherwise the smallest lift
    that leaves 1 mm of overlap (roller centre 0.139 m from the ball centre), within the joint range.
    """
    out = []
    for side in (1.0, -1.0):
        dx = ball_x - _LEVER_PIVOT[0]
        dy = ball_y - side * _LEVER_Y
        dz = BALL_RADIUS - _LEVER_PIVOT[2]
        ax, az = _LEVER_ARM[0], _LEVER_ARM[2]
        # 1 mm of overlap: an exact touch would leave the contact to rounding (on in one model
        # and off in another), and a held ball presses into its rollers anyway.
        reach = BALL_RADIUS + _ROLLER_RADIUS - 1e-3
        # Roller centre at angle q: pivot + (ax cos q + az sin q, 0, -ax sin q + az cos q); the
        # lateral offset dy is fixed, so touching means a planar distance sqrt(reach^2 - dy^2).
        planar2 = reach**2 - dy**2
        k = (ax * ax + az * az + dx * dx + dz * dz - planar2) / 2
        m = np.hypot(dx * ax + dz * az, dx * az - dz * ax)
        phi = np.arctan2(dx * az - dz * ax, dx * ax + dz * az)
        ratio = np.divide(k, m, out=np.full_like(m, 2.0), where=m > 0)
        touching = (planar2 > 0) & (np.abs(ratio) <= 1)
        at_rest = (ax - dx) ** 2 + dy**2 + (az - dz) ** 2 < reach**2  # the rest position overlaps
        lift = phi - np.arccos(np.clip(ratio, -1.0, 1.0))  # the root below 0 (lifting the roller)
        lift = np.where(lift > 0, lift - 2 * np.pi, lift)
        q = np.where(touching & at_rest, np.clip(lift, _LEVER_MIN, 0.0), 0.0)
        out.append(q)
    return np.stack(out, axis=-1)


def state_from_features(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(qpos, qvel) for batched rows of every domain feature (see the module docstring)."""
    values = np.asarray(values, dtype=float)
    e, omega, vx, vy, tx, ty, bx, by, bvx, bvy = np.moveaxis(values, -1, 0)
    theta = -e
    c, s = np.cos(theta), np.sin(theta)
    px, py = _rotate(c, s, -tx, -ty)
    vxw, vyw = _rotate(c, s, vx, vy)
    bwx, bwy = _rotate(c, s, bx, by)
    bvwx, bvwy = _rotate(c, s, bvx, bvy)
    qpos = np.zeros(values.shape[:-1] + (NQ,))
    qvel = np.zeros(values.shape[:-1] + (NV,))
    qpos[..., _QX], qpos[..., _QY], qpos[..., _QYAW] = px, py, theta
    levers = _lever_angles(bx, by)
    qpos[..., _Q_LEVER_L], qpos[..., _Q_LEVER_R] = levers[..., 0], levers[..., 1]
    qpos[..., 7], qpos[..., 8], qpos[..., 9] = px + bwx, py + bwy, BALL_REST_HEIGHT
    qpos[..., 10] = 1.0  # identity quaternion: the spin below is then in world axes
    qvel[..., _QX], qvel[..., _QY], qvel[..., _QYAW] = vxw, vyw, omega
    ball_vx, ball_vy = vxw + bvwx, vyw + bvwy
    qvel[..., 7], qvel[..., 8] = ball_vx, ball_vy
    qvel[..., 10], qvel[..., 11] = -ball_vy / BALL_RADIUS, ball_vx / BALL_RADIUS  # rolling: z x v / r
    return qpos, qvel


_DRIVE_X, _DRIVE_Y = -np.sin(WHEEL_AXES), np.cos(WHEEL_AXES)  # each wheel's drive direction, robot frame
_DRIVES = tuple(zip(_DRIVE_X.tolist(), _DRIVE_Y.tolist()))  # the same as floats


def wheel_speeds(vx: np.ndarray, vy: np.ndarray, omega: np.ndarray) -> np.ndarray:
    """Three-wheel inverse kinematics: wheel speeds (..., 3) in rad/s for a robot-frame velocity."""
    vx, vy, omega = (np.asarray(v, dtype=float)[..., None] for v in (vx, vy, omega))
    return (_DRIVE_X * vx + _DRIVE_Y * vy + WHEEL_DISTANCE * omega) / WHEEL_RADIUS


class CommandLayer:
    """CAMBADA-style velocity-command layer, run once per 20 ms control cycle for n robots.

    Each cycle: the robot-frame command (vx, vy, omega) is turned into the world frame with
    the current heading and clipped to the speed limits; the world-frame velocity command is
    rate-limited towards it (|change| <= `acceleration` x period, a vector limit, and omega
    by `angular_acceleration`); it is rotated back into the robot frame with the heading
    predicted half a cycle ahead (heading + omega period / 2), which keeps the path straight
    while spinning; three-wheel inverse kinematics gives the wheel speeds (ctrl). Rate
    limiting in the world frame (not the robot frame) keeps a spinning robot's path true.

    With ``heading="face_ball"`` the angular command is first replaced by the rotation PD on
    the ball's bearing b (robot frame), ``clip(p b - d omega period, -cap, cap)`` with the
    command's angular component as the cap, so the robot keeps the ball in front while the
    translation is commanded.

    The memory (the last world-frame command) is per robot; `reset(rows)` makes those robots
    start from their measured velocity on the next call.

    Args:
        n: number of robots.
        acceleration: linear acceleration limit in m/s^2; 1.4 is CAMBADA's soft limit (the
            hard limit is 4.0).
        angular_acceleration: rad/s^2; 7.0 is the same wheel-surface acceleration (1.4 / 0.2 m).
        max_speed: m/s; 2.0 is CAMBADA's in-play limit (5.0 is the motors').
        max_omega: rad/s; 9.4 is about 90 rpm.
        period: the control cycle in s.
        heading: a key of `HEADINGS`.
    """

    def __init__(self, n: int, acceleration: float = 1.4, angular_acceleration: float = 7.0,
                 max_speed: float = 2.0, max_omega: float = 9.4, period: float = CONTROL_PERIOD,
                 heading: str = "commanded"):  # fmt: skip
        if heading not in HEADINGS:
            raise ValueError(f"unknown heading {heading!r}; allowed: {sorted(HEADINGS)}")
        for name, value in (("acceleration", acceleration), ("angular_acceleration", angular_acceleration),
                            ("max_speed", max_speed), ("max_omega", max_omega), ("period", period)):  # fmt: skip
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a finite positive number, got {value!r}")
        self.n = n
        self.acceleration, self.angular_acceleration = acceleration, angular_acceleration
        self.max_speed, self.max_omega, self.period = max_speed, max_omega, period
        self.face_ball = heading == "face_ball"
        self.velocity = np.zeros((n, 3))  # last world-frame command (vx, vy, omega)
        self._fresh = np.ones(n, dtype=bool)

    def reset(self, rows: np.ndarray) -> None:
        """Forget the command memory of `rows` (they restart from their measured velocity)."""
        self._fresh[rows] = True

    def __call__(self, commands: np.ndarray, qpos: np.ndarray, qvel: np.ndarray) -> np.ndarray:
        """Wheel-speed controls (n, 5) (the two roller drives ignore theirs) for (n, 3) commands."""
        if self.n == 1:
            return self._call_one(commands[0].tolist(), qpos[0].tolist(), qvel[0].tolist())
        theta = qpos[:, _QYAW]
        if self._fresh.any():
            self.velocity[self._fresh] = qvel[self._fresh][:, [_QX, _QY, _QYAW]]
            self._fresh[:] = False
        c, s = np.cos(theta), np.sin(theta)
        w = commands[:, 2]
        if self.face_ball:
            bx, by = _rotate(c, -s, qpos[:, 7] - qpos[:, _QX], qpos[:, 8] - qpos[:, _QY])
            cap = np.maximum(w, 0.0)  # a stochastic twin's command noise may push a 0 cap below 0
            pd = FACE_BALL_P * np.arctan2(by, bx) - FACE_BALL_D * qvel[:, _QYAW] * self.period
            w = np.clip(pd, -cap, cap)
        wx, wy = _rotate(c, s, commands[:, 0], commands[:, 1])
        speed = np.hypot(wx, wy)
        scale = np.minimum(1.0, self.max_speed / np.maximum(speed, 1e-12))
        wx, wy = wx * scale, wy * scale
        w = np.clip(w, -self.max_omega, self.max_omega)
        dx, dy = wx - self.velocity[:, 0], wy - self.velocity[:, 1]
        dv = np.hypot(dx, dy)
        step = self.acceleration * self.period
        k = np.minimum(1.0, step / np.maximum(dv, 1e-12))
        self.velocity[:, 0] += k * dx
        self.velocity[:, 1] += k * dy
        dw = self.angular_acceleration * self.period
        self.velocity[:, 2] += np.clip(w - self.velocity[:, 2], -dw, dw)
        ahead = theta + self.velocity[:, 2] * self.period / 2
        ca, sa = np.cos(ahead), np.sin(ahead)
        bx, by = _rotate(ca, -sa, self.velocity[:, 0], self.velocity[:, 1])
        ctrl = np.zeros((len(commands), 5))
        ctrl[:, :3] = wheel_speeds(bx, by, self.velocity[:, 2])
        return ctrl

    def _call_one(self, command: list[float], qpos: list[float], qvel: list[float]) -> np.ndarray:
        """`__call__` for one robot in Python floats: the same operations in the same order, so
        the same bits for finite inputs (tests/test_soccer.py). numpy's per-call cost on arrays
        of one row was most of a single environment's step; ``np.arctan2`` and ``np.hypot``
        stay, because `math`'s differ from them in the last bit."""
        if self._fresh[0]:
            self.velocity[0] = [qvel[_QX], qvel[_QY], qvel[_QYAW]]
            self._fresh[0] = False
        v0, v1, v2 = self.velocity[0].tolist()
        theta = qpos[_QYAW]
        c, s = math.cos(theta), math.sin(theta)
        w = command[2]
        if self.face_ball:
            bx, by = _rotate(c, -s, qpos[7] - qpos[_QX], qpos[8] - qpos[_QY])
            cap = max(w, 0.0)
            pd = FACE_BALL_P * float(np.arctan2(by, bx)) - FACE_BALL_D * qvel[_QYAW] * self.period
            w = min(max(pd, -cap), cap)
        wx, wy = _rotate(c, s, command[0], command[1])
        scale = min(1.0, self.max_speed / max(float(np.hypot(wx, wy)), 1e-12))
        wx, wy = wx * scale, wy * scale
        w = min(max(w, -self.max_omega), self.max_omega)
        dx, dy = wx - v0, wy - v1
        k = min(1.0, self.acceleration * self.period / max(float(np.hypot(dx, dy)), 1e-12))
        v0 += k * dx
        v1 += k * dy
        dw = self.angular_acceleration * self.period
        v2 += min(max(w - v2, -dw), dw)
        self.velocity[0] = [v0, v1, v2]
        ahead = theta + v2 * self.period / 2
        ca, sa = math.cos(ahead), math.sin(ahead)
        bx, by = _rotate(ca, -sa, v0, v1)
        omega = WHEEL_DISTANCE * v2
        return np.array([[(ux * bx + uy * by + omega) / WHEEL_RADIUS for ux, uy in _DRIVES] + [0.0, 0.0]])


class Physics(BrlPhysics):
    """Soccer-robot physics with named accessors (world frame unless said otherwise)."""

    def robot_position(self) -> np.ndarray:
        """Robot centre (x, y) in m."""
        q = self.named.data.qpos
        return np.array([q["robot_x"][0], q["robot_y"][0]])

    def heading(self) -> float:
        """Robot heading in rad (0 = world +x), unwrapped."""
        return float(self.named.data.qpos["robot_yaw"][0])

    def robot_velocity(self) -> np.ndarray:
        """Robot velocity (vx, vy) in m/s in the robot frame."""
        v = self.named.data.qvel
        th = self.heading()
        c, s = np.cos(th), np.sin(th)
        vx, vy = v["robot_x"][0], v["robot_y"][0]
        return np.array([c * vx + s * vy, -s * vx + c * vy])

    def omega(self) -> float:
        """Robot angular velocity in rad/s."""
        return float(self.named.data.qvel["robot_yaw"][0])

    def ball_position(self) -> np.ndarray:
        """Ball centre (x, y, z) in m."""
        q = self.named.data.qpos
        return np.array([q["ball_x"][0], q["ball_y"][0], q["ball_z"][0]])

    def ball_velocity(self) -> np.ndarray:
        """Ball linear velocity (x, y, z) in m/s."""
        v = self.named.data.qvel
        return np.array([v["ball_x"][0], v["ball_y"][0], v["ball_z"][0]])

    def features(self) -> np.ndarray:
        """Every domain feature, in `FEATURES` order."""
        return features(self.data.qpos, self.data.qvel)
