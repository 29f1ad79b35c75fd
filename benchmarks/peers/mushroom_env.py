"""CLS2's mountain car as a MushroomRL `Environment`, for MushroomRL's own evaluation loop.

The equations are CLS2's (as brl_mujoco/envs/domains/mountain_car.py states them), written here in numpy because the
peer side imports nothing of brl_mujoco: hill H(s) = s^2 + s (s < 0), s / sqrt(1 + 5 s^2)
(s >= 0); RK4 with 10 substeps per 0.05 s control period; actions F in {-4, +4}; X+ s >= 0.7,
X- s <= -1.2, both terminal. It exists to time MushroomRL's ``Core.evaluate`` on the same task
and policy as brl_mujoco's vectorised evaluator; brl_mujoco's MuJoCo car follows these equations
closely, not bit for bit, so its test costs may differ slightly.
"""

from __future__ import annotations

import numpy as np
from mushroom_rl.core import Environment, MDPInfo
from mushroom_rl.utils.spaces import Box, Discrete

G, MASS, DT, SUBSTEPS = 9.81, 1.0, 0.05, 10
FORCES = (-4.0, 4.0)
GOAL, FAILURE = 0.7, -1.2


def _derivatives(s: float, ds: float, force: float) -> tuple[float, float]:
    if s < 0:
        h1, h2 = 2.0 * s + 1.0, 2.0
    else:
        q = 1.0 + 5.0 * s * s
        h1, h2 = q**-1.5, -15.0 * s * q**-2.5
    e = 1.0 + h1 * h1
    sin_a, cos_a = h1 / np.sqrt(e), 1.0 / np.sqrt(e)
    v = ds / cos_a
    return ds, -v * v * h1 * h2 / (e * e) + force / MASS * cos_a - G * sin_a * cos_a


def rk4_step(s: float, ds: float, force: float) -> tuple[float, float]:
    """One control period: 10 RK4 substeps."""
    h = DT / SUBSTEPS
    for _ in range(SUBSTEPS):
        k1 = _derivatives(s, ds, force)
        k2 = _derivatives(s + h / 2 * k1[0], ds + h / 2 * k1[1], force)
        k3 = _derivatives(s + h / 2 * k2[0], ds + h / 2 * k2[1], force)
        k4 = _derivatives(s + h * k3[0], ds + h * k3[1], force)
        s += h / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
        ds += h / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
    return s, ds


class CLS2MountainCar(Environment):
    """Reward: -1 per step that does not enter X+, -1000 on entering X-, 0 on entering X+ (CLS2's test costs)."""

    def __init__(self, horizon: int = 300, gamma: float = 0.95):
        mdp_info = MDPInfo(Box(np.array([-1.2, -6.0]), np.array([1.0, 6.0])), Discrete(len(FORCES)), gamma, horizon)
        super().__init__(mdp_info)
        self._state = np.array([-0.5, 0.0])

    def reset(self, state: np.ndarray | None = None) -> np.ndarray:
        self._state = np.array([-0.5, 0.0]) if state is None else np.asarray(state, dtype=float).copy()
        return self._state

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, dict]:
        s, ds = rk4_step(float(self._state[0]), float(self._state[1]), FORCES[int(action[0])])
        self._state = np.array([s, ds])
        if s >= GOAL:
            return self._state, 0.0, True, {}
        if s <= FAILURE:
            return self._state, -1000.0, True, {}
        return self._state, -1.0, False, {}


def test_costs(dataset: list) -> tuple[np.ndarray, np.ndarray]:
    """Per-episode CLS2 test cost (steps outside X+, 1000 for a failure) and success, from a Core dataset."""
    costs, success, cost = [], [], 0.0
    for _, _, reward, next_state, _, last in dataset:
        cost += 1.0 if reward < 0 else 0.0
        if last:
            failed = next_state[0] <= FAILURE
            costs.append(1000.0 if failed else cost)
            success.append(bool(next_state[0] >= GOAL))
            cost = 0.0
    return np.array(costs), np.array(success)
