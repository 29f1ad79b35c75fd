"""CLS2 CartPole (Sutton and Barto dynamics): cart 1.0 kg, pole 0.1 kg of half-length 0.5 m.

theta = 0 upright, positive leaning towards +x; no friction; force on the cart.
"""

from __future__ import annotations

import numpy as np

from brl_mujoco.envs.domains.base import BrlPhysics, Feature, wrap_angle

MODEL = "cartpole.xml"
ACTION_DIM = 1
FEATURES = {
    "angle": Feature("rad", "pole angle, 0 upright, wrapped to [-pi, pi]", periodic=True),
    "angular_velocity": Feature("rad/s", "pole angular velocity"),
    "position": Feature("m", "cart position on the rail"),
    "velocity": Feature("m/s", "cart velocity"),
}


class Physics(BrlPhysics):
    """Cart-pole physics with named accessors."""

    def angle(self) -> float:
        return float(wrap_angle(self.named.data.qpos["hinge"][0]))

    def angular_velocity(self) -> float:
        return float(self.named.data.qvel["hinge"][0])

    def cart_position(self) -> float:
        return float(self.named.data.qpos["slider"][0])

    def cart_velocity(self) -> float:
        return float(self.named.data.qvel["slider"][0])


def features(qpos: np.ndarray, qvel: np.ndarray) -> np.ndarray:
    """(angle, angular_velocity, position, velocity); qpos = (slider, hinge)."""
    return np.stack([wrap_angle(qpos[..., 1]), qvel[..., 1], qpos[..., 0], qvel[..., 0]], axis=-1)


def state_from_features(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(qpos, qvel) for (angle, angular_velocity, position, velocity) rows."""
    return values[..., [2, 0]].copy(), values[..., [3, 1]].copy()
