"""Gymnasium adapter over our dm_control environments (our own, not Shimmy).

The adapter adds as little as possible: it runs the dm_control task's own step methods
(`before_step`'s `apply_action`, the physics substeps, `after_step`) on the environment's physics, without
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
from brl_mujoco.envs.task import ENTERED, FAILURE, CostTask, check_action, make_environment

__all__ = ["REWARDS", "BrlEnv", "check_action", "check_initial_state", "describe", "horizon_failure_cost"]

#: The `reward=` options of `BrlEnv` and `BrlVectorEnv`: "cls2" (the default) and "horizon".
REWARDS = ("cls2", "horizon")


def horizon_failure_cost(spec: TaskSpec) -> float:
    """The failure cost of ``reward="horizon"``: CLS2's, plus the most a whole horizon in the working set can cost.

    That is ``failure_cost + horizon * max(step_cost, goal_cost)``: every episode that stays in
    the working set (to the horizon or into a terminal X+) costs at most ``horizon *
    max(step_cost, goal_cost)``, so under this cost it has a higher undiscounted return than
    every episode that fails, by at least ``failure_cost``, whatever either did before.
    """
    return spec.failure_cost + spec.horizon * max(spec.step_cost, spec.goal_cost)


def max_discount(spec: TaskSpec) -> float:
    """The largest discount at which ``reward="horizon"`` also makes failing worse than never failing.

    Staying in the working set for ever costs at most ``c / (1 - gamma)`` discounted, ``c =
    max(step_cost, goal_cost)``; that is below `horizon_failure_cost` for ``gamma < 1 - c / F``.
    Then, from every state, failing later is better than failing now as well.
    """
    worst = max(spec.step_cost, spec.goal_cost)
    return 1.0 if worst <= 0 else 1.0 - worst / horizon_failure_cost(spec)


def check_reward(reward: Any, spec: TaskSpec) -> str:
    """`reward` if it is one of `REWARDS` (and the task's costs allow it), else a clear error."""
    if reward not in REWARDS:
        raise ValueError(f"reward must be one of {list(REWARDS)}, got {reward!r}")
    if reward == "horizon" and min(spec.step_cost, spec.goal_cost, spec.failure_cost) < 0:
        raise ValueError(f"reward='horizon' needs costs >= 0 (CLS2's); {spec.name} has step {spec.step_cost:g}, "
                         f"goal {spec.goal_cost:g}, failure {spec.failure_cost:g}")  # fmt: skip
    return reward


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
    {spec.failure_cost:g} on leaving the working set (CLS2's, made for a discount near 0.95).
    With `gym.make(id, reward="horizon")` a failure's reward is -{horizon_failure_cost(spec):g} instead
    (failure cost + horizon x step cost; `info["cost"]` stays CLS2's): for undiscounted returns
    or any discount below {max_discount(spec):.4f}, Stable-Baselines3's 0.99 included.
    Goal X+: {box(spec.goal)} ({'terminal' if spec.goal_terminal else 'not terminal'}).
    Working set (leaving it is failure X-, terminal): {box(spec.working)}.
    Start state: uniform over {box(spec.start)}.
    Episode end: terminated on X-{' or X+' if spec.goal_terminal else ''}; truncated after {spec.horizon} steps
    (registered `max_episode_steps`; `gym.make(id, max_episode_steps=N)` changes it).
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
    model's first camera where a GL backend (``MUJOCO_GL=egl`` or osmesa) exists. A bad
    action raises a `ValueError` (a `TypeError` too where it is not an integer) that names it
    and the allowed indices with their labels.

    Rewards (``gym.make(id, reward=...)``):

    - ``"cls2"`` (default): ``reward = -cost``, CLS2's costs as they are (0.01 a step outside
      X+, 1 on failure on the shipped tasks). They were made for discounts near 0.95 (our
      learners'). Undiscounted, failing early costs less than staying up outside X+ (200 steps
      cost 2, a failure 1), so an agent maximising return learns to crash; at 0.99
      (Stable-Baselines3's default) a failure costs what staying outside X+ for ever does
      (0.01 / (1 - 0.99) = 1), so nothing tells it to stay up.
    - ``"horizon"``: the same, except that the step that fails is rewarded
      ``-(failure_cost + horizon * max(step_cost, goal_cost))`` (`horizon_failure_cost`; 3 on
      CartPoleBalance): CLS2's failure cost on top of the most that staying in the working set
      for the whole horizon can cost. So every episode that does not fail has a higher
      undiscounted return than every episode that fails, whatever either did before, and the
      reward stays a function of the transition (no hidden time). Use it undiscounted or with
      any discount below ``1 - max(step_cost, goal_cost) / F`` (`max_discount`: 0.9967 on
      CartPoleBalance, at least 0.996 on every shipped task, so Stable-Baselines3's default 0.99
      fits): there, from every state, failing now is also worse than failing later, and than
      never failing. (Undiscounted, of two episodes that both fail the shorter one costs less:
      with rewards that depend on the transition alone no cost can order those by length on
      tasks whose X+ is terminal, where reaching X+ sooner must cost less.)
      ``info["cost"]`` is CLS2's cost in both modes; "horizon" uses the env's `horizon` (pass
      ``horizon=N`` along with a ``max_episode_steps`` longer than the task's).

    Episode length: each id is registered with ``max_episode_steps`` = the task's horizon, so
    `gymnasium.make` ends episodes with Gymnasium's `TimeLimit` (``env.spec.max_episode_steps``);
    ``gym.make(id, max_episode_steps=N)`` sets it (-1: no limit), and this class does not
    truncate by itself. ``horizon=N`` overrides the task's horizon (as for `brl_mujoco.load`):
    the env then truncates itself after N steps too, so under `gymnasium.make` an episode ends
    at the first of ``horizon`` and ``max_episode_steps``; for episodes longer than the
    registered horizon pass ``max_episode_steps=N`` (with ``horizon=N`` where the task's horizon
    matters: ``reward="horizon"``). The native vector env has no TimeLimit: there ``horizon``
    wins where given, else ``max_episode_steps``, else the task's horizon.

    The environment pickles (`pickle`, `copy.deepcopy`, multiprocessing's spawn, as in
    ``AsyncVectorEnv(..., context="spawn")``): a copy is rebuilt from the constructor's
    arguments and takes over the episode (physics, step count, random generators). This is
    in-memory transport only, never a file format: a pickle holds no version and is only
    meant to be loaded by the same code.

    Each registered id's own page (observation table with units, actions, costs, start state,
    episode end, version history) is this text followed by `describe(spec)`; see
    ``gymnasium.spec(id).kwargs`` and `brl_mujoco.list_tasks()`.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(self, task: str, stochastic: bool = False, render_mode: str | None = None,
                 width: int = 320, height: int = 240, reward: str = "cls2", **overrides: Any):  # fmt: skip
        from brl_mujoco.envs.registry import get_spec

        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self._init_kwargs = {"task": task, "stochastic": stochastic, "render_mode": render_mode, "width": width,
                             "height": height, "reward": reward, **overrides}  # fmt: skip
        self.spec_ = get_spec(task, **overrides)
        self.reward_mode = check_reward(reward, self.spec_)
        # The reward of a failing step; every other step's is -cost.
        self._failure_reward = -(horizon_failure_cost(self.spec_) if reward == "horizon" else self.spec_.failure_cost)
        # Without a horizon override the registered TimeLimit ends episodes (max_episode_steps).
        self._horizon = self.spec_.horizon if "horizon" in overrides else None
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
        task.apply_action(check_action(action, self.spec_), physics)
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
        truncated = not terminated and self._horizon is not None and self._steps >= self._horizon
        return obs, self._failure_reward if entered == FAILURE else -cost, terminated, truncated, info

    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            gym.logger.warn("render() called without render_mode='rgb_array'")
            return None
        return self._env.physics.render(height=self._height, width=self._width, camera_id=0)

    def close(self) -> None:
        self._env.physics.free()

    # In-memory transport (see the class docstring): the constructor's arguments and the episode's state.
    def __getstate__(self) -> dict[str, Any]:
        import mujoco

        model, data = self._physics.model.ptr, self._physics.data.ptr
        physics = np.empty(mujoco.mj_stateSize(model, mujoco.mjtState.mjSTATE_INTEGRATION))
        mujoco.mj_getState(model, data, physics, mujoco.mjtState.mjSTATE_INTEGRATION)
        task = self._task
        task_state = {k: getattr(task, k) for k in ("rng", "initial_state", "state", "outcome", "diverged",
                                                     "physics_warnings", "command_layer")}  # fmt: skip
        return {"init": self._init_kwargs, "physics": physics, "task": task_state, "steps": self._steps,
                "np_random": self._np_random, "np_random_seed": self._np_random_seed, "spec": self.spec,
                "action_space": self.action_space, "observation_space": self.observation_space}  # fmt: skip

    def __setstate__(self, state: dict[str, Any]) -> None:
        import mujoco

        self.__init__(**state["init"])
        model, data = self._physics.model.ptr, self._physics.data.ptr
        mujoco.mj_setState(model, data, state["physics"], mujoco.mjtState.mjSTATE_INTEGRATION)
        mujoco.mj_forward(model, data)  # derived quantities (positions, for rendering) of the restored state
        for key, value in state["task"].items():
            setattr(self._task, key, value)
        self._steps = state["steps"]
        self._np_random, self._np_random_seed = state["np_random"], state["np_random_seed"]
        self.spec = state["spec"]
        self.action_space, self.observation_space = state["action_space"], state["observation_space"]
