"""The generic CLS2-style cost task, a dm_control `base.Task` built from a `TaskSpec`.

One transition (s, a, s') costs, by where s' lies (CLS2's convention, checked in this order):
``failure`` if s' left the working set (X-, terminal), ``goal`` if s' is in the goal set X+
(terminal where the spec says so), ``step`` otherwise. dm_control reports rewards, so the
task's reward is ``-cost``; the Gymnasium adapter gives both.

The sets, costs, observation and noise are computed here once per step from batched arrays
(`Outcome.of`), so the single environment and the vector environment share one definition.
"""

from __future__ import annotations

import collections
import math
from dataclasses import dataclass
from types import ModuleType
from typing import Any

import numpy as np
from dm_control import mujoco as dm_mujoco
from dm_control.rl import control
from dm_control.suite import base

from brl_mujoco.envs.domains import get_domain
from brl_mujoco.envs.domains.base import wrap_angle
from brl_mujoco.envs.spec import TaskSpec
from brl_mujoco.paths import asset_path

__all__ = ["ActionTypeError", "CostTask", "Outcome", "TaskFeatures", "check_action", "make_environment"]

NONE, GOAL, FAILURE = 0, 1, 2  # which set a transition entered
ENTERED = (None, "goal", "failure")


class ActionTypeError(TypeError, ValueError):
    """An action that is not one integer: a `TypeError` and, as dm_env's spec checks raise, a `ValueError`."""


def check_action(action: Any, spec: TaskSpec) -> int:
    """`action` as a Python int index into `spec`'s actions, or an error naming it and what is allowed.

    Accepted: a Python or numpy integer, or a 0-d integer array, in ``0..n_actions - 1``.

    Raises:
        ActionTypeError: not an integer (a float, NaN, a string, a bool, an array of another shape).
        ValueError: an integer outside ``0..n_actions - 1``.
    """
    if type(action) is int and 0 <= action < spec.n_actions:  # the common case, checked first
        return action
    if isinstance(action, np.ndarray) and action.shape == ():
        action = action.item()
    n = spec.n_actions
    allowed = (f"an integer in 0..{n - 1} (action spec DiscreteArray(shape=(), num_values={n}): "
               + ", ".join(f"{i} {label!r}" for i, label in enumerate(spec.action_labels)) + ")")  # fmt: skip
    if isinstance(action, bool) or not isinstance(action, int | np.integer):
        shape = f" of shape {np.shape(action)}" if isinstance(action, np.ndarray | list | tuple) else ""
        raise ActionTypeError(f"action must be {allowed}, got {action!r} ({type(action).__name__}{shape})")
    if not 0 <= action < n:
        raise ValueError(f"action must be {allowed}, got {action}")
    return int(action)


class TaskFeatures:
    """Maps between a domain's physics state and a task's state features, batched."""

    def __init__(self, spec: TaskSpec, domain: ModuleType):
        names = list(domain.FEATURES)
        self.spec, self.domain = spec, domain
        self.index = np.array([names.index(f) for f in spec.features])
        self.periodic = np.array([domain.FEATURES[f].periodic for f in spec.features])
        self.any_periodic = bool(self.periodic.any())
        self.n_domain = len(names)
        self.all_in_order = self.index.tolist() == list(range(self.n_domain))
        # Values of the features a task omits: 0 unless the domain says otherwise (DEFAULTS).
        defaults = getattr(domain, "DEFAULTS", {})
        self.defaults = np.array([float(defaults.get(f, 0.0)) for f in names])

    def from_physics(self, qpos: np.ndarray, qvel: np.ndarray) -> np.ndarray:
        """Task features (float64, periodic ones wrapped) from batched qpos, qvel."""
        values = self.domain.features(qpos, qvel)
        return values if self.all_in_order else values[..., self.index]

    def to_physics(self, states: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(qpos, qvel) for batched task states; domain features the task omits take the defaults."""
        full = np.broadcast_to(self.defaults, states.shape[:-1] + (self.n_domain,)).copy()
        full[..., self.index] = states
        return self.domain.state_from_features(full)

    def wrap(self, states: np.ndarray) -> np.ndarray:
        """`states` with the periodic features wrapped to [-pi, pi)."""
        return np.where(self.periodic, wrap_angle(states), states) if self.any_periodic else states


@dataclass(frozen=True)
class Outcome:
    """The sets entered and costs of a batch of transitions ending in `states`.

    For one state (a 1-D `states`) the fields are Python scalars, computed without numpy:
    a single environment's step would otherwise spend more in numpy's per-call overhead
    than in its physics. Both paths follow the same rules (tests/test_envs.py checks it).
    """

    entered: np.ndarray | int  # NONE / GOAL / FAILURE per transition
    cost: np.ndarray | float
    terminal: np.ndarray | bool

    @classmethod
    def of(cls, spec: TaskSpec, states: np.ndarray, diverged: np.ndarray | bool = False) -> Outcome:
        if states.ndim == 1 and np.ndim(diverged) == 0:
            values = states.tolist()
            if diverged or not spec.working.contains_one(values):
                return cls(FAILURE, spec.failure_cost, True)
            if spec.goal.contains_one(values):
                return cls(GOAL, spec.goal_cost, spec.goal_terminal)
            return cls(NONE, spec.step_cost, False)
        failure = ~spec.working.contains(states) | diverged
        goal = ~failure & spec.goal.contains(states)
        entered = np.where(failure, FAILURE, np.where(goal, GOAL, NONE))
        cost = np.where(failure, spec.failure_cost, np.where(goal, spec.goal_cost, spec.step_cost))
        terminal = failure | (goal & spec.goal_terminal)
        return cls(entered, cost, terminal)


class CostTask(base.Task):
    """A CLS2-style task: discrete actions, goal/failure/working boxes, step and terminal costs.

    The task draws randomness (start states, noise) from `rng`, a `numpy.random.Generator`
    that the Gymnasium adapter replaces on `reset(seed=...)`. `initial_state`, when set,
    is used by the next episode instead of a draw from the start distribution (once).
    """

    def __init__(self, spec: TaskSpec, stochastic: bool = False, random: int | None = None):
        if stochastic and spec.noise is None:
            raise ValueError(f"task {spec.name!r} ({spec.path}) defines no [stochastic] noise")
        super().__init__(random=random)
        self.spec = spec
        self.stochastic = stochastic
        # Which noises a step draws (checked once here: numpy's per-call cost adds up in a single env's step).
        self.noisy_state = stochastic and bool(spec.noise.state_noise.any())
        self.noisy_observation = stochastic and bool(spec.noise.observation_noise.any())
        domain = get_domain(spec.domain)
        self.features = TaskFeatures(spec, domain)
        # Domains whose actuators are not driven by the commands directly (the soccer robot's
        # velocity-command layer) provide a stateful CommandLayer, run once per control step.
        layer = getattr(domain, "CommandLayer", None)
        self.command_layer = layer(1, heading=spec.heading) if layer is not None else None
        self.rng = np.random.default_rng(random)
        self.initial_state: np.ndarray | None = None
        self.n_sub_steps = 1  # physics steps per control step, set by make_environment
        self.state = np.zeros(spec.n_features)
        self.outcome = Outcome.of(spec, self.state)
        self.diverged = False
        self.physics_warnings: tuple[str, ...] = ()

    def initialize_episode(self, physics: dm_mujoco.Physics) -> None:
        if self.initial_state is not None:
            state, self.initial_state = self.initial_state, None
        else:
            state = self.rng.uniform(self.spec.start.low, self.spec.start.high)
        self._set_state(physics, state)
        if self.command_layer is not None:
            self.command_layer.reset(np.array([0]))
        self.diverged = False
        self.physics_warnings = ()

    def _set_state(self, physics: dm_mujoco.Physics, state: np.ndarray) -> None:
        self._write_state(physics, np.asarray(state, dtype=float))
        physics.forward()
        self.state = self.features.from_physics(physics.data.qpos, physics.data.qvel)
        self.outcome = Outcome.of(self.spec, self.state)

    def before_step(self, action: Any, physics: dm_mujoco.Physics) -> None:
        """Apply discrete `action`, an index into the spec's action set (checked: `check_action`)."""
        self.apply_action(check_action(action, self.spec), physics)

    def apply_action(self, action: int, physics: dm_mujoco.Physics) -> None:
        """`before_step` for an index already checked (the Gymnasium adapter checks it itself)."""
        command = self.spec.actions[action]
        if self.stochastic:
            half = self.spec.noise.action_noise
            command = command + self.rng.uniform(-half, half)
        if self.command_layer is not None:
            data = physics.data
            command = self.command_layer(command[None], data.qpos[None], data.qvel[None])[0]
        physics.data.ctrl[:] = command

    def after_step(self, physics: dm_mujoco.Physics) -> None:
        data = physics.data
        self.physics_warnings = physics.last_warnings
        previous = self.state
        state = self.features.from_physics(data.qpos, data.qvel)
        if self.noisy_state:
            state = self.features.wrap(state + self.rng.normal(0.0, self.spec.noise.state_noise))
            self._write_state(physics, state)
        self.diverged = bool(self.physics_warnings) or not all(map(math.isfinite, state.tolist()))
        # A diverged step keeps the last sound state: MuJoCo resets or NaNs the data.
        self.state = previous if self.diverged else state
        self.outcome = Outcome.of(self.spec, state if not self.diverged else previous, self.diverged)

    def _write_state(self, physics: dm_mujoco.Physics, state: np.ndarray) -> None:
        qpos, qvel = self.features.to_physics(state)
        physics.data.qpos[:] = qpos
        physics.data.qvel[:] = qvel

    def get_observation(self, physics: dm_mujoco.Physics) -> collections.OrderedDict:
        state = self.state.copy()
        if self.noisy_observation:
            state = self.features.wrap(state + self.rng.normal(0.0, self.spec.noise.observation_noise))
        return collections.OrderedDict(state=state)

    def get_reward(self, physics: dm_mujoco.Physics) -> float:
        return -float(self.outcome.cost)

    def get_termination(self, physics: dm_mujoco.Physics) -> float | None:
        return 0.0 if self.outcome.terminal else None

    def observation_spec(self, physics: dm_mujoco.Physics):
        from dm_env import specs

        s = self.spec
        return collections.OrderedDict(
            state=specs.BoundedArray((s.n_features,), np.float64, s.observation_low, s.observation_high, "state")
        )

    def action_spec(self, physics: dm_mujoco.Physics):
        from dm_env import specs

        return specs.DiscreteArray(self.spec.n_actions, name="action")


def make_environment(spec: TaskSpec, stochastic: bool = False, seed: int | None = None) -> control.Environment:
    """The dm_control `Environment` of a task spec."""
    domain = get_domain(spec.domain)
    physics = domain.Physics.from_xml_path(str(asset_path(domain.MODEL)))
    task = CostTask(spec, stochastic=stochastic, random=seed)
    task.n_sub_steps = n_sub_steps = round(spec.control_period / physics.model.opt.timestep)
    if abs(n_sub_steps * physics.model.opt.timestep - spec.control_period) > 1e-9:
        raise ValueError(
            f"{spec.path}: control_period {spec.control_period} is not a whole number of "
            f"{domain.MODEL} timesteps ({physics.model.opt.timestep})"
        )
    # dm_control ends an episode once step_count >= time_limit / control_timestep; half a step
    # of margin makes that exactly `horizon` steps despite float rounding.
    control_timestep = n_sub_steps * physics.model.opt.timestep
    return control.Environment(
        physics, task, time_limit=(spec.horizon - 0.5) * control_timestep,
        n_sub_steps=n_sub_steps, legacy_step=False,
    )  # fmt: skip
