"""Greedy and exploring policies over a Q-function, batched over many observations.

A policy is ``policy(obs (m, d), rng) -> actions (m,)`` (the collection API of
`brl_mujoco.data`); its Q-function is any ``q(obs) -> (m, n_actions)`` callable, such as a
fitted `FittedQIteration`. Values are costs by default (``minimize=True``, CLS2), where the
best action has the lowest Q; pass ``minimize=False`` for rewards. Equations are the thesis's
(section 2): greedy (2.14), epsilon-greedy (2.15), Boltzmann/softmax (2.16), UCB1 (2.17) and
GP optimism (2.18), each written here in cost form.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

__all__ = ["BoltzmannPolicy", "EpsilonGreedyPolicy", "GPOptimismPolicy", "GreedyPolicy", "StateActionCounts",
           "UCB1Policy"]  # fmt: skip

QFunction = Callable[[np.ndarray], np.ndarray]


def _best(q: np.ndarray, minimize: bool) -> np.ndarray:
    return q.argmin(axis=1) if minimize else q.argmax(axis=1)


def _checked_q(q_function: QFunction, obs: np.ndarray) -> np.ndarray:
    q = np.asarray(q_function(obs), dtype=float)
    if q.ndim != 2 or len(q) != len(obs):
        raise ValueError(f"the Q-function must return shape ({len(obs)}, n_actions), got {q.shape}")
    return q


class GreedyPolicy:
    """a = argbest_a Q(s, a) (eq. 2.14); ties go to the lowest action index."""

    def __init__(self, q_function: QFunction, *, minimize: bool = True):
        self.q_function, self.minimize = q_function, minimize

    def __call__(self, obs: np.ndarray, rng: np.random.Generator | None = None) -> np.ndarray:
        return _best(_checked_q(self.q_function, np.asarray(obs)), self.minimize)


class EpsilonGreedyPolicy:
    """Random action with probability epsilon, else greedy (eq. 2.15).

    `decay()` (called once per episode by the experiment loop) multiplies epsilon by
    `decay_rate`, never below `min_epsilon`.
    """

    def __init__(self, q_function: QFunction, epsilon: float, *, minimize: bool = True,
                 decay_rate: float = 1.0, min_epsilon: float = 0.0):  # fmt: skip
        for name, value in (("epsilon", epsilon), ("decay_rate", decay_rate), ("min_epsilon", min_epsilon)):
            if not (isinstance(value, int | float) and 0.0 <= value <= 1.0):
                raise ValueError(f"{name} must be a number in [0, 1], got {value!r}")
        self.q_function, self.minimize = q_function, minimize
        self.epsilon, self.decay_rate, self.min_epsilon = float(epsilon), float(decay_rate), float(min_epsilon)

    def decay(self) -> None:
        self.epsilon = max(self.min_epsilon, self.epsilon * self.decay_rate)

    def __call__(self, obs: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        q = _checked_q(self.q_function, np.asarray(obs))
        greedy = _best(q, self.minimize)
        explore = rng.random(len(q)) < self.epsilon
        return np.where(explore, rng.integers(0, q.shape[1], len(q)), greedy)


class BoltzmannPolicy:
    """P(a | s) proportional to exp(-Q(s, a) / temperature) for costs (eq. 2.16)."""

    def __init__(self, q_function: QFunction, temperature: float, *, minimize: bool = True):
        if not (isinstance(temperature, int | float) and temperature > 0):
            raise ValueError(f"temperature must be a positive number, got {temperature!r}")
        self.q_function, self.temperature, self.minimize = q_function, float(temperature), minimize

    def probabilities(self, obs: np.ndarray) -> np.ndarray:
        q = _checked_q(self.q_function, np.asarray(obs))
        logits = (-q if self.minimize else q) / self.temperature
        logits -= logits.max(axis=1, keepdims=True)  # stable softmax
        p = np.exp(logits)
        return p / p.sum(axis=1, keepdims=True)

    def __call__(self, obs: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        p = self.probabilities(obs)
        return (rng.random((len(p), 1)) > np.cumsum(p, axis=1)).sum(axis=1).clip(max=p.shape[1] - 1)


class StateActionCounts:
    """Visit counts N(s, a) on a regular grid over the observation box (for UCB1 and GP optimism).

    Args:
        low, high: the observation bounds; bins: cells per feature.
    """

    def __init__(self, low: np.ndarray, high: np.ndarray, n_actions: int, bins: int = 10):
        self.low, self.high = np.asarray(low, dtype=float), np.asarray(high, dtype=float)
        if self.low.shape != self.high.shape or not np.all(self.high > self.low):
            raise ValueError("StateActionCounts: low and high must have the same shape with high > low")
        self.bins, self.n_actions = int(bins), int(n_actions)
        self.table = np.zeros((self.bins ** len(self.low), self.n_actions))

    def _cells(self, obs: np.ndarray) -> np.ndarray:
        idx = ((np.asarray(obs) - self.low) / (self.high - self.low) * self.bins).astype(int).clip(0, self.bins - 1)
        return np.ravel_multi_index(idx.T, (self.bins,) * len(self.low))

    def add(self, obs: np.ndarray, actions: np.ndarray) -> None:
        np.add.at(self.table, (self._cells(obs), np.asarray(actions)), 1.0)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """N(s, a) for every action, shape (m, n_actions)."""
        return self.table[self._cells(obs)]


class UCB1Policy:
    """a = argmin_a Q(s, a) - c sqrt(ln N(s) / N(s, a)) in cost form (eq. 2.17); untried first."""

    def __init__(self, q_function: QFunction, counts: StateActionCounts, c: float = 1.0, *, minimize: bool = True):
        self.q_function, self.counts, self.c, self.minimize = q_function, counts, float(c), minimize

    def __call__(self, obs: np.ndarray, rng: np.random.Generator | None = None) -> np.ndarray:
        q = _checked_q(self.q_function, np.asarray(obs))
        n = self.counts(obs)
        total = n.sum(axis=1, keepdims=True)
        bonus = np.where(n > 0, self.c * np.sqrt(np.log(np.maximum(total, 1.0)) / np.maximum(n, 1.0)), np.inf)
        return _best(q - bonus if self.minimize else q + bonus, self.minimize)


class GPOptimismPolicy:
    """a = argmin_a Q_mu(s, a) - c Q_sigma(s, a) / N(s, a) in cost form (thesis eq. 2.18).

    Args:
        q_mean_std: ``obs -> (Q_mu (m, n_actions), Q_sigma (m, n_actions))``.
        counts: visit counts N(s, a); max(N, 1) is used so unvisited pairs get the full bonus.
    """

    def __init__(self, q_mean_std: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]], counts: StateActionCounts,
                 c: float = 1.0, *, minimize: bool = True):  # fmt: skip
        self.q_mean_std, self.counts, self.c, self.minimize = q_mean_std, counts, float(c), minimize

    def __call__(self, obs: np.ndarray, rng: np.random.Generator | None = None) -> np.ndarray:
        mu, sigma = (np.asarray(x, dtype=float) for x in self.q_mean_std(np.asarray(obs)))
        bonus = self.c * sigma / np.maximum(self.counts(obs), 1.0)
        return _best(mu - bonus if self.minimize else mu + bonus, self.minimize)
