"""Update rules: small pure functions (batch, current Q) -> regression targets.

Every rule has the signature ``rule(batch, next_q, gamma, minimize) -> targets`` where
``next_q[i, a] = Q(next_obs[i], a)`` under the current Q-function and `minimize` says whether
the values are costs (CLS2's convention: the best action has the lowest value) or rewards.
``batch.cost`` holds the per-transition cost; with ``minimize=False`` the reward ``-cost``
is used. A ``terminal`` transition never bootstraps (its successor has value 0); a
``truncated`` one (time limit) does, like every other non-terminal transition.

Rules that need episode structure walk each episode's contiguous rows backwards; the batch
keeps episodes contiguous and in time order (`brl_mujoco.data.Batch`).

- `q_learning`: y_t = c_t + gamma * best_a Q(s_t+1, a)   (classic FQI; Ernst 2005, Riedmiller 2005)
- `q_batch`: the thesis's trajectory-based rule, backwards along each episode:
  y_T = c_T + gamma * best_a Q(s_T+1, a), and for t < T
  y_t = c_t + gamma * best(best_a Q(s_t+1, a), y_t+1).
  Why it is a sound backup: y_t+1 is the return actually obtained from s_t+1 by taking the
  recorded action a_t+1 and continuing the same way, i.e. a (sampled) value of *some* action
  at s_t+1; the Bellman optimality backup takes the best over actions at s_t+1, so taking the
  better of the bootstrapped estimate and this observed return stays an estimate of
  best_a Q*(s_t+1, a) while letting a good outcome reached at the end of an episode (the
  goal) reach its start in one iteration (Monte Carlo speed, TD bootstrapping, and
  off-policy: nothing assumes the behaviour policy was greedy). In deterministic tasks the
  observed return is achievable, so it only corrects over-estimates (for costs) of the
  fitted Q — which is what a Q fitted on episodes that never reached the goal holds when the
  goal is first reached; from an optimistic Q (e.g. 0 for costs) it reduces to Q-learning,
  and penalties propagate by bootstrapping as in Q-learning. In stochastic tasks the best of
  a noisy return and an estimate is optimistically biased, the price paid for the speed
  (the stochastic twins are there to show it).
- `n_step(n)`: y_t = sum_{k<m} gamma^k c_t+k + gamma^m best_a Q(s_t+m, a), m = min(n, steps
  left in the episode); no bootstrap when the episode ends in a terminal within the window.
  Uncorrected (off-policy bias for exploratory actions), as commonly used.
- `watkins_q_lambda(lam)`: the lambda-return, backwards,
  G_t = c_t + gamma * ((1 - lam) best_a Q(s_t+1, a) + lam * G_t+1) while a_t+1 is greedy under
  the current Q, and G_t = c_t + gamma * best_a Q(s_t+1, a) where a_t+1 was exploratory (the
  trace is cut, Watkins 1989).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol

import numpy as np

from brl_mujoco.data import Batch
from brl_mujoco.validation import check_integer

__all__ = ["UPDATE_RULES", "UpdateRule", "make_update_rule", "n_step", "q_batch", "q_learning", "watkins_q_lambda"]


class UpdateRule(Protocol):
    def __call__(self, batch: Batch, next_q: np.ndarray, gamma: float, minimize: bool) -> np.ndarray: ...


def _signal_and_best(batch: Batch, next_q: np.ndarray, minimize: bool) -> tuple[np.ndarray, np.ndarray]:
    """Per-step signal (cost or reward) and the best successor value (0 after a terminal)."""
    if next_q.shape != (len(batch), next_q.shape[1] if next_q.ndim == 2 else -1):
        raise ValueError(f"next_q must have shape ({len(batch)}, n_actions), got {next_q.shape}")
    if not np.all(np.isfinite(next_q)):
        raise ValueError("next_q holds non-finite values: the Q-function diverged")
    signal = batch.cost if minimize else -batch.cost
    best = next_q.min(axis=1) if minimize else next_q.max(axis=1)
    return signal, np.where(batch.terminal, 0.0, best)


def q_learning(batch: Batch, next_q: np.ndarray, gamma: float, minimize: bool) -> np.ndarray:
    """One-step Q-learning targets (classic FQI)."""
    signal, best = _signal_and_best(batch, next_q, minimize)
    return signal + gamma * best


def q_batch(batch: Batch, next_q: np.ndarray, gamma: float, minimize: bool) -> np.ndarray:
    """The thesis's Q-Batch targets: backwards along each episode, the better of the
    bootstrapped successor value and the return observed after it (module docstring)."""
    signal, best = _signal_and_best(batch, next_q, minimize)
    pick = np.minimum if minimize else np.maximum
    targets = np.empty(len(batch))
    for start, stop in zip(*batch.episode_bounds(), strict=True):
        following = best[stop - 1]  # last transition: plain bootstrap (0 if terminal)
        for t in range(stop - 1, start - 1, -1):
            if t < stop - 1:
                following = pick(best[t], targets[t + 1])
            targets[t] = signal[t] + gamma * following
    return targets


def n_step(n: int = 3) -> UpdateRule:
    """The n-step return rule (module docstring)."""
    n = check_integer(n, "n", context="n_step: ")

    def rule(batch: Batch, next_q: np.ndarray, gamma: float, minimize: bool) -> np.ndarray:
        signal, best = _signal_and_best(batch, next_q, minimize)
        targets = np.empty(len(batch))
        for start, stop in zip(*batch.episode_bounds(), strict=True):
            for t in range(start, stop):
                end = min(t + n, stop)  # rows t .. end-1 are summed, then bootstrap from end-1
                discounts = gamma ** np.arange(end - t)
                targets[t] = discounts @ signal[t:end] + gamma ** (end - t) * best[end - 1]
        return targets

    rule.__name__ = f"n_step({n})"
    return rule


def watkins_q_lambda(lam: float = 0.8) -> UpdateRule:
    """Watkins's Q(lambda) returns, cut at exploratory actions (module docstring)."""
    if isinstance(lam, bool) or not isinstance(lam, int | float) or not 0.0 <= lam <= 1.0:
        raise ValueError(f"watkins_q_lambda: lam must be a number in [0, 1], got {lam!r}")

    def rule(batch: Batch, next_q: np.ndarray, gamma: float, minimize: bool) -> np.ndarray:
        signal, best = _signal_and_best(batch, next_q, minimize)
        greedy = next_q.argmin(axis=1) if minimize else next_q.argmax(axis=1)
        targets = np.empty(len(batch))
        for start, stop in zip(*batch.episode_bounds(), strict=True):
            targets[stop - 1] = signal[stop - 1] + gamma * best[stop - 1]
            for t in range(stop - 2, start - 1, -1):
                if batch.action[t + 1] == greedy[t]:  # a_t+1 greedy under Q(s_t+1, .)
                    following = (1 - lam) * best[t] + lam * targets[t + 1]
                else:
                    following = best[t]
                targets[t] = signal[t] + gamma * following
        return targets

    rule.__name__ = f"watkins_q_lambda({lam})"
    return rule


UPDATE_RULES: dict[str, Callable[..., Any]] = {
    "q_learning": q_learning,
    "q_batch": q_batch,
    "n_step": n_step,
    "watkins_q_lambda": watkins_q_lambda,
}
_FACTORIES = {"n_step", "watkins_q_lambda"}


def make_update_rule(name: str, **params: Any) -> UpdateRule:
    """The update rule called `name`, with its parameters (``n`` for n_step, ``lam`` for Watkins)."""
    if name not in UPDATE_RULES:
        raise ValueError(f"unknown update rule {name!r}; allowed: {sorted(UPDATE_RULES)}")
    if name in _FACTORIES:
        try:
            return UPDATE_RULES[name](**params)
        except TypeError as e:
            raise ValueError(f"update rule {name!r}: bad parameters {params}: {e}") from None
    if params:
        raise ValueError(f"update rule {name!r} takes no parameters, got {sorted(params)}")
    return UPDATE_RULES[name]
