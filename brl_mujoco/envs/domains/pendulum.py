"""CLS2 SimplePole: d2theta/dt2 = (-mu dtheta/dt + m g l sin(theta) + u) / (m l^2).

m = 1, l = 1, mu = 0.05 (joint damping), g = 9.81; theta = 0 upright, wrapped to [-pi, pi].
"""

from __future__ import annotations

import numpy as np

from brl_mujoco.envs.domains.base import BrlPhysics, Feature, wrap_angle

MODEL = "pendulum.xml"
ACTION_DIM = 1
FEATURES = {
    "angle": Feature("rad", "pole angle, 0 upright, wrapped to [-pi, pi]", periodic=True),
    "angular_velocity": Feature("rad/s", "pole angular velocity"),
}


class Physics(BrlPhysics):
    """Pendulum physics with named accessors."""

    def angle(self) -> float:
        return float(wrap_angle(self.named.data.qpos["hinge"][0]))

    def angular_velocity(self) -> float:
        return float(self.named.data.qvel["hinge"][0])


def features(qpos: np.ndarray, qvel: np.ndarray) -> np.ndarray:
    """(angle, angular_velocity), batched on leading axes."""
    return np.stack([wrap_angle(qpos[..., 0]), qvel[..., 0]], axis=-1)


def state_from_features(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(qpos, qvel) for (angle, angular_velocity) rows."""
    return values[..., :1].copy(), values[..., 1:2].copy()
