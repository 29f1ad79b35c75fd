"""Planners that generate synthetic transitions in a learned model (thesis Alg. 10 and 11).

Every planner starts from states visited in the real batch, rolls a transition model forward
and returns the rollouts as a `Batch` of synthetic episodes (``synthetic=True``). Costs and
terminal sets come from the task through `outcome`, a callable ``states (m, d) -> (cost (m,),
terminal (m,))``: they are never learned. A rollout stops

- after a transition into a terminal set (kept, ``terminal=True``: the target does not bootstrap);
- before a transition the model is unsure of: normalised std (the model's largest per-output
  predictive std over the std of the training deltas, `DeltaModel.normalized_std`) above
  ``tau``; the rollout's last kept transition is then ``truncated`` (it still bootstraps);
- before a predicted state outside ``[low, high]`` (the observation box: beyond it the model
  extrapolates without data, whatever its std says), also ending ``truncated``;
- at its horizon (``truncated``).

With ``optimism`` c > 0 (exploring plans only), each kept non-terminal step's cost is lowered
by c * min(normalised std, 1), so a search is drawn to where the model is unsure: optimism in
the face of uncertainty (R-max, Brafman and Tennenholtz 2002), with the ensemble's
disagreement as the measure of novelty (Pathak et al. 2019; Sekar et al. 2020). Capped at 1,
a wholly unknown step costs c less, however wild the model's guess there.

Planners:

- `naive_exploration` (Alg. 11): from each start state try every action, then continue with
  uniformly random actions for ``horizon - 1`` steps; every rollout is kept.
- `random_shooting`: per start, sample ``n_candidates`` random action sequences, score each by
  its discounted cost plus ``gamma^k V(s_k)`` at the state where it stopped, keep the best.
- `cem`: the cross-entropy method over the discrete action set: per start and step, a
  categorical distribution refitted to the ``n_elites`` best of ``n_candidates`` sequences for
  ``n_iterations`` rounds (smoothed); keep the best sequence seen.

`imagine` rolls a policy forward instead, closed loop (e.g. greedy over `lookahead_q`: the
decision-time plans), as Dyna's imagined experience (Sutton 1990; MBPO's short branches, Janner et
al. 2019, start from visited states as here), with the other actions' one-step branches.

`lookahead_q` plans at decision time instead: the same search, once per first action, gives
Q-values a policy can act on (model-predictive control with the fitted value as terminal cost).
Its ``particles`` option scores a sequence in each ensemble member alone and averages
(trajectory sampling, Chua et al. 2018, PETS): in the members' mean, a path that one member
sends off a cliff and another to the goal looks like a safe middle way. Its ``guide`` (a policy)
adds, per first action, the path that follows the guide after it (closed loop): a few random
candidates rarely find the path a fitted Q already knows, and with it among them a plan is, in
the model, at least as good as that Q's own policy (rollout policy improvement, Bertsekas 1997).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from brl_mujoco.data import Batch
from brl_mujoco.validation import check_integer, check_number

__all__ = ["PLANNERS", "Outcome", "Rollouts", "cem", "imagine", "lookahead_q", "naive_exploration",
           "random_shooting", "simulate"]

Outcome = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]
"""``outcome(next_states (m, d)) -> (cost (m,), terminal (m,) bool)`` from the task spec."""
ValueFunction = Callable[[np.ndarray], np.ndarray]
"""``value(states (m, d)) -> (m,)`` cost-to-go estimates (e.g. ``min_a Q(s, a)``)."""
Policy = Callable[[np.ndarray], np.ndarray]
"""``policy(states (m, d)) -> (m,)`` action indices (e.g. ``argmin_a Q(s, a)``)."""


@dataclass(frozen=True)
class Rollouts:
    """Model rollouts of m paths over H steps; path i keeps its first ``length[i]`` transitions."""

    states: np.ndarray  # (m, H + 1, d)
    actions: np.ndarray  # (m, H)
    cost: np.ndarray  # (m, H)
    terminal: np.ndarray  # (m,) the path ended by entering a terminal set
    length: np.ndarray  # (m,) kept transitions

    def returns(self, gamma: float, value: ValueFunction | None = None) -> np.ndarray:
        """Discounted cost of each path plus ``gamma^k V(s_k)`` where it stopped short of a terminal."""
        m, h = self.cost.shape
        kept = np.arange(h)[None] < self.length[:, None]
        total = (np.where(kept, self.cost, 0.0) * gamma ** np.arange(h)).sum(axis=1)
        if value is not None:
            last = self.states[np.arange(m), self.length]
            total = total + np.where(self.terminal, 0.0, gamma**self.length * value(last))
        return total

    def to_batch(self, which: np.ndarray | None = None) -> Batch:
        """The kept transitions of the selected paths, one synthetic episode per non-empty path."""
        idx = np.arange(len(self.length)) if which is None else np.asarray(which)
        idx = idx[self.length[idx] > 0]
        d = self.states.shape[2]
        if len(idx) == 0:
            return Batch.from_arrays(obs=np.zeros((0, d)), action=np.zeros(0, np.int64), cost=np.zeros(0),
                                     next_obs=np.zeros((0, d)), terminal=np.zeros(0, bool),
                                     truncated=np.zeros(0, bool), episode_id=np.zeros(0, np.int64),
                                     step=np.zeros(0, np.int64), synthetic=True)  # fmt: skip
        lengths = self.length[idx]
        rows = np.repeat(idx, lengths)
        steps = np.concatenate([np.arange(n) for n in lengths])
        last = np.zeros(len(rows), bool)
        last[np.cumsum(lengths) - 1] = True
        term = last & np.repeat(self.terminal[idx], lengths)
        return Batch.from_arrays(obs=self.states[rows, steps], action=self.actions[rows, steps],
                                 cost=self.cost[rows, steps], next_obs=self.states[rows, steps + 1],
                                 terminal=term, truncated=last & ~term,
                                 episode_id=np.repeat(np.arange(len(idx)), lengths), step=steps,
                                 synthetic=True)  # fmt: skip


def simulate(model: Any, starts: np.ndarray, actions: np.ndarray, outcome: Outcome, *, tau: float = 0.5,
             low: np.ndarray | None = None, high: np.ndarray | None = None, optimism: float = 0.0,
             members: np.ndarray | None = None, policy: Policy | None = None) -> Rollouts:  # fmt: skip
    """Roll `model` forward from `starts` (m, d) under the action sequences `actions` (m, H).

    Stopping rules and `optimism` are in the module docstring; all m paths advance together
    (one batched model call per step). With `members` (m,) ints, path i follows ensemble member
    ``members[i]`` alone (the model's ``predict_member``: trajectory sampling, as PETS does);
    the ensemble's spread is then not computed, so `tau` must be infinite and `optimism` 0.
    With `policy`, the actions after the first are the policy's at the states reached (closed
    loop; `actions` gives the first and the horizon), and the rollouts hold those taken.
    """
    starts = np.asarray(starts, dtype=float)
    actions = np.array(actions, dtype=np.int64)  # a copy: a policy fills it in
    m, h = actions.shape
    if starts.shape[0] != m:
        raise ValueError(f"starts ({starts.shape[0]}) and action sequences ({m}) differ in number")
    if not (isinstance(tau, int | float) and tau > 0):
        raise ValueError(f"tau must be a positive number, got {tau!r}")
    check_number(optimism, "optimism")
    if members is not None:
        if not hasattr(model, "predict_member"):
            raise TypeError(f"members needs an ensemble model with predict_member, got {type(model).__name__}")
        if np.isfinite(tau) or optimism:
            raise ValueError("members (trajectory sampling) has no ensemble spread: use tau=inf and optimism=0")
        members = np.asarray(members)
    states = np.zeros((m, h + 1, starts.shape[1]))
    states[:, 0] = starts
    cost = np.zeros((m, h))
    terminal = np.zeros(m, bool)
    length = np.zeros(m, np.int64)
    alive = np.ones(m, bool)
    for t in range(h):
        rows = np.flatnonzero(alive)
        if len(rows) == 0:
            break
        if policy is not None and t > 0:
            actions[rows, t] = policy(states[rows, t])
        if members is None:
            mean, std = model.predict(states[rows, t], actions[rows, t])
            novelty = model.normalized_std(std)
        else:
            mean, novelty = model.predict_member(states[rows, t], actions[rows, t], members[rows]), np.zeros(len(rows))
        ok = (novelty <= tau) & np.all(np.isfinite(mean), axis=1)
        c, term = outcome(mean)
        c, term = np.asarray(c, dtype=float), np.asarray(term, dtype=bool)
        if optimism:
            c = c - np.where(term, 0.0, optimism * np.minimum(novelty, 1.0))
        if low is not None:
            # Leaving the box is fine when the step enters a terminal set (e.g. falling off the rail).
            ok &= term | np.all((mean >= low) & (mean <= high), axis=1)
        keep = rows[ok]
        states[keep, t + 1] = mean[ok]
        cost[keep, t] = c[ok]
        length[keep] += 1
        terminal[keep] = term[ok]
        alive[rows[~ok]] = False
        alive[keep[term[ok]]] = False
    return Rollouts(states, actions, cost, terminal, length)


def naive_exploration(model: Any, starts: np.ndarray, n_actions: int, outcome: Outcome,
                      rng: np.random.Generator, *, horizon: int = 10, **stop: Any) -> Batch:  # fmt: skip
    """Alg. 11: every action from every start, then random actions, as synthetic episodes."""
    starts = np.repeat(np.asarray(starts, dtype=float), n_actions, axis=0)
    actions = rng.integers(0, n_actions, size=(len(starts), horizon))
    actions[:, 0] = np.tile(np.arange(n_actions), len(starts) // n_actions)
    return simulate(model, starts, actions, outcome, **stop).to_batch()


def random_shooting(model: Any, starts: np.ndarray, n_actions: int, outcome: Outcome,
                    rng: np.random.Generator, *, horizon: int = 10, n_candidates: int = 16, gamma: float = 0.95,
                    value: ValueFunction | None = None, **stop: Any) -> Batch:  # fmt: skip
    """Per start, the best (lowest discounted cost-to-go) of `n_candidates` random sequences."""
    starts = np.asarray(starts, dtype=float)
    m = len(starts)
    actions = rng.integers(0, n_actions, size=(m * n_candidates, horizon))
    paths = simulate(model, np.repeat(starts, n_candidates, axis=0), actions, outcome, **stop)
    score = paths.returns(gamma, value).reshape(m, n_candidates)
    best = np.arange(m) * n_candidates + score.argmin(axis=1)
    return paths.to_batch(best)


def _ensemble_size(model: Any) -> int:
    """The ensemble size of a model that can roll out one member alone (`simulate`'s ``members``)."""
    if not (hasattr(model, "predict_member") and hasattr(model, "n_members")):
        raise TypeError(f"particles needs an ensemble model (n_members, predict_member), got {type(model).__name__}")
    return int(model.n_members)


def _mean_returns(model: Any, starts: np.ndarray, actions: np.ndarray, outcome: Outcome, *, gamma: float,
                  value: ValueFunction | None, particles: bool, policy: Policy | None = None,
                  **stop: Any) -> np.ndarray:  # fmt: skip
    """Each (start, sequence) pair's discounted return ``(n,)``: in the members' mean, or with
    `particles` the mean over the ensemble's members, each rolled out alone (k paths a pair)."""
    k = _ensemble_size(model) if particles else 1
    paths = simulate(model, np.repeat(starts, k, axis=0), np.repeat(actions, k, axis=0), outcome, policy=policy,
                     members=np.tile(np.arange(k), len(starts)) if particles else None, **stop)  # fmt: skip
    return paths.returns(gamma, value).reshape(len(starts), k).mean(axis=1)


def _cem_search(model: Any, starts: np.ndarray, n_actions: int, outcome: Outcome, rng: np.random.Generator, *,
                first: np.ndarray | None = None, horizon: int = 10, n_candidates: int = 16, n_elites: int = 4,
                n_iterations: int = 3, smoothing: float = 0.2, gamma: float = 0.95, value: ValueFunction | None = None,
                particles: bool = False, **stop: Any) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """The cross-entropy method's best sequence per start and its score: ``(actions (m, H), score (m,))``.

    `first` (m,) pins each start's first action (its distribution stays one-hot). With
    `particles`, a sequence's score is its mean over the model's ensemble members, each
    rolled out alone (`simulate`'s ``members``), instead of its score in the members' mean.
    """
    for name, n in (("horizon", horizon), ("n_candidates", n_candidates), ("n_iterations", n_iterations)):
        check_integer(n, name)
    if not 1 <= n_elites <= n_candidates:
        raise ValueError(f"n_elites must lie in 1..n_candidates ({n_candidates}), got {n_elites}")
    starts = np.asarray(starts, dtype=float)
    m = len(starts)
    probs = np.full((m, horizon, n_actions), 1.0 / n_actions)
    if first is not None:
        probs[:, 0] = np.eye(n_actions)[first]
    best_score = np.full(m, np.inf)
    best_actions = np.zeros((m, horizon), np.int64)
    for _ in range(n_iterations):
        # Sample each step's action by inverting the categorical CDF.
        u = rng.random((m, n_candidates, horizon, 1))
        actions = (u > np.cumsum(probs, axis=2)[:, None]).sum(axis=3).clip(max=n_actions - 1)
        flat = actions.reshape(m * n_candidates, horizon)
        score = _mean_returns(model, np.repeat(starts, n_candidates, axis=0), flat, outcome, gamma=gamma,
                              value=value, particles=particles, **stop).reshape(m, n_candidates)  # fmt: skip
        order = np.argsort(score, axis=1)
        better = score[np.arange(m), order[:, 0]] < best_score
        best_score[better] = score[np.arange(m), order[:, 0]][better]
        best_actions[better] = actions[np.arange(m), order[:, 0]][better]
        elites = actions[np.arange(m)[:, None], order[:, :n_elites]]  # (m, n_elites, H)
        freq = (elites[..., None] == np.arange(n_actions)).mean(axis=1)  # (m, H, n_actions)
        probs = (1 - smoothing) * freq + smoothing * probs
    return best_actions, best_score


def cem(model: Any, starts: np.ndarray, n_actions: int, outcome: Outcome, rng: np.random.Generator, *,
        horizon: int = 10, n_candidates: int = 16, n_elites: int = 4, n_iterations: int = 3, smoothing: float = 0.2,
        gamma: float = 0.95, value: ValueFunction | None = None, **stop: Any) -> Batch:  # fmt: skip
    """The cross-entropy method over discrete action sequences (module docstring)."""
    best_actions, _ = _cem_search(model, starts, n_actions, outcome, rng, horizon=horizon, n_candidates=n_candidates,
                                  n_elites=n_elites, n_iterations=n_iterations, smoothing=smoothing, gamma=gamma,
                                  value=value, **stop)  # fmt: skip
    return simulate(model, starts, best_actions, outcome, **stop).to_batch()


def lookahead_q(model: Any, obs: np.ndarray, n_actions: int, outcome: Outcome, rng: np.random.Generator, *,
                horizon: int = 15, n_candidates: int = 40, n_elites: int = 5, n_iterations: int = 2,
                smoothing: float = 0.2, gamma: float = 0.95, value: ValueFunction | None = None,
                particles: bool = False, guide: Policy | None = None, guide_horizon: int | None = None,
                **stop: Any) -> np.ndarray:  # fmt: skip
    """Q-values by planning at decision time: ``(m, n_actions)`` for observations ``(m, d)``.

    Q(s, a) is the lowest score (discounted cost plus ``gamma^k V(s_k)`` where a path stopped,
    `Rollouts.returns`) that the cross-entropy method finds over `horizon`-step sequences
    starting with a, from s, in `model`. A greedy policy over it is model-predictive control
    with the fitted value as its terminal cost (Lowrey et al. 2019, POLO; Hansen et al. 2022,
    TD-MPC); any policy of `brl_mujoco.agents` can explore over it. With `particles` (an
    ensemble model), a sequence scores its mean over the members' own rollouts (PETS's
    trajectory sampling, Chua et al. 2018), so a plan that fails in one member pays for it.
    With `guide` (a policy, e.g. the fitted Q's greedy one), a first action is also scored
    followed by the guide's actions, closed loop (in each member, with particles), and Q(s, a)
    is the lower score: the search's candidates then include the guide's own path, as TD-MPC
    mixes its policy's trajectories into its MPPI samples, so a plan is never rated worse in
    the model than following the guide after its first action. `guide_horizon` (default
    `horizon`) is the guide's rollout length: followed far enough to arrive, the guide is scored
    by what it does in the model rather than by the fitted value where a short rollout stops,
    which is optimistic wherever the guide circles without arriving (ignored without a guide).
    """
    obs = np.asarray(obs, dtype=float)
    starts = np.repeat(obs, n_actions, axis=0)
    first = np.tile(np.arange(n_actions), len(obs))
    _, score = _cem_search(model, starts, n_actions, outcome, rng, first=first, horizon=horizon,
                           n_candidates=n_candidates, n_elites=n_elites, n_iterations=n_iterations,
                           smoothing=smoothing, gamma=gamma, value=value, particles=particles, **stop)  # fmt: skip
    if guide is not None:
        guide_horizon = horizon if guide_horizon is None else check_integer(guide_horizon, "guide_horizon")
        actions = np.zeros((len(starts), guide_horizon), np.int64)
        actions[:, 0] = first
        score = np.minimum(score, _mean_returns(model, starts, actions, outcome, gamma=gamma, value=value,
                                                particles=particles, policy=guide, **stop))  # fmt: skip
    return score.reshape(len(obs), n_actions)


def imagine(model: Any, starts: np.ndarray, policy: Policy, n_actions: int, outcome: Outcome,
            rng: np.random.Generator, *, horizon: int = 150, low: np.ndarray | None = None,
            high: np.ndarray | None = None, branch: bool = True) -> Batch:  # fmt: skip
    """Imagined episodes: `policy` acting closed loop in `model` from `starts` (m, d), as a synthetic `Batch`.

    With an ensemble model (``predict_member``) each path follows one member, drawn from `rng`
    (trajectory sampling, as PETS does), so a path meets that member's mistakes, not the
    members' mean; otherwise the model's mean. A path stops where it enters a terminal set,
    before leaving ``[low, high]``, or after `horizon` steps (truncated: its last target
    bootstraps). With `branch`, every other action from every state a path visits adds a
    one-step episode (in the path's member; truncated unless it enters a terminal set): a path
    shows FQI one action per state, and a greedy policy over the fitted Q compares that
    action's value with the others', which without their transitions are guesses.
    """
    horizon = check_integer(horizon, "horizon")
    if not isinstance(branch, bool):
        raise TypeError(f"branch must be True or False, got {branch!r}")
    starts = np.asarray(starts, dtype=float)
    m = len(starts)
    members = rng.integers(0, _ensemble_size(model), m) if hasattr(model, "predict_member") else None
    actions = np.zeros((m, horizon), np.int64)
    actions[:, 0] = policy(starts)
    paths = simulate(model, starts, actions, outcome, tau=np.inf, low=low, high=high, members=members, policy=policy)
    batch = paths.to_batch()
    if not branch:
        return batch
    rows, steps = np.nonzero(np.arange(horizon)[None] < paths.length[:, None])
    visited, taken = paths.states[rows, steps], paths.actions[rows, steps]
    for a in range(n_actions):  # one step of `simulate`, with its stopping rules, from every visited state
        other = taken != a
        step = simulate(model, visited[other], np.full((int(other.sum()), 1), a), outcome, tau=np.inf, low=low,
                        high=high, members=None if members is None else members[rows[other]])  # fmt: skip
        batch = batch.append(step.to_batch())
    return batch

PLANNERS: dict[str, Callable[..., Batch]] = {"naive": naive_exploration, "shooting": random_shooting, "cem": cem}
