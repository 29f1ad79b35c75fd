"""Transition models for model learning and planning FQI (thesis Alg. 10).

A transition model maps (state features, discrete action) to the next state features. Every
model here shares one contract, scikit-learn style:

- ``fit(obs, actions, next_obs) -> self`` on arrays ``(n, d)``, ``(n,)`` ints, ``(n, d)``;
- ``predict(obs, actions) -> (mean, std)``: the predicted next state ``(m, d)`` (periodic
  features wrapped to [-pi, pi)) and its predictive standard deviation ``(m, d)`` in state units;
- ``normalized_std(std) -> (m,)``: the largest per-output std in units of the training deltas'
  std, so 1 means "as uncertain as knowing nothing about the step" (planners stop there).

What is learned is the change ``delta = next_obs - obs``, wrapped for periodic features (an
angle crossing +-pi changes by a small step, not by 2 pi), standardised per output. Inputs are
the state (periodic features as (sin, cos), the others standardised by the training data) and
the action's features (one-hot by default, or the
task's command values). Costs and terminal sets are never learned: they come from the task.

- `GPTransitionModel`: one `GaussianProcessRegressor` per output (ARD RBF + noise, marginal
  likelihood), or one `LocalGPRegressor` per output once the batch outgrows ``max_exact``.
- `brl_mujoco.learn.ensemble.EnsembleTransitionModel`: a seeded torch ensemble of MLPs, mean and
  spread over members (the fast alternative; torch is imported only there).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from sklearn.base import BaseEstimator, clone
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import RBF, ConstantKernel, Kernel, WhiteKernel
from threadpoolctl import threadpool_limits

__all__ = ["DeltaModel", "GPTransitionModel", "wrap_angle"]


def wrap_angle(x: np.ndarray) -> np.ndarray:
    """Angles wrapped into [-pi, pi)."""
    return (np.asarray(x) + np.pi) % (2 * np.pi) - np.pi


class DeltaModel(BaseEstimator):
    """Shared input/output encoding of the delta models (not used on its own).

    Args:
        periodic: bool per state feature, True for angles (wrapped deltas, (sin, cos) inputs);
            None: no periodic feature.
        action_features: ``(n_actions, k)`` features of each action (e.g. the task's commands);
            None: one-hot over ``n_actions``.
        n_actions: size of the action set when `action_features` is None.
    """

    def __init__(self, periodic: Any = None, action_features: Any = None, n_actions: int | None = None):
        self.periodic = periodic
        self.action_features = action_features
        self.n_actions = n_actions

    # -- encoding -------------------------------------------------------------------------------
    def _setup(self, obs: np.ndarray, actions: np.ndarray) -> None:
        d = obs.shape[1]
        self.periodic_ = np.zeros(d, bool) if self.periodic is None else np.asarray(self.periodic, bool).copy()
        if self.periodic_.shape != (d,):
            raise ValueError(f"periodic must have one flag per state feature ({d}), got shape {self.periodic_.shape}")
        if self.action_features is not None:
            feats = np.asarray(self.action_features, dtype=float)
            self.action_features_ = feats[:, None] if feats.ndim == 1 else feats
        else:
            n = self.n_actions if self.n_actions is not None else int(actions.max()) + 1
            self.action_features_ = np.eye(max(int(n), 2))
        # Data standardisation, not the observation bounds: the bounds are often far wider than
        # the visited region (cart velocity +-10 m/s, visited +-1), which squeezes the inputs and
        # pins the GP length scales at their lower bound.
        spread = obs.std(axis=0)
        self.input_offset_ = obs.mean(axis=0)
        self.input_scale_ = np.where(spread > 1e-12, spread, 1.0)
        a = self.action_features_
        self.action_offset_ = 0.5 * (a.max(axis=0) + a.min(axis=0))
        self.action_scale_ = np.where(np.ptp(a, axis=0) > 0, 0.5 * np.ptp(a, axis=0), 1.0)

    def _check(self, obs: Any, actions: Any) -> tuple[np.ndarray, np.ndarray]:
        obs = np.asarray(obs, dtype=float)
        actions = np.asarray(actions)
        if obs.ndim != 2 or actions.shape != (obs.shape[0],):
            raise ValueError(f"expected obs (n, d) and actions (n,), got shapes {obs.shape} and {actions.shape}")
        if actions.dtype.kind not in "iu":
            raise TypeError(f"actions must be integers (indices into the action set), got dtype {actions.dtype}")
        if not np.all(np.isfinite(obs)):
            raise ValueError("obs must be finite")
        return obs, actions.astype(np.int64)

    def encode(self, obs: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """Model inputs for states `obs` and action indices `actions` (fitted encoding)."""
        if actions.size and (actions.min() < 0 or actions.max() >= len(self.action_features_)):
            raise ValueError(f"actions must lie in 0..{len(self.action_features_) - 1}")
        p = self.periodic_
        parts = [((obs - self.input_offset_) / self.input_scale_)[:, ~p]]
        if p.any():
            parts += [np.sin(obs[:, p]), np.cos(obs[:, p])]
        parts.append((self.action_features_[actions] - self.action_offset_) / self.action_scale_)
        return np.hstack(parts)

    def deltas(self, obs: np.ndarray, next_obs: np.ndarray) -> np.ndarray:
        """The change from `obs` to `next_obs`, wrapped where periodic."""
        delta = next_obs - obs
        return np.where(self.periodic_, wrap_angle(delta), delta)

    def _targets(self, obs: np.ndarray, actions: np.ndarray, next_obs: Any) -> tuple[np.ndarray, np.ndarray]:
        """Fit the encoding; return (inputs, standardised deltas)."""
        next_obs = np.asarray(next_obs, dtype=float)
        if next_obs.shape != obs.shape:
            raise ValueError(f"next_obs must have the shape of obs {obs.shape}, got {next_obs.shape}")
        if not np.all(np.isfinite(next_obs)):
            raise ValueError("next_obs must be finite")
        if len(obs) < 2:
            raise ValueError(f"need at least 2 transitions to fit a model, got {len(obs)}")
        self._setup(obs, actions)
        delta = self.deltas(obs, next_obs)
        self.delta_mean_ = delta.mean(axis=0)
        spread = delta.std(axis=0)
        self.delta_scale_ = np.where(spread > 1e-9, spread, 1.0)
        self.n_features_in_ = obs.shape[1]
        return self.encode(obs, actions), (delta - self.delta_mean_) / self.delta_scale_

    def _next(self, obs: np.ndarray, z_mean: np.ndarray, z_std: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(next-state mean, std) from standardised delta mean and std."""
        nxt = obs + self.delta_mean_ + z_mean * self.delta_scale_
        return np.where(self.periodic_, wrap_angle(nxt), nxt), z_std * self.delta_scale_

    def normalized_std(self, std: np.ndarray) -> np.ndarray:
        """Largest per-output std in units of the training deltas' std, shape (m,)."""
        return (np.asarray(std) / self.delta_scale_).max(axis=1)

    def _predict_z(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        raise NotImplementedError

    def predict(self, obs: Any, actions: Any) -> tuple[np.ndarray, np.ndarray]:
        """Predicted next states and their std, both (m, d) (module docstring)."""
        if not hasattr(self, "delta_scale_"):
            raise RuntimeError(f"{type(self).__name__} is not fitted; call fit(obs, actions, next_obs) first")
        obs, actions = self._check(obs, actions)
        if obs.shape[1] != self.n_features_in_:
            raise ValueError(f"obs has {obs.shape[1]} features, the model was fitted on {self.n_features_in_}")
        if len(obs) == 0:
            return np.zeros_like(obs), np.zeros_like(obs)
        return self._next(obs, *self._predict_z(self.encode(obs, actions)))


def default_kernel(n_inputs: int) -> Kernel:
    """ARD RBF with signal variance plus noise, fitted by marginal likelihood (inputs in ~[-1, 1])."""
    return (ConstantKernel(1.0, (1e-2, 1e2)) * RBF(np.ones(n_inputs), (1e-2, 1e2))
            + WhiteKernel(1e-4, (1e-6, 1e-1)))  # fmt: skip


class GPTransitionModel(DeltaModel):
    """One GP per state feature over (state, action) -> standardised delta, with predictive std.

    Hyperparameters: marginal likelihood (L-BFGS, at most ``max_optimizer_iter`` steps) on a
    random subset of at most ``n_hyperparameter_points`` transitions, then held fixed for the fit
    on the whole batch (the optimiser's O(n^3) per step is what makes GPs slow; a few hundred
    points pin the length scales of these smooth dynamics). The fit on all the data is an exact
    `GaussianProcessRegressor` up to ``max_exact`` transitions; beyond, one `LocalGPRegressor` per
    output (thesis Alg. 8) with the same fixed kernel, so the cost grows linearly with the batch.

    Args:
        kernel: a scikit-learn kernel over the encoded inputs, or None for `default_kernel`.
        max_exact: largest batch fitted with exact GPs.
        max_region_size: region size of the local GPs beyond ``max_exact``.
        n_hyperparameter_points: size of the subset the hyperparameters are fitted on.
        max_optimizer_iter: L-BFGS iterations of the hyperparameter fit.
        n_threads: BLAS threads during fit and predict (threadpoolctl; None: leave alone). One is
            fastest for these small matrices on a loaded machine.
        random_state: seed of the hyperparameter subset.
        periodic, action_features, n_actions: see `DeltaModel`.

    Attributes:
        estimators_: the fitted regressors, one per state feature.
    """

    def __init__(self, kernel: Kernel | None = None, max_exact: int = 800, max_region_size: int = 400,
                 n_hyperparameter_points: int = 250, max_optimizer_iter: int = 60, n_threads: int | None = 1,
                 random_state: int | None = None, periodic: Any = None, action_features: Any = None,
                 n_actions: int | None = None):  # fmt: skip
        super().__init__(periodic, action_features, n_actions)
        self.kernel = kernel
        self.max_exact = max_exact
        self.max_region_size = max_region_size
        self.n_hyperparameter_points = n_hyperparameter_points
        self.max_optimizer_iter = max_optimizer_iter
        self.n_threads = n_threads
        self.random_state = random_state

    def fit(self, obs: Any, actions: Any, next_obs: Any) -> GPTransitionModel:
        """Fit one GP per state feature on the standardised deltas."""
        obs, actions = self._check(obs, actions)
        x, z = self._targets(obs, actions, next_obs)
        kernel = default_kernel(x.shape[1]) if self.kernel is None else self.kernel
        rng = np.random.default_rng(self.random_state)
        sub = rng.permutation(len(x))[: self.n_hyperparameter_points]
        self.estimators_, self.kernels_ = [], []
        with threadpool_limits(self.n_threads):
            for j in range(z.shape[1]):
                fitted = GaussianProcessRegressor(clone(kernel), optimizer=self._optimizer).fit(x[sub], z[sub, j])
                k = fitted.kernel_
                if len(x) <= self.max_exact:
                    gp = GaussianProcessRegressor(k, optimizer=None)
                else:
                    from brl_mujoco.learn.gp import LocalGPRegressor

                    # The consulting halo: a model's few thousand transitions make its cost small,
                    # and model-based FQI's mountain-car learning test (tests/test_model_based.py)
                    # does not pass with the fixed one.
                    gp = LocalGPRegressor(k, max_region_size=self.max_region_size, split="pca", optimizer=None,
                                          halo="consulting", normalize_y=False,
                                          random_state=self.random_state)  # fmt: skip
                self.kernels_.append(k)
                self.estimators_.append(gp.fit(x, z[:, j]))
        return self

    def _optimizer(self, obj_func: Any, initial_theta: np.ndarray, bounds: np.ndarray) -> tuple[np.ndarray, float]:
        from scipy.optimize import minimize

        res = minimize(obj_func, initial_theta, jac=True, bounds=bounds, method="L-BFGS-B",
                       options={"maxiter": self.max_optimizer_iter})  # fmt: skip
        return res.x, float(res.fun)

    def _predict_z(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        with threadpool_limits(self.n_threads):
            out = [gp.predict(x, return_std=True) for gp in self.estimators_]
        return np.stack([m for m, _ in out], axis=1), np.stack([s for _, s in out], axis=1)
