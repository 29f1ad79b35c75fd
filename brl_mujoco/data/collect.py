"""Collect whole episodes from a Gymnasium environment into a `Batch`.

Only the Gymnasium API is used, so any environment with flat `Box` observations and integer
actions works: a single `gymnasium.Env`, or a `gymnasium.vector.VectorEnv` (recognised by its
``num_envs`` attribute) in any of Gymnasium's autoreset modes (`NEXT_STEP`, the default;
`SAME_STEP`, where ``info["final_obs"]`` holds the last observation; `DISABLED`, where
finished copies are reset here with ``reset_mask``).

Episode numbering and order do not depend on how fast the copies of a vector environment
finish: episode ids are given in the order the episodes start (ties by copy index), the
batch lists them in id order, and once `n_episodes` have started no copy starts another,
so long episodes are not under-represented (stopping at the first `n_episodes` to *finish*
would favour short ones).

Randomness: ``env.reset(seed=seed)`` once at the start (Gymnasium's convention: later resets
continue the environment's own generator), and the policy gets a generator from
``SeedSequence(seed, spawn_key=(1,))``, independent of the environment's stream. The same
seed, environment and policy give a bit-identical batch; a vector environment with a
different ``num_envs`` is a different experiment.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from typing import Any

import numpy as np
from gymnasium.vector import AutoresetMode

from brl_mujoco.data.batch import Batch
from brl_mujoco.validation import check_integer

__all__ = ["Policy", "collect_episodes", "policy_rng"]

Policy = Callable[[np.ndarray, np.random.Generator], Any]
"""``policy(obs_batch (m, d) float32, rng) -> actions (m,)`` integers."""


def policy_rng(seed: int | None) -> np.random.Generator:
    """The policy's generator for a collection seeded with `seed` (None: fresh entropy)."""
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(1,)))


class _Episodes:
    """Per-episode row buffers, turned into one `Batch` in episode-id order."""

    def __init__(self, obs_dim: int, on_episode: Callable[[Batch], None] | None):
        self.obs_dim, self.on_episode = obs_dim, on_episode
        self.open: dict[int, list[tuple]] = {}
        self.done: dict[int, Batch] = {}

    def start(self, episode: int) -> None:
        self.open[episode] = []

    def add(self, episode: int, obs, action, cost, next_obs, terminal: bool, truncated: bool) -> None:
        self.open[episode].append((obs, action, cost, next_obs, terminal, truncated and not terminal))

    def finish(self, episode: int) -> None:
        rows = self.open.pop(episode)
        o, a, c, n, te, tr = zip(*rows)
        ep = Batch.from_arrays(obs=np.stack(o), action=np.array(a, dtype=np.int64), cost=np.array(c, dtype=np.float64),
                               next_obs=np.stack(n), terminal=np.array(te), truncated=np.array(tr),
                               episode_id=np.full(len(rows), episode), step=np.arange(len(rows)))  # fmt: skip
        self.done[episode] = ep
        if self.on_episode is not None:
            self.on_episode(ep)

    def batch(self) -> Batch:
        if not self.done:
            return Batch.empty(self.obs_dim)
        parts = [self.done[k] for k in sorted(self.done)]
        arrays = {name: np.concatenate([getattr(p, name) for p in parts]) for name in parts[0].arrays()}
        return Batch.from_arrays(**arrays)


def _actions(policy: Policy, obs: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    actions = np.asarray(policy(obs, rng))
    if actions.shape != (obs.shape[0],) or actions.dtype.kind not in "iu":
        raise TypeError(f"collect_episodes: policy must return integer actions of shape ({obs.shape[0]},) for "
                        f"observations of shape {obs.shape}, got {actions.dtype} array of shape {actions.shape}")  # fmt: skip
    return actions.astype(np.int64)


def _flat_obs(obs: Any, shape: tuple[int, ...], what: str) -> np.ndarray:
    arr = np.asarray(obs)
    if arr.shape != shape or arr.dtype.kind not in "fiu":
        raise TypeError(f"collect_episodes: expected {what} as a real array of shape {shape} (flat Box observations), "
                        f"got {arr.dtype} array of shape {arr.shape}")  # fmt: skip
    return arr.astype(np.float32)


def _costs(info: dict[str, Any], rewards: np.ndarray) -> np.ndarray:
    """``info["cost"]`` where the environment reports it (``_cost`` masks a vector env's), else ``-reward``."""
    fallback = -np.asarray(rewards, dtype=np.float64)
    if "cost" not in info:
        return fallback
    cost = np.broadcast_to(np.asarray(info["cost"], dtype=np.float64), fallback.shape)
    mask = info.get("_cost")
    return cost.copy() if mask is None else np.where(np.asarray(mask, dtype=bool), cost, fallback)


def _obs_dim(space: Any) -> int:
    shape = getattr(space, "shape", None)
    if shape is None or len(shape) != 1:
        raise TypeError(f"collect_episodes: expected a flat Box observation space, got {space!r}")
    return int(shape[0])


def collect_episodes(env: Any, policy: Policy, n_episodes: int, *, seed: int | None = None,
                     initial_states: Any = None, action_repeat: int = 1, on_step: Callable[[int], None] | None = None,
                     on_episode: Callable[[Batch], None] | None = None) -> Batch:  # fmt: skip
    """Run `n_episodes` whole episodes of `policy` in `env` and return them as one `Batch`.

    Args:
        env: a `gymnasium.Env`, or a `gymnasium.vector.VectorEnv` (it has ``num_envs``),
            with flat `Box` observations and integer (`Discrete`) actions.
        policy: ``policy(obs_batch, rng) -> actions``: float32 observations of shape
            ``(m, d)`` (m = 1 for a single env, ``num_envs`` for a vector env, where rows of
            idle or resetting copies are included and their actions ignored) and the
            collection's generator; returns ``m`` integer actions.
        n_episodes: how many episodes to collect (>= 0).
        seed: seeds the environment (``reset(seed=seed)`` once) and the policy's generator
            (`policy_rng`); None draws fresh entropy.
        initial_states: optional ``(n_episodes, k)`` start states; episode i starts from row
            i through ``reset(options={"initial_state": ...})`` (the brl_mujoco reset option;
            a vector env receives ``(num_envs, k)`` arrays and runs the episodes in waves of
            ``num_envs``).
        action_repeat: the decision period: the policy chooses at steps 0, k, 2k, ... of each
            episode and its action is held in between (every step is still one row; see
            `Batch.decisions`). The policy is called only when some copy decides.
        on_step: called after every ``env.step`` with the number of transitions it recorded
            (for a progress bar).
        on_episode: called with each finished episode (a one-episode `Batch` carrying its
            final id) as it finishes; in a vector env episodes may finish out of id order.

    Returns:
        The episodes in id order 0 .. n_episodes - 1. The cost of a transition is
        ``info["cost"]`` where the environment reports it, else ``-reward``. ``terminal`` is
        Gymnasium's ``terminated``; ``truncated`` is set only where not terminated.

    Raises:
        ValueError: a bad `n_episodes`, `initial_states` or `action_repeat`, or an unsupported
            autoreset mode.
        TypeError: non-flat observations, or a policy returning the wrong actions.
    """
    n_episodes = check_integer(n_episodes, "n_episodes", 0, context="collect_episodes: ")
    action_repeat = check_integer(action_repeat, "action_repeat", context="collect_episodes: ")
    if initial_states is not None:
        initial_states = np.asarray(initial_states, dtype=np.float64)
        if initial_states.ndim != 2 or initial_states.shape[0] != n_episodes:
            raise ValueError(f"collect_episodes: initial_states must have shape (n_episodes, k) = ({n_episodes}, k), "
                             f"got shape {initial_states.shape}")  # fmt: skip
    rng = policy_rng(seed)
    collect = _collect_vector if hasattr(env, "num_envs") else _collect_single
    return collect(env, policy, n_episodes, seed, initial_states, rng, int(action_repeat), on_step, on_episode)


def _collect_single(env, policy, n_episodes, seed, initial_states, rng, repeat, on_step, on_episode) -> Batch:
    d = _obs_dim(env.observation_space)
    episodes = _Episodes(d, on_episode)
    for i in range(n_episodes):
        options = None if initial_states is None else {"initial_state": initial_states[i]}
        obs, _ = env.reset(seed=seed if i == 0 else None, options=options)
        obs = _flat_obs(obs, (d,), "the observation")
        episodes.start(i)
        for t in itertools.count():
            if t % repeat == 0:
                action = _actions(policy, obs[None], rng)[0]
            next_obs, reward, terminated, truncated, info = env.step(action)
            next_obs = _flat_obs(next_obs, (d,), "the observation")
            cost = float(_costs(info, np.asarray([reward]))[0])
            episodes.add(i, obs, action, cost, next_obs, bool(terminated), bool(truncated))
            if on_step is not None:
                on_step(1)
            if terminated or truncated:
                break
            obs = next_obs
        episodes.finish(i)
    return episodes.batch()


def _collect_vector(env, policy, n_episodes, seed, initial_states, rng, repeat, on_step, on_episode) -> Batch:
    n_envs = int(env.num_envs)
    d = _obs_dim(getattr(env, "single_observation_space", None))
    mode = AutoresetMode(env.metadata.get("autoreset_mode", AutoresetMode.NEXT_STEP))
    episodes = _Episodes(d, on_episode)
    if n_episodes == 0:
        return episodes.batch()
    if initial_states is None:
        obs, _ = env.reset(seed=seed)
        first = min(n_envs, n_episodes)
        _run_vector(env, policy, rng, repeat, mode, obs, list(range(first)) + [-1] * (n_envs - first),
                    n_episodes - first, episodes, on_step)  # fmt: skip
    else:
        # Start states can only be set through reset, so the episodes run in waves of num_envs;
        # copies beyond the last wave's states repeat its last state and are ignored.
        for w in range(0, n_episodes, n_envs):
            states = initial_states[w : w + n_envs]
            m = len(states)
            padded = np.concatenate([states, np.repeat(states[-1:], n_envs - m, axis=0)])
            obs, _ = env.reset(seed=seed if w == 0 else None, options={"initial_state": padded})
            _run_vector(env, policy, rng, repeat, mode, obs, [w + j for j in range(m)] + [-1] * (n_envs - m), 0,
                        episodes, on_step)  # fmt: skip
    return episodes.batch()


def _run_vector(env, policy, rng, repeat: int, mode: AutoresetMode, obs, episode_of: list[int], budget: int,
                episodes: _Episodes, on_step) -> None:  # fmt: skip
    """Step `env` until every episode in `episode_of` (copy -> id, -1 idle) has finished.

    `budget` more episodes may start, numbered on from the largest id, on copies that finish.
    """
    n_envs = len(episode_of)
    shape = (n_envs, episodes.obs_dim)
    obs = _flat_obs(obs, shape, "the vector observations")
    next_id = max(episode_of) + 1
    for e in episode_of:
        if e >= 0:
            episodes.start(e)
    resetting = np.zeros(n_envs, dtype=bool)  # NEXT_STEP: this step only resets the copy
    age = np.zeros(n_envs, dtype=np.int64)  # steps into each copy's episode
    actions = np.zeros(n_envs, dtype=np.int64)
    while any(e >= 0 for e in episode_of):
        decide = age % repeat == 0
        if decide.any():
            actions = np.where(decide, _actions(policy, obs, rng), actions)
        next_obs, rewards, terminated, truncated, info = env.step(actions)
        next_obs = _flat_obs(next_obs, shape, "the vector observations")
        costs = _costs(info, np.asarray(rewards))
        terminated = np.asarray(terminated, dtype=bool) & ~resetting
        truncated = np.asarray(truncated, dtype=bool) & ~resetting
        ended = terminated | truncated
        final = next_obs
        if mode == AutoresetMode.SAME_STEP and ended.any():
            # The returned observation is already the next episode's first; the last is in info.
            final = next_obs.copy()
            for i in np.flatnonzero(ended):
                final[i] = _flat_obs(info["final_obs"][i], shape[1:], "info['final_obs'] rows")
        recorded = 0
        for i in range(n_envs):
            e = episode_of[i]
            if e < 0 or resetting[i]:
                continue
            episodes.add(e, obs[i], actions[i], costs[i], final[i], bool(terminated[i]), bool(truncated[i]))
            recorded += 1
            if ended[i]:
                episodes.finish(e)
                episode_of[i] = -1
                if budget > 0:
                    episode_of[i], next_id, budget = next_id, next_id + 1, budget - 1
                    episodes.start(episode_of[i])
        if on_step is not None:
            on_step(recorded)
        age = np.where(ended | resetting, 0, age + 1)
        if mode == AutoresetMode.NEXT_STEP:
            resetting = ended
        elif mode == AutoresetMode.DISABLED and ended.any():
            next_obs, _ = env.reset(options={"reset_mask": ended})
            next_obs = _flat_obs(next_obs, shape, "the vector observations")
        elif mode not in (AutoresetMode.SAME_STEP, AutoresetMode.DISABLED):
            raise ValueError(f"collect_episodes: unsupported autoreset mode {mode}")
        obs = next_obs
