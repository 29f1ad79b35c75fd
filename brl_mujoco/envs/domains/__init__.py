"""The MuJoCo systems ("domains"), one module each, as in the dm_control suite.

Every domain module defines:

- ``MODEL``: the MJCF file name in `assets/`;
- ``FEATURES``: the state features it can observe, name -> `Feature` (unit, meaning);
- ``ACTION_DIM``: the length of an actuator-command vector (written to ``data.ctrl``);
- ``Physics``: a `BrlPhysics` subclass with named accessors;
- ``features(qpos, qvel)``: feature values from batched physics state, shape (..., n_features);
- ``state_from_features(values)``: (qpos, qvel) from batched feature values (all features).
- ``substep(model, data)`` (optional): work to do before every physics step, written to act
  on a model holding one system or several replicas of it (the vector environment's).
- ``CommandLayer`` (optional): a class, ``CommandLayer(n)`` for n systems, turning the task's
  command vectors into actuator controls once per control step, with state kept per system:
  ``layer.reset(rows)`` at episode starts, ``layer(commands (n, ACTION_DIM), qpos (n, nq),
  qvel (n, nv)) -> ctrl (n, nu)``. Without it the commands are the controls.
- ``REPLICA_SPACING`` (optional): metres between copies in the vector environment's models.
- ``DEFAULTS`` (optional): feature name -> value for the features a task omits (else 0).
"""

from __future__ import annotations

import importlib
from types import ModuleType

DOMAINS = ("mountain_car", "pendulum", "cartpole", "soccer")


def get_domain(name: str) -> ModuleType:
    """The domain module called `name`.

    Raises:
        KeyError: no such domain; the message lists the known ones.
    """
    if name not in DOMAINS:
        raise KeyError(f"unknown domain {name!r}; known domains: {list(DOMAINS)}")
    return importlib.import_module(f"{__name__}.{name}")
