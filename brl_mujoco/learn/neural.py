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

torch is imported here and nowhere else in the package (DESIGN.md), so ``import brl_mujoco``
never loads it; import this module explicitly or lazily.
"""

from __future__ import annotations

import contextlib
import math
import numbers
from collections.abc import Iterator, Sequence
from typing import Any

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
    (``torch.optim.Rprop``, i.e. Rprop without weight backtracking) on the sample-weighted
    mean squared error of the whole batch in scaled target units.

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

        dtype = _DTYPES[self.dtype]
        with _torch_threads(self.n_threads):
            if not reuse:
                self.network_ = self._build_network(X.shape[1], dtype)
                self._init_weights(self.network_)
            inputs = torch.tensor((X - self.input_offset_) / self.input_scale_, dtype=dtype)
            targets = torch.tensor(self.target_scale_ * y + self.target_offset_, dtype=dtype)
            # Normalized weights: the loss is the weighted mean, so integer weights equal repetition.
            w = torch.tensor(weights / weights.sum(), dtype=dtype)
            self.loss_curve_ = _train_rprop(
                self.network_, inputs, targets, w, self.n_epochs, self.step_init, self.step_min, self.step_max
            )
        return self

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


def _train_rprop(
    network: torch.nn.Module,
    inputs: torch.Tensor,
    targets: torch.Tensor,
    weights: torch.Tensor,
    n_epochs: int,
    step_init: float,
    step_min: float,
    step_max: float,
) -> NDArray[np.float64]:
    """Full-batch Rprop on the weighted MSE; returns the loss before each step."""
    optimizer = torch.optim.Rprop(
        network.parameters(), lr=step_init, etas=(0.5, 1.2), step_sizes=(step_min, step_max), foreach=False
    )
    losses = torch.empty(n_epochs, dtype=torch.float64)
    network.train()
    for epoch in range(n_epochs):
        optimizer.zero_grad()
        loss = (weights * (network(inputs)[:, 0] - targets).square()).sum()
        loss.backward()
        optimizer.step()
        losses[epoch] = loss.detach()
    network.eval()
    return losses.numpy()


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
