"""Neural Q-function regressor: the function approximator that turns FQI into NFQ.

`NeuralQRegressor` is a small torch multilayer perceptron trained the way Riedmiller's Neural
Fitted Q Iteration (2005) and the thesis's BRLL train it: on the whole batch at once, with
Rprop, for a fixed number of epochs, from fresh random weights at every call to `fit` (FQI
clones a fresh estimator each iteration). It follows the scikit-learn estimator contract, so
`sklearn.base.clone`, pipelines and `check_estimator` work, and it adds the two NFQ heuristics:

* **hint-to-goal** (Riedmiller 2005): artificial training patterns from the goal region,
  given as the hyperparameter ``hint_to_goal`` (an array of input patterns, i.e. goal states
  already combined with actions) with the target ``hint_target`` (0: no cost to go from the
  goal; one target per pattern for hints of several kinds, e.g. failure states at the failure
  cost), appended to every fit's training set. A hyperparameter rather than a fit parameter,
  so FQI stays regressor-agnostic: it clones and calls ``fit(X, y)`` and the hints travel with
  the clone.
* **dynamic output scaling** (Hafner & Riedmiller 2011): Q-targets grow over FQI iterations in
  a range not known in advance, so every fit maps the current target range
  ``[min(y, hint_target), max(y, hint_target)]`` linearly onto the output unit's range
  (`OUTPUT_RANGES`: [-1, 1] for a linear output, [0.1, 0.9] for a sigmoid one, inside its
  asymptotes). With ``dynamic_output_scaling=False`` the map is static: a caller-given a
  priori ``target_range`` (e.g. ``(0, c_max / (1 - gamma))``) onto the output range, or no
  scaling at all (``target_range=None``: raw targets, as in plain NFQ with small costs).

Inputs are standardized (or min-max scaled into [-1, 1]) with statistics of the fit data
weighted by ``sample_weight``. Arithmetic is float64 by default (``dtype="float32"`` to trade
precision for speed): float64 keeps predictions independent of batch size and row order to
rounding, which is what scikit-learn's invariance checks compare.

torch is imported here and nowhere else in the package, so ``import brl_mujoco``
never loads it; import this module explicitly or lazily.
"""

from __future__ import annotations

import contextlib
import math
import numbers
from collections.abc import Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import Any, NamedTuple

import numpy as np
import torch
from numpy.typing import ArrayLike, NDArray
from sklearn.base import BaseEstimator, RegressorMixin
from sklearn.utils import check_array, check_random_state
from sklearn.utils.validation import check_is_fitted, validate_data

__all__ = ["ACTIVATIONS", "OUTPUT_RANGES", "NeuralQRegressor"]

#: Hidden-layer activations by name.
ACTIVATIONS: dict[str, type[torch.nn.Module]] = {
    "tanh": torch.nn.Tanh,
    "relu": torch.nn.ReLU,
    "sigmoid": torch.nn.Sigmoid,
}

#: Interval the scaled targets are mapped onto, per output activation. The sigmoid's stays
#: clear of its asymptotes so extreme targets do not drive the weights to saturation.
OUTPUT_RANGES: dict[str, tuple[float, float]] = {"linear": (-1.0, 1.0), "sigmoid": (0.1, 0.9)}

_INPUT_SCALINGS = ("standard", "minmax", None)
_DTYPES = {"float32": torch.float32, "float64": torch.float64}
_STATE_FORMAT = "brl_mujoco.NeuralQRegressor"
_STATE_VERSION = 1


class NeuralQRegressor(RegressorMixin, BaseEstimator):
    """MLP regressor trained with full-batch Rprop, for Neural Fitted Q Iteration.

    Architecture: ``n_features -> hidden_layer_sizes (activation) -> 1`` with a linear or
    sigmoid output unit; weights and biases start uniform in ``+-1/sqrt(fan_in)`` (PyTorch's
    default bound) drawn from a local ``torch.Generator`` seeded from ``random_state``, so the
    global torch RNG is neither used nor seeded. Training: ``n_epochs`` Rprop steps
    (``torch.optim.Rprop``'s, i.e. Rprop without weight backtracking) on the sample-weighted
    mean squared error of the whole batch in scaled target units, computed by a hand-written
    forward and backward pass that gives autograd's numbers without its overhead (`_train_rprop`).
    `fit_many` fits several estimators, each on its own data, together.

    Args:
        hidden_layer_sizes: Units per hidden layer (an int for one layer); ``(20, 20)`` is the thesis's 3-20-20-1 net.
        activation: Hidden activation, ``"tanh"``, ``"relu"`` or ``"sigmoid"``.
        output_activation: ``"linear"`` or ``"sigmoid"``; a sigmoid output needs scaled targets
            inside (0, 1), which dynamic scaling or ``target_range`` provide.
        n_epochs: Full-batch Rprop epochs per fit (300 as in CLS2).
        step_init: Rprop's initial step size (Riedmiller and Braun's Delta_0 = 0.1).
        step_min: Rprop's smallest step size.
        step_max: Rprop's largest step size (Delta_max = 50).
        input_scaling: ``"standard"`` (zero mean, unit variance), ``"minmax"`` (into [-1, 1]) or
            None, with statistics of the fit data weighted by ``sample_weight``; a constant
            feature is only centred.
        dynamic_output_scaling: Map each fit's target range onto the output range (see the
            module docstring); recomputed on every fit, warm-started ones included.
        target_range: With ``dynamic_output_scaling=False``, the fixed ``(low, high)`` target
            interval mapped onto the output range; None feeds the targets unscaled.
        hint_to_goal: Hint-to-goal input patterns, shape ``(n_hints, n_features)``, appended to
            every training set; None disables the heuristic.
        hint_target: Target of every hint pattern (a number), or of each (an array of shape
            ``(n_hints,)``), in the units of ``y``; dynamic scaling includes it in the target range.
        hint_weight: Weight of each hint pattern, in the units of ``sample_weight`` (a sample
            without explicit weight counts 1).
        warm_start: Continue from the previous fit's weights and input scaling instead of
            fresh ones; the features must stay the same, Rprop's step sizes restart, and the
            target map is recomputed only under dynamic scaling. Repeated fits then differ by
            design, so scikit-learn's refit checks (e.g. ``check_supervised_y_2d``) do not
            apply to this mode; FQI's default is a fresh clone per iteration.
        dtype: ``"float64"`` (default) or ``"float32"`` network arithmetic.
        n_threads: torch intra-op threads during fit and predict, restored afterwards (torch's
            setting is process-wide, so not safe with concurrent torch work in other threads);
            None leaves torch's setting alone.
        random_state: Seed of the weight initialization (int, None or a
            ``numpy.random.RandomState``); equal seeds and data give identical predictions.

    Attributes:
        n_features_in_: Number of input features seen in fit.
        feature_names_in_: Input feature names, when fit on a DataFrame with string columns.
        network_: The trained ``torch.nn.Sequential``, working in scaled units.
        input_offset_: Per-feature offset subtracted before the network.
        input_scale_: Per-feature divisor applied after the offset.
        target_scale_: ``k`` of the target map ``y_scaled = k * y + c``.
        target_offset_: ``c`` of the target map.
        loss_curve_: Training loss (weighted MSE in scaled units) before each epoch's step.
    """

    def __init__(
        self,
        hidden_layer_sizes: Sequence[int] | int = (20, 20),
        activation: str = "tanh",
        output_activation: str = "linear",
        n_epochs: int = 300,
        step_init: float = 0.1,
        step_min: float = 1e-6,
        step_max: float = 50.0,
        input_scaling: str | None = "standard",
        dynamic_output_scaling: bool = True,
        target_range: tuple[float, float] | None = None,
        hint_to_goal: ArrayLike | None = None,
        hint_target: float | ArrayLike = 0.0,
        hint_weight: float = 1.0,
        warm_start: bool = False,
        dtype: str = "float64",
        n_threads: int | None = None,
        random_state: int | np.random.RandomState | None = None,
    ) -> None:
        self.hidden_layer_sizes = hidden_layer_sizes
        self.activation = activation
        self.output_activation = output_activation
        self.n_epochs = n_epochs
        self.step_init = step_init
        self.step_min = step_min
        self.step_max = step_max
        self.input_scaling = input_scaling
        self.dynamic_output_scaling = dynamic_output_scaling
        self.target_range = target_range
        self.hint_to_goal = hint_to_goal
        self.hint_target = hint_target
        self.hint_weight = hint_weight
        self.warm_start = warm_start
        self.dtype = dtype
        self.n_threads = n_threads
        self.random_state = random_state

    # ------------------------------------------------------------------ fit / predict

    def fit(self, X: ArrayLike, y: ArrayLike, sample_weight: ArrayLike | None = None) -> NeuralQRegressor:
        """Fit the network to ``(X, y)`` (plus the hint-to-goal patterns, if any).

        Args:
            X: Inputs, shape ``(n_samples, n_features)``.
            y: Targets, shape ``(n_samples,)``.
            sample_weight: Non-negative per-sample weights; None weighs all samples 1.

        Returns:
            self.

        Raises:
            ValueError: On invalid data (NaN, inf, wrong shapes, all-zero weights) or
                hyperparameters.
        """
        problem = self._prepare_fit(X, y, sample_weight)
        with _torch_threads(self.n_threads):
            self._start_network()
            (self.loss_curve_,) = _train_rprop([self], [problem])
        return self

    @classmethod
    def fit_many(
        cls,
        estimators: Sequence[NeuralQRegressor],
        Xs: Sequence[ArrayLike],
        ys: Sequence[ArrayLike],
        sample_weights: Sequence[ArrayLike | None] | None = None,
        n_jobs: int | None = None,
    ) -> list[NeuralQRegressor]:
        """Fit several estimators, each on its own data, together.

        Independent fits (one network per action, several seeds) of estimators with the same
        architecture, epochs, Rprop steps and dtype train together: small fits (up to 1024
        rows together) with their weights stacked along a leading model axis, one Rprop update
        over all of them, each model with its own Rprop state, and one batched matrix product
        per layer and epoch where the fits have equally many samples (hints included;
        otherwise each model's products on its own rows). The models are shared out among
        ``n_jobs`` Python threads, each share on one torch thread (the estimators' ``n_threads``
        does not apply): the
        cores work on different models, without the synchronisation of torch's intra-op
        threads (which costs more than it saves on networks this small, most of all on a busy
        machine). Each estimator ends up exactly as `fit` leaves it on its own data on one
        torch thread: the same weights, loss curve and predictions, bit for bit (tested).
        Estimators that differ in those settings are fitted in separate batches.

        Args:
            estimators: The estimators to fit (fitted in place).
            Xs: Each estimator's inputs.
            ys: Each estimator's targets.
            sample_weights: Each estimator's sample weights (None: all 1).
            n_jobs: Python threads to share the models among; None: torch's thread setting
                when called (``torch.get_num_threads()``: the cores, or a sweep worker's share
                of them, which `brl_mujoco.parallel` sets), so that fits in parallel processes
                do not oversubscribe the cores.

        Returns:
            The estimators, fitted.

        Raises:
            ValueError: If the sequences differ in length, ``n_jobs`` is not a positive int, or
                as `fit` does.
        """
        estimators = list(estimators)
        sample_weights = [None] * len(estimators) if sample_weights is None else list(sample_weights)
        if not len(estimators) == len(Xs) == len(ys) == len(sample_weights):
            raise ValueError(
                f"fit_many needs one X, y and sample weight per estimator, got {len(estimators)} estimators, "
                f"{len(Xs)} X, {len(ys)} y and {len(sample_weights)} sample weights"
            )
        if not all(isinstance(est, NeuralQRegressor) for est in estimators):
            raise ValueError("fit_many fits NeuralQRegressor estimators only")
        if n_jobs is None:
            n_jobs = torch.get_num_threads()
        if isinstance(n_jobs, bool) or not isinstance(n_jobs, numbers.Integral) or n_jobs < 1:
            raise ValueError(f"n_jobs must be None or a positive int, got {n_jobs!r}")
        problems = [est._prepare_fit(X, y, w) for est, X, y, w in zip(estimators, Xs, ys, sample_weights)]
        groups: dict[tuple[Any, ...], list[int]] = {}
        for i, est in enumerate(estimators):
            groups.setdefault(est._batch_key(), []).append(i)
        for members in groups.values():
            for i in members:
                estimators[i]._start_network()
            # One thread per share of the models, each share stacked computations on one torch
            # thread (the models' numbers do not depend on the share or stack they are in).
            shares = [list(share) for share in np.array_split(members, min(int(n_jobs), len(members)))]

            def train(share: list[int]) -> list[NDArray[np.float64]]:
                return [curve for stack in _stacks([problems[i] for i in share], share)
                        for curve in _train_rprop([estimators[i] for i in stack], [problems[i] for i in stack])]  # fmt: skip

            with _torch_threads(1):
                if len(shares) == 1:
                    curves = train(shares[0])
                else:
                    with ThreadPoolExecutor(len(shares)) as pool:
                        curves = [curve for part in pool.map(train, shares) for curve in part]
            for i, curve in zip(members, curves):
                estimators[i].loss_curve_ = curve
        return estimators

    def predict(self, X: ArrayLike) -> NDArray[np.float64]:
        """Predict targets (Q-values) for ``X``.

        Args:
            X: Inputs, shape ``(n_samples, n_features_in_)``.

        Returns:
            Predictions, shape ``(n_samples,)``, float64, in the units of the fit's ``y``.

        Raises:
            sklearn.exceptions.NotFittedError: Before ``fit``.
            ValueError: On invalid inputs (NaN, inf, 1-D, wrong number of features).
        """
        check_is_fitted(self, "network_")
        X = validate_data(self, X, dtype=np.float64, reset=False)
        dtype = next(self.network_.parameters()).dtype
        with _torch_threads(self.n_threads), torch.inference_mode():
            out = self.network_(torch.tensor((X - self.input_offset_) / self.input_scale_, dtype=dtype))
        scaled = out[:, 0].double().numpy()
        return (scaled - self.target_offset_) / self.target_scale_

    # ------------------------------------------------------------------ save / load

    def to_state(self) -> tuple[dict[str, Any], dict[str, NDArray[Any]]]:
        """Export the fitted estimator as JSON-able config plus named arrays (no pickle).

        The config holds the hyperparameters and the scalar learned state; the arrays hold
        the network parameters, the input scaler and the hint patterns, ready for
        safetensors or ``.npz``.

        Returns:
            ``(config, tensors)``; `from_state` rebuilds an estimator with identical predictions.

        Raises:
            sklearn.exceptions.NotFittedError: Before ``fit``.
            ValueError: If ``random_state`` is not an int or None (a generator is not JSON-able).
        """
        check_is_fitted(self, "network_")
        params = self.get_params(deep=False)
        if params["random_state"] is not None and not isinstance(params["random_state"], numbers.Integral):
            raise ValueError("to_state needs random_state to be an int or None")
        tensors: dict[str, NDArray[Any]] = {
            f"network.{name}": p.detach().cpu().numpy().copy() for name, p in self.network_.state_dict().items()
        }
        tensors["input_offset"] = np.asarray(self.input_offset_, dtype=np.float64).copy()
        tensors["input_scale"] = np.asarray(self.input_scale_, dtype=np.float64).copy()
        tensors["loss_curve"] = np.asarray(self.loss_curve_, dtype=np.float64).copy()
        if params["hint_to_goal"] is not None:
            tensors["hint_to_goal"] = np.array(params["hint_to_goal"], dtype=np.float64)
        params["hint_to_goal"] = None
        if np.ndim(params["hint_target"]):  # one target per hint pattern: an array, not config
            tensors["hint_target"] = np.array(params["hint_target"], dtype=np.float64)
            params["hint_target"] = None
        config: dict[str, Any] = {
            "format": _STATE_FORMAT,
            "version": _STATE_VERSION,
            "params": {key: _jsonable(value) for key, value in params.items()},
            "fitted": {
                "n_features_in": int(self.n_features_in_),
                "feature_names_in": (
                    [str(n) for n in self.feature_names_in_] if hasattr(self, "feature_names_in_") else None
                ),
                "target_scale": float(self.target_scale_),
                "target_offset": float(self.target_offset_),
            },
        }
        return config, tensors

    @classmethod
    def from_state(cls, config: dict[str, Any], tensors: dict[str, ArrayLike]) -> NeuralQRegressor:
        """Rebuild a fitted estimator from `to_state`'s output.

        Args:
            config: The JSON-able config (possibly after a JSON round trip).
            tensors: The named arrays (numpy arrays or anything ``np.asarray`` accepts).

        Returns:
            A fitted estimator whose predictions equal the saved one's exactly.

        Raises:
            ValueError: If the config is not a NeuralQRegressor state of a known version.
        """
        if config.get("format") != _STATE_FORMAT or config.get("version") != _STATE_VERSION:
            raise ValueError(
                f"not a {_STATE_FORMAT} state of version {_STATE_VERSION}: "
                f"{config.get('format')!r} version {config.get('version')!r}"
            )
        params = dict(config["params"])
        if isinstance(params["hidden_layer_sizes"], list):
            params["hidden_layer_sizes"] = tuple(params["hidden_layer_sizes"])
        if params["target_range"] is not None:
            params["target_range"] = tuple(params["target_range"])
        if "hint_to_goal" in tensors:
            params["hint_to_goal"] = np.array(tensors["hint_to_goal"], dtype=np.float64)
        if "hint_target" in tensors:
            params["hint_target"] = np.array(tensors["hint_target"], dtype=np.float64)
        est = cls(**params)
        fitted = config["fitted"]
        est.n_features_in_ = int(fitted["n_features_in"])
        if fitted["feature_names_in"] is not None:
            est.feature_names_in_ = np.asarray(fitted["feature_names_in"], dtype=object)
        est.target_scale_ = float(fitted["target_scale"])
        est.target_offset_ = float(fitted["target_offset"])
        est.input_offset_ = np.array(tensors["input_offset"], dtype=np.float64)
        est.input_scale_ = np.array(tensors["input_scale"], dtype=np.float64)
        est.loss_curve_ = np.array(tensors["loss_curve"], dtype=np.float64)
        network = est._build_network(est.n_features_in_, _DTYPES[est.dtype])
        state = {name: torch.tensor(np.asarray(tensors[f"network.{name}"])) for name in network.state_dict()}
        network.load_state_dict(state)
        est.network_ = network
        return est

    # ------------------------------------------------------------------ internals

    def _check_params(self) -> None:
        """Validate hyperparameters at fit time (scikit-learn keeps ``__init__`` free of checks)."""
        sizes = _hidden_sizes(self.hidden_layer_sizes)
        if not all(isinstance(s, numbers.Integral) and s > 0 for s in sizes):
            raise ValueError(f"hidden_layer_sizes must hold positive ints, got {self.hidden_layer_sizes!r}")
        if self.activation not in ACTIVATIONS:
            raise ValueError(f"activation must be one of {sorted(ACTIVATIONS)}, got {self.activation!r}")
        if self.output_activation not in OUTPUT_RANGES:
            raise ValueError(
                f"output_activation must be one of {sorted(OUTPUT_RANGES)}, got {self.output_activation!r}"
            )
        if not isinstance(self.n_epochs, numbers.Integral) or self.n_epochs < 1:
            raise ValueError(f"n_epochs must be a positive int, got {self.n_epochs!r}")
        if not 0 < self.step_min <= self.step_init <= self.step_max:
            raise ValueError(
                "Rprop steps need 0 < step_min <= step_init <= step_max, got "
                f"{self.step_min!r}, {self.step_init!r}, {self.step_max!r}"
            )
        if self.input_scaling not in _INPUT_SCALINGS:
            raise ValueError(f"input_scaling must be one of {_INPUT_SCALINGS}, got {self.input_scaling!r}")
        if self.target_range is not None:
            low, high = (float(v) for v in self.target_range)
            if not (math.isfinite(low) and math.isfinite(high) and low < high):
                raise ValueError(f"target_range must be finite (low, high) with low < high, got {self.target_range!r}")
        if not np.all(np.isfinite(np.asarray(self.hint_target, dtype=np.float64))):
            raise ValueError(f"hint_target must be finite, got {self.hint_target!r}")
        if not (math.isfinite(float(self.hint_weight)) and self.hint_weight >= 0):
            raise ValueError(f"hint_weight must be finite and >= 0, got {self.hint_weight!r}")
        if self.dtype not in _DTYPES:
            raise ValueError(f"dtype must be one of {sorted(_DTYPES)}, got {self.dtype!r}")
        if self.n_threads is not None and (not isinstance(self.n_threads, numbers.Integral) or self.n_threads < 1):
            raise ValueError(f"n_threads must be None or a positive int, got {self.n_threads!r}")

    def _prepare_fit(self, X: ArrayLike, y: ArrayLike, sample_weight: ArrayLike | None) -> _Problem:
        """Validate the data, set the input and target maps, and return the scaled training set."""
        self._check_params()
        reuse = self.warm_start and hasattr(self, "network_")
        # A warm start keeps the network, so its inputs must keep their number and names.
        X, y = validate_data(self, X, y, reset=not reuse, dtype=np.float64, y_numeric=True)
        weights = _validate_weights(sample_weight, X.shape[0])

        hint_X, hint_y = self._hint_patterns(X.shape[1])
        if not reuse:
            self.input_offset_, self.input_scale_ = _input_scaler(X, weights, self.input_scaling)
        self.target_scale_, self.target_offset_ = self._target_map(y[weights > 0], hint_y)

        if hint_X.shape[0]:
            X = np.vstack([X, hint_X])
            y = np.concatenate([y, hint_y])
            weights = np.concatenate([weights, np.full(hint_X.shape[0], float(self.hint_weight))])
        # Normalized weights: the loss is the weighted mean, so integer weights equal repetition.
        return _Problem(
            (X - self.input_offset_) / self.input_scale_,
            self.target_scale_ * y + self.target_offset_,
            weights / weights.sum(),
        )

    def _start_network(self) -> None:
        """Fresh initial weights in `network_`, unless a warm start continues from the last fit's."""
        if not (self.warm_start and hasattr(self, "network_")):
            self.network_ = self._build_network(self.n_features_in_, _DTYPES[self.dtype])
            self._init_weights(self.network_)

    def _batch_key(self) -> tuple[Any, ...]:
        """What estimators must share to train in one batch (`fit_many`)."""
        sizes = tuple(int(s) for s in _hidden_sizes(self.hidden_layer_sizes))
        return (self.n_features_in_, sizes, self.activation, self.output_activation, int(self.n_epochs),
                float(self.step_init), float(self.step_min), float(self.step_max), self.dtype)  # fmt: skip

    def _hint_patterns(self, n_features: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """The validated hint-to-goal inputs and their targets (empty when disabled)."""
        if self.hint_to_goal is None:
            return np.empty((0, n_features)), np.empty(0)
        hint_X = check_array(self.hint_to_goal, dtype=np.float64, input_name="hint_to_goal")
        if hint_X.shape[1] != n_features:
            raise ValueError(f"hint_to_goal has {hint_X.shape[1]} features, but X has {n_features}")
        hint_y = np.asarray(self.hint_target, dtype=np.float64)
        if hint_y.ndim not in (0, 1) or (hint_y.ndim == 1 and hint_y.shape != (hint_X.shape[0],)):
            raise ValueError(f"hint_target must be a number or one per hint pattern ({hint_X.shape[0]}), "
                             f"got shape {hint_y.shape}")  # fmt: skip
        return hint_X, np.broadcast_to(hint_y, hint_X.shape[:1]).copy()

    def _target_map(self, y: NDArray[np.float64], hint_y: NDArray[np.float64]) -> tuple[float, float]:
        """``(k, c)`` of ``y_scaled = k * y + c`` for this fit."""
        low, high = OUTPUT_RANGES[self.output_activation]
        if self.dynamic_output_scaling:
            values = np.concatenate([y, hint_y])
            y_min, y_max = float(values.min()), float(values.max())
        elif self.target_range is not None:
            y_min, y_max = (float(v) for v in self.target_range)
        else:
            return 1.0, 0.0
        span = y_max - y_min
        if span <= 1e-12 * max(1.0, abs(y_min)):
            return 1.0, 0.5 * (low + high) - y_min  # constant targets: put them mid-range
        k = (high - low) / span
        return k, low - k * y_min

    def _build_network(self, n_features: int, dtype: torch.dtype) -> torch.nn.Sequential:
        """The uninitialized MLP (``skip_init`` leaves the global torch RNG untouched)."""
        layers: list[torch.nn.Module] = []
        width = n_features
        for size in _hidden_sizes(self.hidden_layer_sizes):
            layers += [
                torch.nn.utils.skip_init(torch.nn.Linear, width, int(size), dtype=dtype),
                ACTIVATIONS[self.activation](),
            ]
            width = int(size)
        layers.append(torch.nn.utils.skip_init(torch.nn.Linear, width, 1, dtype=dtype))
        if self.output_activation == "sigmoid":
            layers.append(torch.nn.Sigmoid())
        return torch.nn.Sequential(*layers)

    def _init_weights(self, network: torch.nn.Sequential) -> None:
        """Uniform +-1/sqrt(fan_in) weights and biases from a generator local to this fit."""
        seed = int(check_random_state(self.random_state).randint(np.iinfo(np.int32).max))
        generator = torch.Generator().manual_seed(seed)
        with torch.no_grad():
            for layer in network:
                if isinstance(layer, torch.nn.Linear):
                    bound = 1.0 / math.sqrt(layer.in_features)
                    torch.nn.init.uniform_(layer.weight, -bound, bound, generator=generator)
                    torch.nn.init.uniform_(layer.bias, -bound, bound, generator=generator)


class _Problem(NamedTuple):
    """One fit's training set in the network's units: scaled inputs and targets, weights summing to 1."""

    inputs: NDArray[np.float64]
    targets: NDArray[np.float64]
    weights: NDArray[np.float64]


#: In-place activations and the derivatives autograd takes of them (``aten``'s backward kernels,
#: so that the hand-written backward pass gives autograd's gradients bit for bit).
_FORWARD = {"tanh": torch.Tensor.tanh_, "sigmoid": torch.Tensor.sigmoid_, "relu": torch.Tensor.relu_}
_BACKWARD = {
    "tanh": lambda grad, out, into: torch.ops.aten.tanh_backward.grad_input(grad, out, grad_input=into),
    "sigmoid": lambda grad, out, into: torch.ops.aten.sigmoid_backward.grad_input(grad, out, grad_input=into),
    "relu": lambda grad, out, into: torch.ops.aten.threshold_backward.grad_input(grad, out, 0, grad_input=into),
}
_ETAS = (0.5, 1.2)  # Rprop's step factors (eta-, eta+), torch.optim.Rprop's defaults


def _aligned(size: int) -> int:
    """`size` elements rounded up to a multiple of 64 (whole vector registers and cache lines)."""
    return -(-size // 64) * 64


def _train_rprop(estimators: Sequence[NeuralQRegressor], problems: Sequence[_Problem]) -> list[NDArray[np.float64]]:
    """Full-batch Rprop on the weighted MSE of each estimator's `network_`, all in one computation.

    The estimators share their architecture, epochs, steps and dtype (`_batch_key`). Their
    networks' weights are copied into one flat tensor (each layer's weights and biases of all
    models a contiguous block), trained, and copied back. Each epoch is the forward and the
    backward pass written out by hand with the kernels autograd uses (``addmm``/``mm`` for one
    model, ``baddbmm``/``bmm`` over a leading model axis for several, ``aten``'s activation
    derivatives), into buffers allocated once, then one Rprop step over the flat tensor: the
    same arithmetic as ``torch.optim.Rprop`` (Rprop without weight backtracking, etas (0.5,
    1.2), steps clamped into ``[step_min, step_max]``) on every element at once. Against
    autograd and ``torch.optim.Rprop`` on the `torch.nn.Sequential` (tested) the weights and
    losses are the same bits; the hand-written pass saves their per-tensor and per-epoch
    overhead (graph building, allocations, a Python loop over the parameters).

    Returns:
        Each estimator's loss curve: the loss before each epoch's step.
    """
    first = estimators[0]
    dtype = _DTYPES[first.dtype]
    n_epochs, m = int(first.n_epochs), len(estimators)
    single = m == 1  # plain matrix products, as autograd's on one network
    counts = [len(p.targets) for p in problems]
    n_rows = max(counts)

    def buffer(*shape: int) -> torch.Tensor:
        """Zeros of shape ``(m, *shape)`` (``shape`` for one model), each model's block 64-byte aligned.

        BLAS's rounding can depend on where a matrix starts in memory: as one model's tensors
        alone (fresh allocations, 64-byte aligned), each model's block starts on a boundary.
        """
        if single:
            return torch.zeros(shape, dtype=dtype)
        size = math.prod(shape)
        return torch.zeros(m, _aligned(size), dtype=dtype)[:, :size].view(m, *shape)

    def stacked(values: list[NDArray[np.float64]]) -> torch.Tensor:
        """The models' arrays, padded to `n_rows` rows with zeros, in a `buffer`."""
        out = buffer(n_rows, *values[0].shape[1:])
        for i, v in enumerate(values):
            (out if single else out[i])[: len(v)] = torch.from_numpy(v).to(dtype)
        return out

    # Rows past a model's own (where the counts differ) weigh 0 and stay out of its products and sums.
    inputs = stacked([p.inputs for p in problems])
    targets = stacked([p.targets for p in problems])
    weights = stacked([p.weights for p in problems])

    # The parameters of all models in one flat tensor: per layer the weights, then the biases,
    # each model's block 64-byte aligned (the gaps between keep gradient 0: Rprop leaves them).
    layers = [[layer for layer in est.network_ if isinstance(layer, torch.nn.Linear)] for est in estimators]
    shapes = [(layer.out_features, layer.in_features) for layer in layers[0]]
    block_shapes = [shape for out, inp in shapes for shape in ((out, inp), (out,))]
    blocks_at = np.cumsum([0] + [m * _aligned(math.prod(shape)) for shape in block_shapes])
    params = torch.zeros(int(blocks_at[-1]), dtype=dtype)
    grads = torch.zeros_like(params)

    def blocks(flat: torch.Tensor) -> list[tuple[torch.Tensor, torch.Tensor]]:
        """Per layer, views of the (weights, biases) of all models in `flat`."""
        views = []
        for k, shape in enumerate(block_shapes):
            size = math.prod(shape)
            block = flat[int(blocks_at[k]) : int(blocks_at[k + 1])]
            views.append(block[:size].view(shape) if single else block.view(m, -1)[:, :size].view(m, *shape))
        return list(zip(views[::2], views[1::2]))

    param_blocks, grad_blocks = blocks(params), blocks(grads)
    with torch.no_grad():
        for j, (w, b) in enumerate(param_blocks):
            w.copy_(torch.stack([net[j].weight for net in layers]).view_as(w))
            b.copy_(torch.stack([net[j].bias for net in layers]).view_as(b))

    activate, derivative = _FORWARD[first.activation], _BACKWARD[first.activation]
    sigmoid_out = first.output_activation == "sigmoid"
    # Buffers: each layer's output (its activation in place), the gradient at each layer's
    # pre-activation, and the gradient at each hidden layer's output. Zeros: rows a model does
    # not have stay 0 (finite, and no gradient).
    outs = [buffer(n_rows, out) for out, _ in shapes]
    deltas = [buffer(n_rows, out) for out, _ in shapes]
    back = [buffer(n_rows, out) for out, _ in shapes[:-1]]
    error, scratch = buffer(n_rows), buffer(n_rows)
    losses = torch.empty(n_epochs, *(() if single else (m,)), dtype=dtype)
    prediction, delta_out = outs[-1][..., 0], deltas[-1][..., 0]
    prev, step = torch.zeros_like(params), torch.full_like(params, float(first.step_init))
    step_min, step_max = float(first.step_min), float(first.step_max)
    sign, factor, gsign = torch.empty_like(params), torch.empty_like(params), torch.empty_like(params)
    positive, negative = torch.empty(params.shape, dtype=torch.bool), torch.empty(params.shape, dtype=torch.bool)
    eta_minus, eta_plus = _ETAS

    # Several models: batched products where BLAS takes them (`_bmm_is_exact`), else each model
    # on its own rows. Elementwise kernels can round an element by its place in the tensor
    # (vectorized or scalar code, a thread's share): one call over all models where each
    # model's block then sits as alone (aligned blocks of full rows, one thread), else one per model.
    equal_rows = len(set(counts)) == 1
    together = single or (equal_rows and torch.get_num_threads() == 1)
    kept: list[tuple[torch.Tensor, list[torch.Tensor]]] = []  # keeps the tensors whose views are cached
    cache: dict[int, list[torch.Tensor]] = {}

    def own(t: torch.Tensor) -> list[torch.Tensor]:
        """Each model's own rows of buffer `t` (views made once)."""
        if id(t) not in cache:
            cache[id(t)] = [t[i, :n] for i, n in enumerate(counts)]
            kept.append((t, cache[id(t)]))
        return cache[id(t)]

    def each(fn: Any, *tensors: torch.Tensor) -> None:
        """Elementwise ``fn`` on the tensors, at once or per model on its own rows."""
        if together:
            fn(*tensors)
        else:
            for views in zip(*(own(t) for t in tensors)):
                fn(*views)

    per_model = [[(list(w), list(b)) for w, b in param_blocks], [(list(w), list(b)) for w, b in grad_blocks]]
    weights_t = [[w.t() for w in ws] for ws, _ in per_model[0]] if not single else []

    def affine(j: int, h: torch.Tensor) -> None:
        """``outs[j] = h @ W_j.T + b_j``, as ``torch.nn.functional.linear``."""
        (w, b), out, (width, inp) = param_blocks[j], outs[j], shapes[j]
        if single:
            torch.addmm(b, h, w.t(), out=out)
        elif equal_rows and _bmm_is_exact(n_rows, inp, width):
            torch.baddbmm(b.unsqueeze(1), h, w.transpose(1, 2), out=out)
        else:
            for bi, hi, wi, oi in zip(per_model[0][j][1], own(h), weights_t[j], own(out)):
                torch.addmm(bi, hi, wi, out=oi)

    def grad_step(j: int, h: torch.Tensor) -> None:
        """The gradients of layer j's weights and biases, and at the layer's input (``back[j - 1]``)."""
        (gw, gb), delta, (width, inp) = grad_blocks[j], deltas[j], shapes[j]
        if single:
            torch.mm(delta.t(), h, out=gw)
            torch.sum(delta, dim=0, out=gb)
            if j:
                torch.mm(delta, param_blocks[j][0], out=back[j - 1])
            return
        if equal_rows and _bmm_is_exact(width, n_rows, inp):
            torch.bmm(delta.transpose(1, 2), h, out=gw)
        else:
            for di, hi, gi in zip(own(delta), own(h), per_model[1][j][0]):
                torch.mm(di.t(), hi, out=gi)
        if equal_rows:
            torch.sum(delta, dim=1, out=gb)
        else:
            for di, gi in zip(own(delta), per_model[1][j][1]):
                torch.sum(di, dim=0, out=gi)
        if j and equal_rows and _bmm_is_exact(n_rows, width, inp):
            torch.bmm(delta, param_blocks[j][0], out=back[j - 1])
        elif j:
            for di, wi, oi in zip(own(delta), per_model[0][j][0], own(back[j - 1])):
                torch.mm(di, wi, out=oi)

    last = len(shapes) - 1
    with torch.no_grad():
        for epoch in range(n_epochs):
            # Forward: h_{j+1} = act(h_j @ W_j.T + b_j).
            h = inputs
            for j in range(len(shapes)):
                affine(j, h)
                if j < last:
                    each(activate, outs[j])
                h = outs[j]
            if sigmoid_out:
                each(torch.Tensor.sigmoid_, prediction)
            # The loss, as (weights * (prediction - targets).square()).sum(), and its gradient
            # at the prediction: weights * (2 * error) (autograd's pow and mul derivatives).
            torch.sub(prediction, targets, out=error)
            torch.square(error, out=scratch)
            scratch.mul_(weights)
            if single:
                torch.sum(scratch, dim=-1, out=losses[epoch])
            else:
                for i, si in enumerate(own(scratch)):
                    torch.sum(si, dim=-1, out=losses[epoch, i])
            torch.mul(error, 2.0, out=scratch)
            torch.mul(weights, scratch, out=delta_out)
            if sigmoid_out:
                each(_BACKWARD["sigmoid"], delta_out, prediction, delta_out)
            # Backward, layer by layer: the weights' and biases' gradients, then the hidden output's.
            for j in range(last, -1, -1):
                grad_step(j, outs[j - 1] if j else inputs)
                if j:
                    each(derivative, back[j - 1], outs[j - 1], deltas[j - 1])
            # Rprop, as torch.optim.Rprop's single-tensor step on every element at once.
            torch.mul(grads, prev, out=sign)
            sign.sign_()
            torch.gt(sign, 0, out=positive)
            torch.lt(sign, 0, out=negative)
            factor.fill_(1.0).masked_fill_(positive, eta_plus).masked_fill_(negative, eta_minus)
            step.mul_(factor).clamp_(step_min, step_max)
            grads.masked_fill_(negative, 0.0)  # no step where the gradient changed sign
            torch.sign(grads, out=gsign)
            params.addcmul_(gsign, step, value=-1)
            prev.copy_(grads)
        for j, (w, b) in enumerate(param_blocks):
            for i, net in enumerate(layers):
                net[j].weight.copy_(w if single else w[i])
                net[j].bias.copy_(b if single else b[i])
    curves = losses.to(torch.float64).numpy()
    return [curves.copy()] if single else [curves[:, i].copy() for i in range(m)]


#: The most training rows (of all models together) `fit_many` stacks into one computation: stacking
#: saves per-operation overhead, which dominates on small fits (100 rows: 1.7x faster a model in
#: stacks of 5), and loses to the larger working set beyond (1000 rows: 20% slower in stacks of 2).
_STACK_ROWS = 1024


def _stacks(problems: Sequence[_Problem], members: list[int]) -> list[list[int]]:
    """`members` in consecutive stacks of at most `_STACK_ROWS` rows together (at least one model each)."""
    stacks: list[list[int]] = []
    rows = _STACK_ROWS
    for member, problem in zip(members, problems, strict=True):
        n = len(problem.targets)
        if rows + n > _STACK_ROWS:
            stacks.append([])
            rows = 0
        stacks[-1].append(member)
        rows += n
    return stacks


def _bmm_is_exact(rows: int, inner: int, cols: int) -> bool:
    """Whether ``torch.bmm`` of (rows x inner) by (inner x cols) matrices gives each ``torch.mm``'s numbers.

    ``bmm`` multiplies matrices of fewer than 400 multiply-adds with a kernel of its own, and
    ``mm`` a vector (one row, column or inner dimension) with BLAS's matrix-vector product:
    both round otherwise than the batched BLAS product, which gives ``mm``'s numbers on the
    others (tested).
    """
    return 1 not in (rows, inner, cols) and rows * inner * cols >= 400


def _hidden_sizes(sizes: Sequence[int] | int) -> tuple[Any, ...]:
    """Hidden layer sizes as a tuple; a bare int means one hidden layer, as in scikit-learn's MLP."""
    return (sizes,) if isinstance(sizes, numbers.Integral) else tuple(sizes)


def _validate_weights(sample_weight: ArrayLike | None, n_samples: int) -> NDArray[np.float64]:
    """Sample weights as a float64 vector: finite, non-negative, not all zero."""
    if sample_weight is None:
        return np.ones(n_samples)
    weights = np.array(sample_weight, dtype=np.float64)  # a copy: the caller's array stays untouched
    if weights.ndim == 0:
        weights = np.full(n_samples, float(weights))
    if weights.shape != (n_samples,):
        raise ValueError(f"sample_weight.shape == {weights.shape}, expected ({n_samples},)")
    if not np.all(np.isfinite(weights)) or np.any(weights < 0):
        raise ValueError("sample_weight must be finite and non-negative")
    if not np.any(weights > 0):
        raise ValueError("Sample weights must contain at least one non-zero number.")
    return weights


def _input_scaler(
    X: NDArray[np.float64], weights: NDArray[np.float64], kind: str | None
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Per-feature ``(offset, scale)`` from the samples of positive weight."""
    n_features = X.shape[1]
    if kind is None:
        return np.zeros(n_features), np.ones(n_features)
    if kind == "standard":
        offset = np.average(X, axis=0, weights=weights)
        scale = np.sqrt(np.average((X - offset) ** 2, axis=0, weights=weights))
    else:  # "minmax" into [-1, 1]
        used = X[weights > 0]
        low, high = used.min(axis=0), used.max(axis=0)
        offset, scale = 0.5 * (low + high), 0.5 * (high - low)
    # A (numerically) constant feature is only centred, not blown up by a near-zero divisor.
    tiny = 10 * np.finfo(np.float64).eps * np.maximum(1.0, np.abs(offset))
    return offset, np.where(scale < tiny, 1.0, scale)


@contextlib.contextmanager
def _torch_threads(n_threads: int | None) -> Iterator[None]:
    """Temporarily set torch's intra-op thread count (process-wide), then restore it."""
    if n_threads is None:
        yield
        return
    previous = torch.get_num_threads()
    torch.set_num_threads(int(n_threads))
    try:
        yield
    finally:
        torch.set_num_threads(previous)


def _jsonable(value: Any) -> Any:
    """Hyperparameter value as plain JSON types (tuples to lists, numpy scalars to Python)."""
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, (tuple, list, np.ndarray)):
        return [_jsonable(v) for v in value]
    return value
