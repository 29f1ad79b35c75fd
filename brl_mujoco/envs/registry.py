"""The task registry: shipped specs -> Gymnasium ids, `load` for dm_control, `list_tasks`.

Every spec in `tasks/` registers ``brl/<Name>-v<version>`` and, if it has a [stochastic]
table, ``brl/<Name>Stochastic-v<version>``, with string entry points so that registration
imports nothing heavy.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import re
from typing import Any

import gymnasium as gym

from brl_mujoco.envs.spec import TaskSpec, shipped_specs

__all__ = ["OVERRIDABLE", "TaskInfo", "env_id", "get_spec", "list_tasks", "load", "register_all"]

ENTRY_POINT = "brl_mujoco.envs.gym_adapter:BrlEnv"
VECTOR_ENTRY_POINT = "brl_mujoco.envs.vector:BrlVectorEnv"
_ID = re.compile(r"^(?:brl/)?(?P<name>[A-Za-z0-9]+?)(?P<stochastic>Stochastic)?(?:-v(?P<version>\d+))?$")

# Spec fields a caller may override, with the rule each value must follow.
OVERRIDABLE: dict[str, tuple[type, str]] = {
    "horizon": (int, "an integer >= 1"),
    "step_cost": (float, "a finite number"),
    "goal_cost": (float, "a finite number"),
    "failure_cost": (float, "a finite number"),
    "goal_terminal": (bool, "true or false"),
}


@dataclasses.dataclass(frozen=True)
class TaskInfo:
    """One registered id."""

    env_id: str
    name: str
    stochastic: bool
    spec: TaskSpec


@functools.cache
def _specs() -> dict[str, TaskSpec]:
    return {s.name: s for s in shipped_specs()}


def _parse(task: str) -> tuple[TaskSpec, bool]:
    m = _ID.match(task) if isinstance(task, str) else None
    specs = _specs()
    if m is None or m["name"] not in specs:
        raise ValueError(f"unknown task {task!r}; known: {sorted(t.env_id for t in list_tasks())}")
    spec = specs[m["name"]]
    if m["version"] is not None and int(m["version"]) != spec.version:
        raise ValueError(f"task {task!r}: version v{m['version']} does not exist; current is {spec.env_id()}")
    if m["stochastic"] and spec.noise is None:
        raise ValueError(f"task {task!r}: {spec.name} has no stochastic twin")
    return spec, bool(m["stochastic"])


def env_id(task: str) -> str:
    """The registered id of a task name or id (``"RobotReceivePassStochastic"`` -> ``"brl/RobotReceivePassStochastic-v1"``)."""
    spec, stochastic = _parse(task)
    return spec.env_id(stochastic)


def get_spec(task: str, **overrides: Any) -> TaskSpec:
    """The spec of a task name or id (``"MountainCar"``, ``"brl/MountainCar-v0"``), with overrides.

    Raises:
        ValueError: unknown task or override, or an override value that breaks its rule.
    """
    spec, _ = _parse(task)
    for key, value in overrides.items():
        if key not in OVERRIDABLE:
            raise ValueError(f"cannot override {key!r}; overridable: {sorted(OVERRIDABLE)}")
        kind, rule = OVERRIDABLE[key]
        ok = (
            (kind is bool and isinstance(value, bool))
            or (kind is int and isinstance(value, int) and not isinstance(value, bool) and value >= 1)
            or (kind is float and isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value))
        )  # fmt: skip
        if not ok:
            raise ValueError(f"override {key}={value!r}: must be {rule}")
    return dataclasses.replace(spec, **overrides) if overrides else spec


def load(task: str, *, seed: int | None = None, **overrides: Any):
    """The dm_control `control.Environment` of a task name or id (a ``...Stochastic`` id is noisy).

    Example:
        >>> env = brl_mujoco.load("brl/CartPoleBalance-v0", seed=0)
        >>> timestep = env.reset()
    """
    from brl_mujoco.envs.task import make_environment

    _, stochastic = _parse(task)
    return make_environment(get_spec(task, **overrides), stochastic=stochastic, seed=seed)


def list_tasks() -> list[TaskInfo]:
    """Every registered task id, deterministic ones first within each task."""
    out = []
    for spec in _specs().values():
        for stochastic in (False, True) if spec.noise is not None else (False,):
            out.append(TaskInfo(spec.env_id(stochastic), spec.name, stochastic, spec))
    return out


def register_all() -> None:
    """Register every shipped task with Gymnasium (idempotent)."""
    for info in list_tasks():
        if info.env_id in gym.registry:
            continue
        # max_episode_steps: Gymnasium's TimeLimit ends episodes at the task's horizon (gym.make's
        # max_episode_steps=N changes it); make_vec passes it to the native vector env.
        gym.register(
            id=info.env_id, entry_point=ENTRY_POINT, vector_entry_point=VECTOR_ENTRY_POINT,
            kwargs={"task": info.name, "stochastic": info.stochastic}, disable_env_checker=False,
            max_episode_steps=info.spec.horizon,
        )  # fmt: skip
