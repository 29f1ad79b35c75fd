"""What every domain shares: the `Feature` record and `BrlPhysics`."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import mujoco
import numpy as np
from dm_control.mujoco import engine

_WARNING_NAMES = tuple(mujoco.mjtWarning.__members__)[: mujoco.mjtWarning.mjNWARNING.value]


@dataclass(frozen=True)
class Feature:
    """One observable state feature of a domain."""

    unit: str
    description: str
    periodic: bool = False  # an angle: wrapped to [-pi, pi] before sets are checked


def wrap_angle(angle: np.ndarray) -> np.ndarray:
    """Angles wrapped to [-pi, pi)."""
    return (np.asarray(angle) + np.pi) % (2 * np.pi) - np.pi


class BrlPhysics(engine.Physics):
    """dm_control `Physics` whose `step` reports MuJoCo warnings instead of raising.

    A diverging simulation must end the episode with a flag, not crash the collection loop
    nor (as MuJoCo does after a bad acceleration) silently reset the state: `step` records the
    warnings raised during the call in `last_warnings`, and the task ends the episode on them.
    Domains whose model needs work before each physics step set `SUBSTEP`.
    """

    SUBSTEP: Callable[[mujoco.MjModel, mujoco.MjData], None] | None = None

    def step(self, nstep: int = 1) -> None:
        model, data = self.model.ptr, self.data.ptr
        before = data.warning.number.copy()
        substep = type(self).SUBSTEP
        if substep is None:
            mujoco.mj_step(model, data, nstep)
        else:
            for _ in range(nstep):
                substep(model, data)
                mujoco.mj_step(model, data)
        after = data.warning.number
        if after.tobytes() == before.tobytes():  # the common case, without numpy's per-call cost
            self.last_warnings = ()
        else:
            self.last_warnings = tuple(n for n, b, a in zip(_WARNING_NAMES, before, after, strict=True) if a > b)

    last_warnings: tuple[str, ...] = ()
