"""A seeded torch ensemble of MLP transition models (the fast alternative to the per-output GP).

Each member is an MLP over the encoded (state, action) inputs predicting all standardised
deltas at once (`brl_mujoco.learn.models.DeltaModel` explains the encoding). Members differ by
their initial weights and by a bootstrap resample of the batch (as Poisson(1) sample weights,
so every member trains on the same full-batch tensor). The ensemble's mean is the prediction;
the spread of the members' predictions is its (epistemic) std, large where the data are thin.

All members train together as one batched network (weights stacked along a member axis), full
batch with Adam, in float32 (faster than float64 on a CPU thread, which matters when a
planner calls the model thousands of times per decision; inputs and targets are standardised,
so float32's precision is far below the models' error); weights come from a local
``torch.Generator`` seeded by ``random_state``, so the global torch RNG is neither used nor seeded.
"""

from __future__ import annotations

import itertools
from typing import Any

import numpy as np
import torch

from brl_mujoco.learn.models import DeltaModel
from brl_mujoco.validation import check_integer

__all__ = ["EnsembleTransitionModel"]


class EnsembleTransitionModel(DeltaModel):
    """Ensemble of MLPs over (state, action) -> standardised delta; mean and spread over members.

    Args:
        n_members: ensemble size (>= 2, the spread needs two).
        hidden_layer_sizes: hidden units per layer.
        n_epochs: full-batch Adam steps.
        learning_rate: Adam's step size.
        weight_decay: L2 penalty (Adam's decoupled-from-nothing ``weight_decay``).
        bootstrap: train each member on a Poisson(1) bootstrap of the batch.
        n_threads: torch intra-op threads during fit/predict (restored afterwards); None: leave.
        random_state: seed (int or None) of the initial weights and the bootstrap.
        periodic, action_features, n_actions: see `DeltaModel`.
    """

    def __init__(self, n_members: int = 5, hidden_layer_sizes: tuple[int, ...] = (64, 64), n_epochs: int = 400,
                 learning_rate: float = 1e-2, weight_decay: float = 1e-5, bootstrap: bool = True,
                 n_threads: int | None = 1, random_state: int | None = None, periodic: Any = None,
                 action_features: Any = None, n_actions: int | None = None):  # fmt: skip
        super().__init__(periodic, action_features, n_actions)
        self.n_members = n_members
        self.hidden_layer_sizes = hidden_layer_sizes
        self.n_epochs = n_epochs
        self.learning_rate = learning_rate
        self.weight_decay = weight_decay
        self.bootstrap = bootstrap
        self.n_threads = n_threads
        self.random_state = random_state

    def _check_params(self) -> None:
        check_integer(self.n_members, "n_members", 2)
        check_integer(self.n_epochs, "n_epochs")
        if not (isinstance(self.learning_rate, int | float) and self.learning_rate > 0):
            raise ValueError(f"learning_rate must be a positive number, got {self.learning_rate!r}")

    def _forward(self, x: torch.Tensor) -> torch.Tensor:
        """(members, n, out) from x of shape (n, in) or (members, n, in)."""
        h = x.expand(self.n_members, *x.shape[-2:]) if x.dim() == 2 else x
        last = len(self.weights_) - 1
        for i, (w, b) in enumerate(zip(self.weights_, self.biases_)):
            h = torch.baddbmm(b, h, w)
            if i < last:
                h = torch.tanh(h)
        return h

    def fit(self, obs: Any, actions: Any, next_obs: Any) -> EnsembleTransitionModel:
        """Train all members on the standardised deltas (full batch)."""
        self._check_params()
        obs, actions = self._check(obs, actions)
        x, z = self._targets(obs, actions, next_obs)
        gen = torch.Generator().manual_seed(0 if self.random_state is None else int(self.random_state))
        rng = np.random.default_rng(self.random_state)
        sizes = [x.shape[1], *self.hidden_layer_sizes, z.shape[1]]
        m = self.n_members
        with _threads(self.n_threads):
            self.weights_, self.biases_ = [], []
            for fan_in, fan_out in itertools.pairwise(sizes):
                bound = 1.0 / np.sqrt(fan_in)
                w = (torch.rand(m, fan_in, fan_out, generator=gen, dtype=torch.float32) * 2 - 1) * bound
                b = (torch.rand(m, 1, fan_out, generator=gen, dtype=torch.float32) * 2 - 1) * bound
                self.weights_.append(w.requires_grad_())
                self.biases_.append(b.requires_grad_())
            counts = rng.poisson(1.0, size=(m, len(x))) if self.bootstrap else np.ones((m, len(x)))
            weight = torch.tensor(counts / np.maximum(counts.sum(axis=1, keepdims=True), 1), dtype=torch.float32)
            xt = torch.tensor(x, dtype=torch.float32)
            zt = torch.tensor(z, dtype=torch.float32)
            opt = torch.optim.Adam([*self.weights_, *self.biases_], lr=self.learning_rate,
                                   weight_decay=self.weight_decay)  # fmt: skip
            for _ in range(self.n_epochs):
                opt.zero_grad()
                err = (self._forward(xt) - zt).square().mean(dim=2)  # (members, n)
                loss = (weight * err).sum()
                loss.backward()
                opt.step()
            self.weights_ = [w.detach() for w in self.weights_]
            self.biases_ = [b.detach() for b in self.biases_]
            self.train_loss_ = float(loss.detach()) / m
        return self

    def _predict_z(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        with _threads(self.n_threads), torch.no_grad():
            out = self._forward(torch.tensor(x, dtype=torch.float32)).numpy().astype(np.float64)
        return out.mean(axis=0), out.std(axis=0, ddof=1)

    def predict_member(self, obs: Any, actions: Any, member: Any) -> np.ndarray:
        """Next states (m, d), row i predicted by member ``member[i]`` alone (not the ensemble mean).

        What trajectory sampling needs (`brl_mujoco.learn.planners.simulate`'s ``members``): a
        path that follows one member throughout is one plausible model of the dynamics. Each row
        runs through its own member only, so m rows cost about what m / n_members mean predictions do.
        """
        obs, actions = self._check(obs, actions)
        member = np.asarray(member)
        if member.shape != actions.shape or member.dtype.kind not in "iu":
            raise ValueError(f"member must be integers, one per row ({len(obs)}), got {member.dtype} {member.shape}")
        if member.size and (member.min() < 0 or member.max() >= self.n_members):
            raise ValueError(f"member indices must lie in 0..{self.n_members - 1}")
        if len(obs) == 0:
            return np.zeros_like(obs)
        x = self.encode(obs, actions)
        # Group rows by member into a (members, rows, inputs) block padded to the largest group.
        order = np.argsort(member, kind="stable")
        counts = np.bincount(member, minlength=self.n_members)
        slot = np.arange(len(order)) - np.repeat(np.cumsum(counts) - counts, counts)
        block = np.zeros((self.n_members, counts.max(), x.shape[1]), dtype=np.float32)
        block[member[order], slot] = x[order]
        with _threads(self.n_threads), torch.no_grad():
            out = self._forward(torch.from_numpy(block)).numpy().astype(np.float64)
        z = np.empty((len(obs), out.shape[2]))
        z[order] = out[member[order], slot]
        return self._next(obs, z, np.zeros_like(z))[0]


class _threads:
    """Temporarily set torch's intra-op thread count (process-wide), then restore it."""

    def __init__(self, n: int | None):
        self.n, self.previous = n, None

    def __enter__(self) -> None:
        if self.n is not None:
            self.previous = torch.get_num_threads()
            torch.set_num_threads(int(self.n))

    def __exit__(self, *exc: object) -> None:
        if self.previous is not None:
            torch.set_num_threads(self.previous)
