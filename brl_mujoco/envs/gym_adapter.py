"""Gymnasium adapter over our dm_control environments (our own, not Shimmy).

The adapter adds as little as possible: it runs the dm_control task's own step methods
(`before_step`, the physics substeps, `after_step`) on the environment's physics, without
`control.Environment.step`'s TimeStep and observation-dict wrapping, so a Gymnasium step
costs no more than a dm_control one. The task has already computed the state features,
costs and the set entered; what is left is the conversion to Gymnasium's tuple. Every id's documentation page is `BrlEnv.__doc__`
completed with the task's own table (see `describe`).
"""

from __future__ import annotations

from typing import Any, ClassVar, SupportsFloat

import gymnasium as gym
import numpy as np

from brl_mujoco.envs.spec import TaskSpec
from brl_mujoco.envs.task import ENTERED, FAILURE, CostTask, make_environment

__all__ = ["BrlEnv", "check_action", "check_initial_state", "describe"]


def check_action(action: Any, n_actions: int) -> int:
    """`action` as a Python int, or a clear error naming the allowed values."""
    if isinstance(action, np.ndarray) and action.shape == ():
        action = action.item()
    if isinstance(action, bool) or not isinstance(action, int | np.integer):
        raise TypeError(f"action must be an integer in 0..{n_actions - 1}, got {action!r} ({type(action).__name__})")
    if not 0 <= action < n_actions:
        raise ValueError(f"action must be an integer in 0..{n_actions - 1}, got {action}")
    return int(action)


def check_initial_state(spec: TaskSpec, state: Any) -> np.ndarray:
    """A start state given by the user, as float64 features, or a clear error."""
    try:
        state = np.asarray(state, dtype=float)
    except (TypeError, ValueError):
        raise TypeError(f"initial_state must be {spec.n_features} numbers ({', '.join(spec.features)}), "
                        f"got {state!r}") from None  # fmt: skip
    if state.shape != (spec.n_features,):
        raise ValueError(f"initial_state must have shape ({spec.n_features},) for features "
                         f"({', '.join(spec.features)}), got shape {state.shape}")  # fmt: skip
    if not np.all(np.isfinite(state)):
        raise ValueError(f"initial_state must be finite, got {state}")
    if not spec.working.contains(state):
        bounds = ", ".join(f"{f} in [{lo}, {hi}]" for f, lo, hi in zip(spec.features, spec.working.low, spec.working.high))  # fmt: skip
        raise ValueError(f"initial_state {state} lies outside the working set ({bounds})")
    return state


def describe(spec: TaskSpec, stochastic: bool = False) -> str:
    """The documentation page of one task: observation table, actions, costs, episode end."""
    from brl_mujoco.envs.domains import get_domain

    domain = get_domain(spec.domain)

    def box(b) -> str:
        parts = [f"{f} in [{lo:g}, {hi:g}]" for f, lo, hi in zip(spec.features, b.low, b.high)
                 if np.isfinite(lo) or np.isfinite(hi)]  # fmt: skip
        return " and ".join(parts) or "everywhere"

    rows = "\n".join(
        f"    | {i} | {f} | {domain.FEATURES[f].unit} | {lo:g} | {hi:g} | {domain.FEATURES[f].description} |"
        for i, (f, lo, hi) in enumerate(zip(spec.features, spec.observation_low, spec.observation_high))
    )
    actions = "\n".join(f"    | {i} | {label} | {a.tolist()} |" for i, (label, a) in enumerate(zip(spec.action_labels, spec.actions)))
    heading = "" if spec.heading == "commanded" else f"; heading {spec.heading!r}: {domain.HEADINGS[spec.heading]}"
    noise = ""
    if stochastic:
        n = spec.noise
        noise = (f"\n    Noise (stochastic twin): uniform in +-{n.action_noise.tolist()} added to the commands; "
                 f"Gaussian state noise std {dict(zip(spec.features, n.state_noise.tolist()))}; "
                 f"Gaussian observation noise std {dict(zip(spec.features, n.observation_noise.tolist()))}.\n")  # fmt: skip
    return f"""{spec.env_id(stochastic)}: {spec.summary}

    Domain `{spec.domain}` (assets/{domain.MODEL}); control period {spec.control_period} s.

    Observation (float32 Box):
    | index | feature | unit | low | high | meaning |
    |---|---|---|---|---|---|
{rows}

    Actions (Discrete({spec.n_actions})), actuator commands{heading}:
    | index | label | command |
    |---|---|---|
{actions}

    Costs (reward = -cost): {spec.step_cost:g} per step outside X+, {spec.goal_cost:g} in X+,
    {spec.failure_cost:g} on leaving the working set.
    Goal X+: {box(spec.goal)} ({'terminal' if spec.goal_terminal else 'not terminal'}).
    Working set (leaving it is failure X-, terminal): {box(spec.working)}.
    Start state: uniform over {box(spec.start)}.
    Episode end: terminated on X-{' or X+' if spec.goal_terminal else ''}; truncated after {spec.horizon} steps.
    Evaluation: {len(spec.evaluation.start_states)} fixed start states ({spec.evaluation.source}),
    test cost {spec.evaluation.step_cost:g} per step and {spec.evaluation.failure_cost:g} for a failure.
{noise}
    Version history: {"; ".join(spec.history)}.
"""


class BrlEnv(gym.Env[np.ndarray, np.int64]):
    """A brl_mujoco task as a Gymnasium environment.

    Observations are the task's state features as a float32 `Box` with finite bounds
    (clipped to them on the step that leaves the working set). Actions index the task's
    discrete action set. `reward` is minus the CLS2 cost; `info` carries ``cost``,
    ``entered`` (None, "goal" or "failure"), ``physics_warnings`` (MuJoCo warning names raised
    during the step) and ``diverged`` (the simulation broke down: the episode ends as a
    failure and the observation is the last sound state).

    `reset(seed=..., options={"initial_state": state})` starts from a given state in the
    task's features (used by the evaluation protocol). `render_mode="rgb_array"` renders the
    model's first camera where a GL backend (``MUJOCO_GL=egl`` or osmesa) exists.

    Each registered id's own page (observation table with units, actions, costs, start state,
    episode end, version history) is this text followed by `describe(spec)`; see
    ``gymnasium.spec(id).kwargs`` and `brl_mujoco.list_tasks()`.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(self, task: str, stochastic: bool = False, render_mode: str | None = None,
                 width: int = 320, height: int = 240, **overrides: Any):  # fmt: skip
        from brl_mujoco.envs.registry import get_spec

        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.spec_ = get_spec(task, **overrides)
        self.stochastic = stochastic
        self._env = make_environment(self.spec_, stochastic=stochastic)
        self._task: CostTask = self._env.task
        s = self.spec_
        self.action_space = gym.spaces.Discrete(s.n_actions)
        self.observation_space = gym.spaces.Box(
            s.observation_low.astype(np.float32), s.observation_high.astype(np.float32), dtype=np.float32
        )
        self._low, self._high = self.observation_space.low, self.observation_space.high
        self._physics = self._env.physics
        self._n_sub_steps = self._task.n_sub_steps
        self._steps = 0
        self.render_mode, self._width, self._height = render_mode, width, height
        self.metadata = {**self.metadata, "render_fps": round(1 / s.control_period)}
        self.__doc__ = f"{type(self).__doc__}\n{describe(s, stochastic)}"

    @property
    def task_spec(self) -> TaskSpec:
        """The validated task spec this environment runs."""
        return self.spec_

    @property
    def physics(self):
        """The dm_control `Physics` (named accessors: ``physics.named.data.qpos[...]``)."""
        return self._env.physics

    def _observe(self, state: np.ndarray, clip: bool = True) -> np.ndarray:
        obs = state.astype(np.float32)
        return np.clip(obs, self._low, self._high) if clip else obs

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        self._task.rng = self.np_random
        if options:
            unknown = set(options) - {"initial_state"}
            if unknown:
                raise ValueError(f"unknown reset option(s) {sorted(unknown)}; allowed: ['initial_state']")
            self._task.initial_state = check_initial_state(self.spec_, options["initial_state"])
        ts = self._env.reset()
        self._steps = 0
        return self._observe(ts.observation["state"]), {}

    def step(self, action: Any) -> tuple[np.ndarray, SupportsFloat, bool, bool, dict[str, Any]]:
        task, physics = self._task, self._physics
        task.before_step(check_action(action, self.spec_.n_actions), physics)
        physics.step(self._n_sub_steps)
        task.after_step(physics)
        self._steps += 1
        outcome = task.outcome
        terminated = bool(outcome.terminal)
        entered = int(outcome.entered)
        cost = float(outcome.cost)
        info = {"cost": cost, "entered": ENTERED[entered], "physics_warnings": task.physics_warnings,
                "diverged": task.diverged}  # fmt: skip
        # Only a state outside the working set (or a noisy reading) can leave the bounds.
        state = task.get_observation(physics)["state"] if task.noisy_observation else task.state
        obs = self._observe(state, clip=entered == FAILURE or task.noisy_observation)
        truncated = not terminated and self._steps >= self.spec_.horizon
        return obs, -cost, terminated, truncated, info

    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            gym.logger.warn("render() called without render_mode='rgb_array'")
            return None
        return self._env.physics.render(height=self._height, width=self._width, camera_id=0)

    def close(self) -> None:
        self._env.physics.free()
