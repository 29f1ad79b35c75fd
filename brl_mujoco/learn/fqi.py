"""Fitted Q Iteration (Ernst 2005; with a neural regressor, NFQ: Riedmiller 2005).

Each iteration builds regression targets from the whole batch with the update rule, using
the current Q-function on the successor states, and fits a fresh `sklearn.base.clone` of the
regressor on all of it (full-batch refit). Any scikit-learn regressor plugs in.

Actions are discrete. They reach the regressor in one of two ways:

- ``action_encoding="input"``: one regressor over [state, action features] (NFQ's layout);
  the action features default to a one-hot code, or are given (e.g. the task's command
  values, as CLS2's 3-20-20-1 mountain-car net takes the force as its third input);
- ``action_encoding="per_action"``: one regressor per action over the state (CLS2's GP
  controller).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Literal

import numpy as np
from sklearn.base import clone

from brl_mujoco.data import Batch
from brl_mujoco.learn.update_rules import UpdateRule, q_learning

__all__ = ["FittedQIteration"]


class FittedQIteration:
    """Fitted Q Iteration over an episode-structured batch.

    Args:
        regressor: an unfitted scikit-learn regressor, cloned for every fit.
        n_actions: size of the discrete action set.
        objective: ``"cost"`` (values are costs to minimise, CLS2) or ``"reward"`` (maximise).
        update_rule: ``(batch, next_q, gamma, minimize) -> targets`` (see `update_rules`).
        gamma: discount factor in [0, 1].
        n_iterations: fitted-Q iterations per call to `fit` / `update`.
        action_encoding: ``"input"`` or ``"per_action"`` (module docstring).
        action_features: (n_actions, k) features of each action for ``"input"``; one-hot if None.
        hint_states: goal states for Riedmiller's hint-to-goal: passed, encoded with every
            action, as the regressor's ``hint_to_goal`` parameter (regressors that have one).
    """

    def __init__(self, regressor: Any, n_actions: int, *, objective: Literal["cost", "reward"],
                 update_rule: UpdateRule = q_learning, gamma: float = 0.95, n_iterations: int = 5,
                 action_encoding: Literal["input", "per_action"] = "input",
                 action_features: np.ndarray | None = None, hint_states: np.ndarray | None = None):  # fmt: skip
        if objective not in ("cost", "reward"):
            raise ValueError(f"objective must be 'cost' or 'reward', got {objective!r}")
        if action_encoding not in ("input", "per_action"):
            raise ValueError(f"action_encoding must be 'input' or 'per_action', got {action_encoding!r}")
        if isinstance(n_actions, bool) or not isinstance(n_actions, int | np.integer) or n_actions < 2:
            raise ValueError(f"n_actions must be an integer >= 2, got {n_actions!r}")
        if not (isinstance(gamma, int | float) and 0.0 <= gamma <= 1.0):
            raise ValueError(f"gamma must be a number in [0, 1], got {gamma!r}")
        if isinstance(n_iterations, bool) or not isinstance(n_iterations, int) or n_iterations < 1:
            raise ValueError(f"n_iterations must be an integer >= 1, got {n_iterations!r}")
        self.regressor = regressor
        self.n_actions = int(n_actions)
        self.objective = objective
        self.update_rule = update_rule
        self.gamma = float(gamma)
        self.n_iterations = n_iterations
        self.action_encoding = action_encoding
        features = np.eye(n_actions) if action_features is None else np.asarray(action_features, dtype=float)
        if features.ndim == 1:
            features = features[:, None]
        if features.shape[0] != n_actions:
            raise ValueError(f"action_features must have {n_actions} rows, got shape {features.shape}")
        self.action_features = features
        self.hint_states = None if hint_states is None else np.asarray(hint_states, dtype=float)
        self.regressors_: list[Any] | None = None  # fitted: one, or one per action
        self.losses_: list[float] = []  # mean squared Bellman residual after each iteration
        self.n_updates_ = 0

    @property
    def minimize(self) -> bool:
        return self.objective == "cost"

    def encode(self, obs: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """Regressor inputs [state, action features] for ``action_encoding="input"``."""
        return np.hstack([np.asarray(obs, dtype=float), self.action_features[actions]])

    # -- Q-function ---------------------------------------------------------------------------
    def q_values(self, obs: np.ndarray) -> np.ndarray:
        """Q(s, a) for every action, shape (m, n_actions); zeros before the first fit."""
        obs = np.asarray(obs, dtype=float)
        if obs.ndim != 2:
            raise ValueError(f"obs must be a 2-D array (m, n_features), got shape {obs.shape}")
        if self.regressors_ is None:
            return np.zeros((len(obs), self.n_actions))
        return self._predict(obs, return_std=False)[0]

    def q_std(self, obs: np.ndarray) -> np.ndarray | None:
        """Predictive standard deviation of Q(s, a) (GP regressors), or None."""
        if self.regressors_ is None or not _supports_std(self.regressors_[0]):
            return None
        return self._predict(np.asarray(obs, dtype=float), return_std=True)[1]

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return self.q_values(obs)

    def greedy_actions(self, obs: np.ndarray) -> np.ndarray:
        q = self.q_values(obs)
        return q.argmin(axis=1) if self.minimize else q.argmax(axis=1)

    def _predict(self, obs: np.ndarray, return_std: bool) -> tuple[np.ndarray, np.ndarray | None]:
        m = len(obs)
        if self.action_encoding == "input":
            actions = np.repeat(np.arange(self.n_actions)[None], m, axis=0).ravel()
            x = self.encode(np.repeat(obs, self.n_actions, axis=0), actions)
            out = self.regressors_[0].predict(x, return_std=True) if return_std else (self.regressors_[0].predict(x), None)
            q = np.asarray(out[0]).reshape(m, self.n_actions)
            std = None if out[1] is None else np.asarray(out[1]).reshape(m, self.n_actions)
            return q, std
        q, std = np.empty((m, self.n_actions)), np.empty((m, self.n_actions))
        for a, reg in enumerate(self.regressors_):
            if return_std:
                q[:, a], std[:, a] = reg.predict(obs, return_std=True)
            else:
                q[:, a] = reg.predict(obs)
        return q, (std if return_std else None)

    # -- fitting ------------------------------------------------------------------------------
    def fit(self, batch: Batch) -> FittedQIteration:
        """Start from Q = 0 and run `n_iterations` fitted-Q iterations on `batch`."""
        self.regressors_ = None
        self.losses_ = []
        self.n_updates_ = 0
        return self.update(batch)

    def update(self, batch: Batch, n_iterations: int | None = None,
               on_iteration: Callable[[int, float], None] | None = None) -> FittedQIteration:  # fmt: skip
        """Continue from the current Q-function for `n_iterations` more iterations (the
        growing-batch loop calls this after every episode); `on_iteration(i, loss)` is called
        after each (progress bars)."""
        if len(batch) == 0:
            raise ValueError("cannot fit a Q-function on an empty batch")
        if batch.obs.ndim != 2:
            raise ValueError(f"batch observations must be 2-D, got shape {batch.obs.shape}")
        if batch.action.max() >= self.n_actions or batch.action.min() < 0:
            raise ValueError(f"batch actions must lie in 0..{self.n_actions - 1}, got {np.unique(batch.action)}")
        obs = batch.obs.astype(float)
        for i in range(self.n_iterations if n_iterations is None else n_iterations):
            targets = self.update_rule(batch, self.q_values(batch.next_obs), self.gamma, self.minimize)
            self.regressors_ = self._fit_regressors(obs, batch.action, targets)
            fitted = self.q_values(obs)[np.arange(len(batch)), batch.action]
            self.losses_.append(float(np.mean((fitted - targets) ** 2)))
            self.n_updates_ += 1
            if on_iteration is not None:
                on_iteration(i, self.losses_[-1])
        return self

    def _fit_regressors(self, obs: np.ndarray, actions: np.ndarray, targets: np.ndarray) -> list[Any]:
        if self.action_encoding == "input":
            reg = clone(self.regressor)
            if self.hint_states is not None and "hint_to_goal" in reg.get_params():
                n = len(self.hint_states)
                hints = self.encode(np.repeat(self.hint_states, self.n_actions, axis=0),
                                    np.tile(np.arange(self.n_actions), n))  # fmt: skip
                reg.set_params(hint_to_goal=hints)
            return [reg.fit(self.encode(obs, actions), targets)]
        regs = []
        for a in range(self.n_actions):
            rows = actions == a
            if rows.sum() < 2:
                raise ValueError(f"action {a} occurs {int(rows.sum())} times in the batch; one regressor per "
                                 "action needs at least 2 samples of each (explore more or use action_encoding='input')")  # fmt: skip
            regs.append(clone(self.regressor).fit(obs[rows], targets[rows]))
        return regs


def _supports_std(regressor: Any) -> bool:
    import inspect

    try:
        return "return_std" in inspect.signature(regressor.predict).parameters
    except (TypeError, ValueError):
        return False
