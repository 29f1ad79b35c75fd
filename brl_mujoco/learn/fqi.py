"""Fitted Q Iteration (Ernst 2005; with a neural regressor, NFQ: Riedmiller 2005).

Each iteration builds regression targets from the whole batch with the update rule, using
the current Q-function on the successor states, and fits a fresh `sklearn.base.clone` of the
regressor on all of it (full-batch refit). Any scikit-learn regressor plugs in.

Actions are discrete. They reach the regressor in one of two ways:

- ``action_encoding="input"``: one regressor over [state, action features] (NFQ's layout);
  the action features default to a one-hot code, or are given (e.g. the task's command
  values, as CLS2's 3-20-20-1 mountain-car net takes the force as its third input);
- ``action_encoding="per_action"``: one regressor per action over the state (CLS2's GP
  controller). The actions' fits are independent: a regressor class with a ``fit_many(estimators,
  Xs, ys)`` (`brl_mujoco.learn.neural.NeuralQRegressor`) fits them together, with the numbers of
  fitting each alone. An action with fewer than two samples in the batch gets no fit: it is valued
  past every target (at the worst value bound, else the worst target plus the targets' spread) until it has them.

The iterations of one `FittedQIteration.update` run inside `brl_mujoco.learn.gp.reuse_factorisations`:
a GP regressor (`brl_mujoco.learn.gp.CachedGaussianProcessRegressor`, and the regions of a local GP)
fitted on the same inputs as at the iteration before reuses its Cholesky factor, and its predictions
on the same states their cross-kernel, with the same bits as fitting from scratch.

With ``averaged_fits=k > 1`` the Q-function is the mean of the last k fits, for the targets as
well as the policy (Averaged-DQN, Anschel, Baram and Shimkin 2017). A fresh refit is a noisy
estimate of the backup; now and then a neural fit goes wrong everywhere, and a greedy policy read
off it alone fails from every start, late in a run too. Averaging divides the noise's variance
by about k, at the price of slower propagation: each average carries k - 1 older, less propagated fits.
The k fits are not independent (each iteration's targets come from the average of the fits before),
so they are made one per iteration.

With ``value_bounds=(low, high)`` the successor values are clipped into the interval every true
value lies in (for a task's costs, `brl_mujoco.envs.task_maths.cost_to_go_bounds`) before the update
rule sees them. A fitted Q can extrapolate past it (a cost-to-go below 0), and the rules that take
the best of several values pick those errors first: Q-Batch's best of the bootstrapped value and
the observed return carries one along a whole episode in one iteration. The policy reads the
unclipped Q, so clipping creates no ties between actions.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Literal

import numpy as np
from sklearn.base import clone
from sklearn.dummy import DummyRegressor
from sklearn.ensemble import ExtraTreesRegressor, RandomForestRegressor

from brl_mujoco.data import Batch
from brl_mujoco.learn.gp import reuse_factorisations
from brl_mujoco.learn.update_rules import UpdateRule, q_learning
from brl_mujoco.validation import check_integer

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
        hint_states: states of known cost to go for Riedmiller's hint-to-goal: passed, encoded
            with every action, as the regressor's ``hint_to_goal`` parameter where it has one
            (the neural regressor, ``"input"`` encoding), else appended to every fit's rows with
            every action (Extra-Trees, GPs).
        hint_targets: each hint state's cost to go (its ``hint_target``, repeated for every
            action); None: 0 for all, as for goal states.
        averaged_fits: how many of the latest fits the Q-function averages (module docstring).
        value_bounds: ``(low, high)`` the successor values are clipped into before the update
            rule (module docstring); None: no clipping.

    Attributes:
        regressors_: the fitted regressors of the last `averaged_fits` fits, oldest first, each
            fit one regressor (``"input"``) or one per action (``"per_action"``); a flat list, so
            that it saves and loads as one. None before the first fit.
        initial_value_: Q(s, a) while there is no fit: 0, or the value of the last `restart`.
    """

    def __init__(self, regressor: Any, n_actions: int, *, objective: Literal["cost", "reward"],
                 update_rule: UpdateRule = q_learning, gamma: float = 0.95, n_iterations: int = 5,
                 action_encoding: Literal["input", "per_action"] = "input",
                 action_features: np.ndarray | None = None, hint_states: np.ndarray | None = None,
                 hint_targets: np.ndarray | None = None, averaged_fits: int = 1,
                 value_bounds: tuple[float, float] | None = None):  # fmt: skip
        if objective not in ("cost", "reward"):
            raise ValueError(f"objective must be 'cost' or 'reward', got {objective!r}")
        if action_encoding not in ("input", "per_action"):
            raise ValueError(f"action_encoding must be 'input' or 'per_action', got {action_encoding!r}")
        n_actions = check_integer(n_actions, "n_actions", 2)
        if not (isinstance(gamma, int | float) and 0.0 <= gamma <= 1.0):
            raise ValueError(f"gamma must be a number in [0, 1], got {gamma!r}")
        n_iterations = check_integer(n_iterations, "n_iterations")
        averaged_fits = check_integer(averaged_fits, "averaged_fits")
        if value_bounds is not None:
            value_bounds = _check_bounds(value_bounds)
        self.regressor = regressor
        self.n_actions = n_actions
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
        self.hint_targets = None if hint_targets is None else np.asarray(hint_targets, dtype=float)
        if self.hint_targets is not None and (self.hint_states is None
                                              or self.hint_targets.shape != self.hint_states.shape[:1]):
            raise ValueError(f"hint_targets must give one cost to go per hint state "
                             f"({0 if self.hint_states is None else len(self.hint_states)}), "
                             f"got shape {self.hint_targets.shape}")  # fmt: skip
        self.averaged_fits = averaged_fits
        self.value_bounds = value_bounds
        self.regressors_: list[Any] | None = None
        self.initial_value_ = 0.0
        self.losses_: list[float] = []  # mean squared Bellman residual after each iteration
        self.n_updates_ = 0

    @property
    def minimize(self) -> bool:
        return self.objective == "cost"

    @property
    def regressors_per_fit(self) -> int:
        """Regressors one fit makes: 1 (``"input"``) or one per action."""
        return 1 if self.action_encoding == "input" else self.n_actions

    def encode(self, obs: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """Regressor inputs [state, action features] for ``action_encoding="input"``."""
        return np.hstack([np.asarray(obs, dtype=float), self.action_features[actions]])

    # -- Q-function ---------------------------------------------------------------------------
    def q_values(self, obs: np.ndarray) -> np.ndarray:
        """Q(s, a) for every action, shape (m, n_actions); `initial_value_` (0) before the first fit."""
        obs = np.asarray(obs, dtype=float)
        if obs.ndim != 2:
            raise ValueError(f"obs must be a 2-D array (m, n_features), got shape {obs.shape}")
        if self.regressors_ is None:
            return np.full((len(obs), self.n_actions), self.initial_value_)
        return self._predict(obs, return_std=False)[0]

    def q_std(self, obs: np.ndarray) -> np.ndarray | None:
        """Predictive standard deviation of Q(s, a) (GP regressors; with `averaged_fits`, the fits'
        mean), or None."""
        if self.regressors_ is None or not _supports_std(self.regressors_[0]):
            return None
        return self._predict(np.asarray(obs, dtype=float), return_std=True)[1]

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return self.q_values(obs)

    def greedy_actions(self, obs: np.ndarray) -> np.ndarray:
        q = self.q_values(obs)
        return q.argmin(axis=1) if self.minimize else q.argmax(axis=1)

    def _predict(self, obs: np.ndarray, return_std: bool) -> tuple[np.ndarray, np.ndarray | None]:
        """Q (and its std) averaged over the fits in `regressors_`."""
        per_fit = self.regressors_per_fit
        fits = [self.regressors_[i : i + per_fit] for i in range(0, len(self.regressors_), per_fit)]
        if len(fits) == 1:
            return self._predict_fit(fits[0], obs, return_std)
        outs = [self._predict_fit(regs, obs, return_std) for regs in fits]
        q = np.mean([q for q, _ in outs], axis=0)
        return q, (np.mean([std for _, std in outs], axis=0) if return_std else None)

    def _predict_fit(
        self, regressors: list[Any], obs: np.ndarray, return_std: bool
    ) -> tuple[np.ndarray, np.ndarray | None]:
        m = len(obs)
        if self.action_encoding == "input":
            actions = np.repeat(np.arange(self.n_actions)[None], m, axis=0).ravel()
            x = self.encode(np.repeat(obs, self.n_actions, axis=0), actions)
            out = regressors[0].predict(x, return_std=True) if return_std else (_predict_mean(regressors[0], x), None)
            q = np.asarray(out[0]).reshape(m, self.n_actions)
            std = None if out[1] is None else np.asarray(out[1]).reshape(m, self.n_actions)
            return q, std
        q, std = np.empty((m, self.n_actions)), np.empty((m, self.n_actions))
        for a, reg in enumerate(regressors):
            if return_std:
                q[:, a], std[:, a] = reg.predict(obs, return_std=True)
            else:
                q[:, a] = _predict_mean(reg, obs)
        return q, (std if return_std else None)

    # -- fitting ------------------------------------------------------------------------------
    def reset(self) -> FittedQIteration:
        """Forget the fitted Q-function and its history: Q = 0, as before the first update."""
        self.regressors_ = None
        self.initial_value_ = 0.0
        self.losses_ = []
        self.n_updates_ = 0
        return self

    def restart(self, value: float) -> FittedQIteration:
        """Drop the fitted Q-function but keep its history (`losses_`, `n_updates_`): Q = `value`
        everywhere until the next fit. From a pessimistic `value` (an upper bound of the cost to
        go), Q-Batch's targets take the episodes' observed returns at once (module docstring of
        `update_rules`), where a Q below them would keep its own optimism."""
        if isinstance(value, bool) or not (isinstance(value, int | float) and np.isfinite(value)):
            raise ValueError(f"restart: value must be a finite number, got {value!r}")
        self.regressors_ = None
        self.initial_value_ = float(value)
        return self

    def fit(self, batch: Batch) -> FittedQIteration:
        """Start from Q = 0 and run `n_iterations` fitted-Q iterations on `batch`."""
        return self.reset().update(batch)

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
        if self.hint_states is not None and self.hint_states.shape[1:] != batch.obs.shape[1:]:
            raise ValueError(f"hint_states must have the batch's {batch.obs.shape[1]} state features per row, "
                             f"got shape {self.hint_states.shape}")  # fmt: skip
        obs = batch.obs.astype(float)
        # The iterations fit the same inputs and query the same states, only the targets change:
        # GP regressors reuse their factorisations and cross-kernels across them (exactly).
        with reuse_factorisations():
            for i in range(self.n_iterations if n_iterations is None else n_iterations):
                next_q = self.q_values(batch.next_obs)
                if self.value_bounds is not None:
                    next_q = np.clip(next_q, *self.value_bounds)
                targets = self.update_rule(batch, next_q, self.gamma, self.minimize)
                keep = (self.averaged_fits - 1) * self.regressors_per_fit  # regressors of the older fits kept
                older = self.regressors_[-keep:] if keep and self.regressors_ is not None else []
                self.regressors_ = older + self._fit_regressors(obs, batch.action, targets)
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
                if self.hint_targets is not None:
                    reg.set_params(hint_target=np.repeat(self.hint_targets, self.n_actions))
            else:
                obs, actions, targets = self._with_hint_rows(obs, actions, targets)
            return [reg.fit(self.encode(obs, actions), targets)]
        obs, actions, targets = self._with_hint_rows(obs, actions, targets)
        rows = [actions == a for a in range(self.n_actions)]
        fitted = [a for a, own in enumerate(rows) if own.sum() >= 2]
        regs = [clone(self.regressor) for _ in fitted]
        fit_many = getattr(type(self.regressor), "fit_many", None)
        if fitted and callable(fit_many):  # the actions' independent fits in one go (NeuralQRegressor.fit_many)
            regs = list(fit_many(regs, [obs[rows[a]] for a in fitted], [targets[rows[a]] for a in fitted]))
        else:
            regs = [reg.fit(obs[rows[a]], targets[rows[a]]) for reg, a in zip(regs, fitted, strict=True)]
        by_action = dict(zip(fitted, regs, strict=True))
        # An action tried fewer than twice has no fit: it is valued past every target, at the worst value bound or the
        # worst target plus the targets' spread, so the greedy policy leaves it to exploration until it has data (a
        # task with many actions, e.g. the robot's, seldom tries every one in its first episodes; a first episode
        # that fails at once may leave no action with two samples, and then Q is flat until the next episodes).
        spread = float(np.ptp(targets)) or 1.0
        worst = (self.value_bounds[1 if self.minimize else 0] if self.value_bounds is not None
                 else float(targets.max() + spread if self.minimize else targets.min() - spread))  # fmt: skip
        untried = DummyRegressor(strategy="constant", constant=worst)
        return [by_action[a] if a in by_action else clone(untried).fit(obs[:1], targets[:1]) for a in range(self.n_actions)]


    def _with_hint_rows(self, obs: np.ndarray, actions: np.ndarray,
                        targets: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
        """The fit's rows plus each hint state with every action at its known cost to go, for
        regressors without a ``hint_to_goal`` parameter of their own (Extra-Trees, GPs)."""
        if self.hint_states is None:
            return obs, actions, targets
        n = len(self.hint_states)
        values = np.zeros(n) if self.hint_targets is None else self.hint_targets
        return (np.vstack([obs, np.repeat(self.hint_states, self.n_actions, axis=0)]),
                np.concatenate([actions, np.tile(np.arange(self.n_actions), n)]),
                np.concatenate([targets, np.repeat(values, self.n_actions)]))  # fmt: skip


def _check_bounds(bounds: Any) -> tuple[float, float]:
    """``(low, high)``: two finite numbers, low < high."""
    try:
        low, high = (float(b) for b in bounds)
    except (TypeError, ValueError):
        raise ValueError(f"value_bounds must be two numbers (low, high), got {bounds!r}") from None
    if not (np.isfinite(low) and np.isfinite(high) and low < high):
        raise ValueError(f"value_bounds must be finite with low < high, got {bounds!r}")
    return low, high


def _supports_std(regressor: Any) -> bool:
    import inspect

    try:
        return "return_std" in inspect.signature(regressor.predict).parameters
    except (TypeError, ValueError):
        return False


def _predict_mean(regressor: Any, x: np.ndarray) -> np.ndarray:
    """``regressor.predict(x)``, with a scikit-learn forest's trees (Extra-Trees, random forest) summed
    in a plain loop.

    A forest's `predict` hands each tree to joblib even with ``n_jobs=1``, and that per-tree set-up
    (config context, warning filters) is paid again on every call, of which FQI and its evaluations
    make many on a few thousand rows each; the loop skips it. The loop adds the
    same trees in the same order into the same float64 sum, so the values are bit-identical
    (tested). Forests that run in parallel, have several outputs or get non-finite inputs take
    scikit-learn's own path.
    """
    # The exact classes: a subclass may predict otherwise.
    if (type(regressor) not in (ExtraTreesRegressor, RandomForestRegressor) or regressor.n_jobs not in (None, 1)
            or getattr(regressor, "n_outputs_", None) != 1):
        return regressor.predict(x)
    x32 = np.ascontiguousarray(x, dtype=np.float32)  # the trees' dtype, as the forest converts
    if not np.isfinite(x32).all():
        return regressor.predict(x)
    total = np.zeros(len(x32))
    for tree in regressor.estimators_:
        total += tree.predict(x32, check_input=False)
    return total / len(regressor.estimators_)
