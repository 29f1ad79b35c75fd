"""Deploy a new greedy policy only where a model learned from the batch rates it no worse.

A fresh-refit FQI changes its greedy policy after every update, and not always for the better:
the same batch and starting Q refitted from another weight initialisation gives another greedy
policy, and a policy that solved the task can be followed by one that no longer does.
`AcceptanceGatedFQI` keeps two Q-functions:

- the learner's own, which FQI continues from and the exploring policy acts on (so the batch
  grows as without the gate);
- the accepted one, which the greedy policy reads (evaluation, the saved policy).

After each update it fits a transition model on the batch's real transitions, rolls out both
greedy policies in it from the same validation start states, and accepts the new Q-function
only if its mean cost there is no higher than the accepted one's. An ensemble model rolls each
policy out in every member alone and takes the mean over members: each member is one plausible
dynamics, while the members' mean prediction is none, and a policy trained on imagined episodes
can exploit it where the members disagree (a path one member sends off an edge and another to
the goal looks safe in their mean, so the mean model can rate a worse policy better).
With ``quorum`` q the new one must also be no worse in at least a fraction q of the members
(ME-TRPO's policy validation, Kurutach et al. 2018, with q = 0.7), so that one member's low
score cannot carry the mean.
Costs, terminal and failure sets come from the task (`PathOutcome`), never learned. This is safe
policy improvement over the accepted policy as baseline (in the spirit of Thomas, Theocharous
and Ghavamzadeh 2015), with a learned model's rollouts as the estimate and no confidence bound:
where the model is wrong the gate is too. The validation starts are the caller's (`StartSampler`):
drawn from what the learner knows, or from the distribution the policy is evaluated on, never the
evaluation's own start states.
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from typing import Any

import numpy as np
from sklearn.base import clone

from brl_mujoco.data import Batch
from brl_mujoco.learn.fqi import FittedQIteration
from brl_mujoco.validation import check_integer

__all__ = ["AcceptanceGatedFQI", "PathOutcome", "rollout_cost"]

PathOutcome = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray]]
"""``outcome(next_states (m, d)) -> (step cost (m,), terminal (m,) bool, failed (m,) bool)`` from the task."""
StartSampler = Callable[[Batch, np.random.Generator], np.ndarray]
"""``starts(batch, rng) -> (n, d)`` validation start states (from the batch, or the evaluation's distribution)."""


def rollout_cost(model: Any, starts: np.ndarray, policy: Callable[[np.ndarray], np.ndarray], outcome: PathOutcome,
                 *, horizon: int, failure_cost: float, low: np.ndarray | None = None,
                 high: np.ndarray | None = None, members: np.ndarray | None = None) -> np.ndarray:  # fmt: skip
    """The cost of `policy` (obs (m, d) -> actions (m,)) from each start, rolled out in `model`'s mean,
    or with `members` (m,) ints, from start i in ensemble member ``members[i]`` alone
    (``model.predict_member``, as `brl_mujoco.learn.planners.simulate`'s ``members``).

    A path's cost is the sum of its step costs until it enters a terminal set or `horizon` steps
    have passed, or `failure_cost` if it failed: entered a failure set, or left ``[low, high]``
    (the observation box, past which the model extrapolates without data) or predicted a
    non-finite state. This is `brl_mujoco.evaluate.Evaluator`'s test cost, in the model.
    """
    states = np.array(starts, dtype=float)
    if states.ndim != 2:
        raise ValueError(f"starts must be a 2-D array (m, n_features), got shape {states.shape}")
    if (low is None) != (high is None):
        raise ValueError("give both low and high (the observation box) or neither")
    horizon = check_integer(horizon, "horizon")
    if members is not None:
        if not hasattr(model, "predict_member"):
            raise TypeError(f"members needs an ensemble model with predict_member, got {type(model).__name__}")
        members = np.asarray(members)
    m = len(states)
    cost, failed, active = np.zeros(m), np.zeros(m, bool), np.ones(m, bool)
    for _ in range(horizon):
        rows = np.flatnonzero(active)
        if len(rows) == 0:
            break
        actions = np.asarray(policy(states[rows]), dtype=np.int64)
        if members is None:
            mean, _ = model.predict(states[rows], actions)
        else:
            mean = model.predict_member(states[rows], actions, members[rows])
        step, terminal, fail = (np.asarray(x) for x in outcome(mean))
        fail = fail | ~np.all(np.isfinite(mean), axis=1)
        if low is not None:
            fail |= ~terminal & ~np.all((mean >= low) & (mean <= high), axis=1)
        cost[rows] += step
        failed[rows] |= fail
        states[rows] = mean
        active[rows[terminal | fail]] = False
    return np.where(failed, float(failure_cost), cost)


class AcceptanceGatedFQI:
    """A `FittedQIteration` whose greedy policy changes only when a learned model rates the change no worse.

    Args:
        fqi: the learner (objective ``"cost"``); it updates as without the gate.
        model: an unfitted transition model (`brl_mujoco.learn.models`), cloned for every update.
        outcome: the task's step costs and terminal and failure sets (`PathOutcome`).
        starts: the validation start states of an update (`StartSampler`), called with the batch
            and a generator seeded from `random_state` and the update count.
        horizon, failure_cost: the rollouts' length and a failed path's cost (`rollout_cost`).
        observation_low, observation_high: the task's observation box (`rollout_cost`'s ``low``, ``high``).
        random_state: seed of the validation starts.
        quorum: with an ensemble model, the fraction of members (in (0, 1]) that must rate the new
            policy no worse, besides their mean; None: the mean alone.

    Attributes:
        regressors_: the accepted Q-function's regressors (what the greedy policy reads and a
            snapshot saves); None before the first update.
        model_: the transition model fitted at the last update.
        scores_: per update, the mean rollout cost of the new and of the accepted policy
            (``inf`` for the accepted one at the first update), both in that update's model
            (an ensemble's: the mean over its members, each rolled out alone); read from `member_scores_`.
        accepted_: per update, whether the new Q-function was accepted.
        member_scores_: per update, the (new, accepted) mean rollout cost in each member (one
            entry for a model without members).
    """

    def __init__(self, fqi: FittedQIteration, model: Any, outcome: PathOutcome, starts: StartSampler, *,
                 horizon: int, failure_cost: float, observation_low: np.ndarray | None = None,
                 observation_high: np.ndarray | None = None, random_state: int | None = None,
                 quorum: float | None = None):  # fmt: skip
        if not isinstance(fqi, FittedQIteration):
            raise TypeError(f"the acceptance gate wraps a FittedQIteration, got {type(fqi).__name__}")
        if not fqi.minimize:
            raise ValueError("the acceptance gate compares the task's costs: it needs an FQI with objective='cost'")
        if not (callable(outcome) and callable(starts)):
            raise TypeError("outcome and starts must be callables (see PathOutcome and StartSampler)")
        self.fqi, self.model, self.outcome, self.starts = fqi, model, outcome, starts
        self.horizon = check_integer(horizon, "horizon")
        self.failure_cost = float(failure_cost)
        self.observation_low = None if observation_low is None else np.asarray(observation_low, dtype=float)
        self.observation_high = None if observation_high is None else np.asarray(observation_high, dtype=float)
        self.random_state = random_state
        if quorum is not None:
            if not hasattr(model, "predict_member"):
                raise ValueError(f"quorum needs an ensemble model (one with members), got {type(model).__name__}")
            if isinstance(quorum, bool) or not isinstance(quorum, int | float) or not 0 < quorum <= 1:
                raise ValueError(f"quorum must be a fraction of the members in (0, 1] (or None), got {quorum!r}")
        self.quorum = quorum
        self._accepted = copy.copy(fqi)  # reads the accepted regressors with the learner's encoding
        self.model_: Any = None
        self.accepted_: list[bool] = []
        self.member_scores_: list[tuple[np.ndarray, np.ndarray]] = []

    def __getattr__(self, name: str) -> Any:  # losses_, n_updates_, n_actions, ... of the learner
        if name in ("fqi", "_accepted"):  # not set yet (e.g. during copy): no recursion
            raise AttributeError(name)
        return getattr(self.fqi, name)

    @property
    def regressors_(self) -> list[Any] | None:
        return self._accepted.regressors_

    @property
    def scores_(self) -> list[tuple[float, float]]:
        return [(float(new.mean()), float(old.mean())) for new, old in self.member_scores_]

    def q_values(self, obs: np.ndarray) -> np.ndarray:
        """The accepted Q-function (zeros before the first update)."""
        return self._accepted.q_values(obs)

    def exploring_q_values(self, obs: np.ndarray) -> np.ndarray:
        """The learner's own, latest Q-function: what the exploring policies act on."""
        return self.fqi.q_values(obs)

    def q_std(self, obs: np.ndarray) -> np.ndarray | None:
        return self._accepted.q_std(obs)

    def greedy_actions(self, obs: np.ndarray) -> np.ndarray:
        return self._accepted.greedy_actions(obs)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return self.q_values(obs)

    def reset(self) -> AcceptanceGatedFQI:
        """Forget both Q-functions and the gate's history: Q = 0, nothing accepted."""
        self.fqi.reset()
        self._accepted.regressors_, self.accepted_, self.member_scores_ = None, [], []
        return self

    def fit(self, batch: Batch) -> AcceptanceGatedFQI:
        """Start from Q = 0, with nothing accepted and no history, and update on `batch`."""
        return self.reset().update(batch)

    def update(self, batch: Batch, n_iterations: int | None = None,
               on_iteration: Callable[[int, float], None] | None = None) -> AcceptanceGatedFQI:  # fmt: skip
        """Update the learner, then accept its new Q-function if the model rates it no worse (and, with a
        `quorum`, enough of its members do)."""
        self.fqi.update(batch, n_iterations, on_iteration)
        real = batch.real()
        self.model_ = clone(self.model).fit(real.obs, real.action, real.next_obs)
        seed = None if self.random_state is None else [self.random_state, self.fqi.n_updates_]
        starts = np.asarray(self.starts(batch, np.random.default_rng(seed)), dtype=float)
        new = self._score(self.fqi.greedy_actions, starts)
        first = self._accepted.regressors_ is None
        old = np.full_like(new, np.inf) if first else self._score(self._accepted.greedy_actions, starts)
        self.member_scores_.append((new, old))
        # the tolerance: a quorum such as 0.6 of 5 members is met by 3 of them despite rounding
        accept = new.mean() <= old.mean() and (self.quorum is None or np.mean(new <= old) >= self.quorum - 1e-9)
        self.accepted_.append(bool(accept))
        if self.accepted_[-1]:  # a fit replaces regressors, never changes one: sharing the list is safe
            self._accepted.regressors_ = list(self.fqi.regressors_)
        return self

    def _score(self, policy: Callable[[np.ndarray], np.ndarray], starts: np.ndarray) -> np.ndarray:
        """The policy's mean rollout cost from `starts` in each member of the model (one entry without members)."""
        members, k = None, 1
        if hasattr(self.model_, "predict_member"):  # every start in every member, one batched rollout
            k = self.model_.n_members
            starts, members = np.tile(starts, (k, 1)), np.repeat(np.arange(k), len(starts))
        costs = rollout_cost(self.model_, starts, policy, self.outcome, horizon=self.horizon,
                             failure_cost=self.failure_cost, low=self.observation_low,
                             high=self.observation_high, members=members)  # fmt: skip
        return costs.reshape(k, -1).mean(axis=1)
