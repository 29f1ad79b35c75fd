"""The episode-structured interaction set F (thesis Table 3.2) as one immutable `Batch`.

A `Batch` holds one row per transition ``(obs, action, cost, next_obs)`` plus the episode
structure that Q-Batch needs to walk trajectories backwards: the rows of one episode are
contiguous and in time order, ``step`` counts 0, 1, 2, ... within it, and
``next_obs[t] == obs[t + 1]`` inside an episode (an episode of T transitions carries its
T + 1 observations). ``terminal`` marks an MDP terminal (no bootstrap) and ``truncated`` a
time limit (the target still bootstraps); both can only be set on an episode's last row, and
never together (terminal wins). An episode whose last row has neither is unfinished.

Invariants that `Batch` checks on construction (and that hold for every batch it returns):

- episode ids are non-negative and strictly increase from one episode to the next, so each
  id names exactly one contiguous run of rows;
- an episode is either all real or all ``synthetic`` (model-generated), so `Batch.real`
  removes whole episodes and the result is again a valid batch;
- ``obs``, ``next_obs`` and ``cost`` are finite.

Arrays are read-only; growth is by `Batch.append`, which returns a new batch (the growing-
batch loop appends one episode per iteration, and a learner holding the old batch never
sees it change under it).

``cost`` follows the CLS2 convention (lower is better). A reward-convention data set is
stored as ``cost = -reward``; `Batch.reward` gives it back, and the learner picks the sign.
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterator
from typing import Any

import numpy as np

from brl_mujoco.validation import check_integer

__all__ = ["FIELDS", "Batch"]

# Field name -> stored dtype, in the order used for hashing and files.
FIELDS: dict[str, np.dtype] = {
    "obs": np.dtype(np.float32),
    "action": np.dtype(np.int64),
    "cost": np.dtype(np.float64),
    "next_obs": np.dtype(np.float32),
    "terminal": np.dtype(np.bool_),
    "truncated": np.dtype(np.bool_),
    "episode_id": np.dtype(np.int64),
    "step": np.dtype(np.int64),
    "synthetic": np.dtype(np.bool_),
}
# Which dtype kinds each field accepts on input (cast to its stored dtype without surprise):
# floats from any real number type, integers only from integers, flags only from bools.
_ACCEPTED_KINDS = {"obs": "fiu", "action": "iu", "cost": "fiu", "next_obs": "fiu", "terminal": "b",
                   "truncated": "b", "episode_id": "iu", "step": "iu", "synthetic": "b"}  # fmt: skip
_KIND_NAMES = {"fiu": "a real number dtype", "iu": "an integer dtype", "b": "bool"}


def _first_rows(mask: np.ndarray, k: int = 3) -> str:
    rows = np.flatnonzero(mask)
    more = ", ..." if len(rows) > k else ""
    return ", ".join(str(r) for r in rows[:k]) + more


def _as_field(name: str, value: Any) -> np.ndarray:
    """`value` as a fresh, read-only array of field `name`'s dtype, or a TypeError."""
    try:
        arr = np.asarray(value)
    except (TypeError, ValueError) as e:  # ragged lists and the like
        raise TypeError(f"Batch field {name!r}: expected an array, got {type(value).__name__} ({e})") from None
    kinds = _ACCEPTED_KINDS[name]
    if arr.dtype.kind not in kinds:
        raise TypeError(f"Batch field {name!r}: expected {_KIND_NAMES[kinds]} (stored as {FIELDS[name]}), "
                        f"got dtype {arr.dtype}")  # fmt: skip
    out = np.array(arr, dtype=FIELDS[name], order="C", copy=True)
    if arr.dtype.kind in "iu" and FIELDS[name].kind in "iu" and not np.array_equal(out, arr):
        raise ValueError(f"Batch field {name!r}: values do not fit in {FIELDS[name]}")
    out.setflags(write=False)
    return out


class Batch:
    """One batch of transitions with their episode structure (see the module docstring).

    Build one with `Batch.from_arrays`, `Batch.from_episode` or `Batch.empty`; the
    constructor is the same as `from_arrays` and validates too.

    Attributes:
        obs: ``(n, d)`` float32, the observation a transition starts from.
        action: ``(n,)`` int64, the discrete action taken.
        cost: ``(n,)`` float64, the transition's cost (lower is better).
        next_obs: ``(n, d)`` float32, the observation it ends in.
        terminal: ``(n,)`` bool, MDP terminal: the target does not bootstrap.
        truncated: ``(n,)`` bool, time limit: the episode stopped but the target bootstraps.
        episode_id: ``(n,)`` int64, the episode the row belongs to.
        step: ``(n,)`` int64, the row's index within its episode.
        synthetic: ``(n,)`` bool, the transition came from a learned model, not the system.
    """

    __slots__ = (*FIELDS, "_bounds")

    obs: np.ndarray
    action: np.ndarray
    cost: np.ndarray
    next_obs: np.ndarray
    terminal: np.ndarray
    truncated: np.ndarray
    episode_id: np.ndarray
    step: np.ndarray
    synthetic: np.ndarray

    def __init__(self, *, obs: Any, action: Any, cost: Any, next_obs: Any, terminal: Any, truncated: Any,
                 episode_id: Any, step: Any, synthetic: Any = False):  # fmt: skip
        values = {"obs": obs, "action": action, "cost": cost, "next_obs": next_obs, "terminal": terminal,
                  "truncated": truncated, "episode_id": episode_id, "step": step, "synthetic": synthetic}  # fmt: skip
        if np.ndim(synthetic) == 0 and isinstance(synthetic, bool | np.bool_):
            values["synthetic"] = np.full(np.shape(action)[:1] or (0,), bool(synthetic))
        arrays = {name: _as_field(name, v) for name, v in values.items()}
        starts = _validate(arrays)
        for name, arr in arrays.items():
            object.__setattr__(self, name, arr)
        object.__setattr__(self, "_bounds", starts)

    @classmethod
    def _trusted(cls, arrays: dict[str, np.ndarray]) -> Batch:
        """A batch from arrays already known valid and read-only (views, selections)."""
        self = object.__new__(cls)
        for name in FIELDS:
            object.__setattr__(self, name, arrays[name])
        object.__setattr__(self, "_bounds", None)
        return self

    def __setattr__(self, name: str, value: Any) -> None:
        raise AttributeError(f"Batch is immutable; use append or from_arrays to make a new one (tried to set {name!r})")

    # -- constructors --------------------------------------------------------------------------
    @classmethod
    def from_arrays(cls, *, obs: Any, action: Any, cost: Any, next_obs: Any, terminal: Any, truncated: Any,
                    episode_id: Any, step: Any, synthetic: Any = False) -> Batch:  # fmt: skip
        """A validated batch from per-transition arrays (copied; the batch owns its data).

        Args:
            obs: ``(n, d)`` observations (any real dtype; stored as float32).
            action: ``(n,)`` integer actions.
            cost: ``(n,)`` costs (stored as float64).
            next_obs: ``(n, d)`` next observations.
            terminal: ``(n,)`` bool MDP-terminal flags.
            truncated: ``(n,)`` bool time-limit flags.
            episode_id: ``(n,)`` integer episode ids, non-negative, strictly increasing per episode.
            step: ``(n,)`` integer step indices, 0, 1, 2, ... within each episode.
            synthetic: ``(n,)`` bool, or one bool for every row (default False).

        Raises:
            TypeError: a field of the wrong kind (e.g. float actions, int flags).
            ValueError: wrong shapes, non-finite values, broken episode structure; the
                message names the field, what was expected and what was found.
        """
        return cls(obs=obs, action=action, cost=cost, next_obs=next_obs, terminal=terminal, truncated=truncated,
                   episode_id=episode_id, step=step, synthetic=synthetic)  # fmt: skip

    @classmethod
    def from_episode(cls, observations: Any, action: Any, cost: Any, *, terminal: bool = False,
                     truncated: bool = False, episode_id: int = 0, synthetic: bool = False) -> Batch:  # fmt: skip
        """One episode from its T + 1 observations, T actions and T costs.

        Args:
            observations: ``(T + 1, d)`` observations ``o_0 .. o_T``.
            action: ``(T,)`` actions. cost: ``(T,)`` costs.
            terminal: the last transition entered an MDP terminal.
            truncated: the episode was cut by a time limit (ignored where `terminal`).
            episode_id: the episode's id. synthetic: a model-generated episode.
        """
        o = np.asarray(observations)
        t = np.shape(action)[0] if np.ndim(action) else 0
        if o.ndim != 2 or o.shape[0] != t + 1:
            raise ValueError(f"Batch.from_episode: expected observations of shape (T + 1, d) = ({t + 1}, d) "
                             f"for {t} actions, got shape {o.shape}")  # fmt: skip
        last = np.zeros(t, dtype=bool)
        if t:
            last[-1] = True
        return cls(obs=o[:-1], action=action, cost=cost, next_obs=o[1:], terminal=last & bool(terminal),
                   truncated=last & bool(truncated) & (not terminal), episode_id=np.full(t, episode_id),
                   step=np.arange(t), synthetic=synthetic)  # fmt: skip

    @classmethod
    def empty(cls, obs_dim: int) -> Batch:
        """A batch with no transitions and observations of size `obs_dim`."""
        z = np.zeros((0, check_integer(obs_dim, "obs_dim", context="Batch.empty: ")))
        e = np.zeros(0, dtype=np.int64)
        f = np.zeros(0, dtype=bool)
        return cls(obs=z, action=e, cost=z[:, 0], next_obs=z, terminal=f, truncated=f, episode_id=e, step=e,
                   synthetic=f)  # fmt: skip

    # -- size and structure --------------------------------------------------------------------
    def __len__(self) -> int:
        return self.action.shape[0]

    @property
    def obs_dim(self) -> int:
        """The size d of one observation."""
        return self.obs.shape[1]

    def _starts(self) -> np.ndarray:
        if self._bounds is None:
            object.__setattr__(self, "_bounds", _episode_starts(self.episode_id))
        return self._bounds

    @property
    def n_episodes(self) -> int:
        """The number of episodes (an unfinished last episode counts)."""
        return len(self._starts())

    def episode_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Row ranges of the episodes, in order: episode k is rows ``starts[k]:stops[k]``.

        Returns:
            ``(starts, stops)``, two int64 arrays of length `n_episodes`.
        """
        starts = self._starts()
        stops = np.append(starts[1:], len(self)).astype(np.int64) if len(starts) else starts.copy()
        return starts.copy(), stops

    def episode_lengths(self) -> np.ndarray:
        """The number of transitions of each episode, int64, in order."""
        starts, stops = self.episode_bounds()
        return stops - starts

    def episodes(self) -> Iterator[Batch]:
        """The episodes in order, each a `Batch` viewing this one's rows (no copy)."""
        starts, stops = self.episode_bounds()
        for a, b in zip(starts.tolist(), stops.tolist()):
            yield self._rows(slice(a, b))

    def _rows(self, index: slice | np.ndarray) -> Batch:
        arrays = {}
        for name in FIELDS:
            arr = getattr(self, name)[index]
            arr.setflags(write=False)  # fancy indexing copies, and copies come back writable
            arrays[name] = arr
        return Batch._trusted(arrays)

    def select_episodes(self, which: Any) -> Batch:
        """The episodes picked by `which`, keeping their ids and order.

        Args:
            which: a bool mask of length `n_episodes`, or integer positions (0-based, in
                episode order; not episode ids). Positions are taken in increasing order.
        """
        which = np.asarray(which)
        n = self.n_episodes
        if which.dtype.kind == "b":
            if which.shape != (n,):
                raise ValueError(f"select_episodes: expected a bool mask of shape ({n},), got shape {which.shape}")
            keep = which
        elif which.dtype.kind in "iu" and which.ndim <= 1:
            which = which.reshape(-1)
            if which.size and (which.min() < -n or which.max() >= n):
                raise ValueError(f"select_episodes: positions must lie in -{n}..{n - 1}, got {which.tolist()}")
            keep = np.zeros(n, dtype=bool)
            keep[which] = True
        else:
            raise TypeError(f"select_episodes: expected a bool mask or integer positions, got dtype {which.dtype}")
        starts, stops = self.episode_bounds()
        rows = np.repeat(keep, stops - starts)
        return self._rows(np.flatnonzero(rows))

    def real(self) -> Batch:
        """The real (not model-generated) episodes only."""
        starts, _ = self.episode_bounds()
        return self.select_episodes(~self.synthetic[starts])

    def decisions(self, period: int, gamma: float) -> Batch:
        """The batch one decision per row, for a policy that held each action `period` steps.

        A policy with a decision period (`brl_mujoco.data.collect_episodes`'s ``action_repeat``)
        chooses at steps 0, period, 2 period, ... of each episode and holds the action in between.
        Its hold from step t is one transition of the semi-MDP (Sutton, Precup and Singh 1999):
        ``obs[t]``, the held action, the cost ``sum_i gamma^i cost[t + i]`` over the held steps,
        and the observation where the hold ended, with that step's terminal and truncated flags;
        a fitted-Q backup with discount ``gamma ** period`` on these rows is then exact. (A hold
        cut short by the time limit bootstraps with ``gamma ** period`` too; a terminal one does
        not bootstrap.) ``step`` becomes the decision's index in its episode.

        Args:
            period: the decision period in steps (>= 1; 1 returns this batch).
            gamma: the discount per step, in [0, 1].

        Raises:
            ValueError: a bad `period` or `gamma`, or an action that changes inside a hold (the
                batch was not collected with this decision period); the message names the row.
        """
        period = check_integer(period, "period", context="Batch.decisions: ")
        if not isinstance(gamma, int | float | np.floating) or not 0.0 <= gamma <= 1.0:
            raise ValueError(f"Batch.decisions: gamma must be a number in [0, 1], got {gamma!r}")
        if period == 1 or len(self) == 0:
            return self
        phase = self.step % period
        first = np.flatnonzero(phase == 0)  # each hold's first row; an episode's rows start at step 0
        hold = np.cumsum(phase == 0) - 1  # row -> its hold
        changed = self.action != self.action[first][hold]
        if changed.any():
            r = int(np.flatnonzero(changed)[0])
            raise ValueError(f"Batch.decisions: the action changes inside a hold of period {period} at row {r} "
                             f"(episode {int(self.episode_id[r])}, step {int(self.step[r])}): this batch was not "
                             f"collected with action_repeat={period}")  # fmt: skip
        last = np.r_[first[1:], len(self)] - 1
        arrays = {"obs": self.obs[first], "action": self.action[first],
                  "cost": np.add.reduceat(self.cost * float(gamma) ** phase, first), "next_obs": self.next_obs[last],
                  "terminal": self.terminal[last], "truncated": self.truncated[last],
                  "episode_id": self.episode_id[first], "step": self.step[first] // period,
                  "synthetic": self.synthetic[first]}  # fmt: skip
        for arr in arrays.values():
            arr.setflags(write=False)
        return Batch._trusted(arrays)

    @property
    def n_synthetic(self) -> int:
        """The number of synthetic transitions."""
        return int(self.synthetic.sum())

    @property
    def reward(self) -> np.ndarray:
        """``-cost``, for learners that maximise rewards (a new array)."""
        return -self.cost

    # -- growth ---------------------------------------------------------------------------------
    def append(self, other: Batch) -> Batch:
        """A new batch: this one's rows, then `other`'s, with `other`'s episodes renumbered.

        This batch keeps its episode ids; `other`'s k-th episode becomes episode
        ``max(self.episode_id) + 1 + k`` (or ``k`` when this batch is empty), so ids never
        collide and keep increasing. Neither input changes (growth by copy: O(len) per call).

        Raises:
            TypeError: `other` is not a Batch.
            ValueError: the observation sizes differ.
        """
        if not isinstance(other, Batch):
            raise TypeError(f"Batch.append: expected a Batch, got {type(other).__name__}")
        if other.obs_dim != self.obs_dim:
            raise ValueError(f"Batch.append: obs_dim differs: this batch has {self.obs_dim}, the other {other.obs_dim}")
        if len(other) == 0:
            return self
        base = int(self.episode_id[-1]) + 1 if len(self) else 0
        starts, stops = other.episode_bounds()
        new_ids = np.repeat(base + np.arange(len(starts), dtype=np.int64), stops - starts)
        arrays = {}
        for name in FIELDS:
            part = new_ids if name == "episode_id" else getattr(other, name)
            arr = np.concatenate([getattr(self, name), part])
            arr.setflags(write=False)
            arrays[name] = arr
        return Batch._trusted(arrays)

    # -- identity -------------------------------------------------------------------------------
    def arrays(self) -> dict[str, np.ndarray]:
        """The fields by name, in `FIELDS` order (the batch's own read-only arrays)."""
        return {name: getattr(self, name) for name in FIELDS}

    def digest(self) -> str:
        """SHA-256 (hex) over every field's name, dtype, shape and bytes: equal iff bit-identical."""
        h = hashlib.sha256()
        for name, arr in self.arrays().items():
            h.update(f"{name}:{arr.dtype.str}:{arr.shape};".encode())
            h.update(np.ascontiguousarray(arr).tobytes())
        return h.hexdigest()

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Batch):
            return NotImplemented
        return all(
            a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()
            for a, b in zip(self.arrays().values(), other.arrays().values())
        )

    def __copy__(self) -> Batch:
        return self  # immutable, like a tuple

    def __deepcopy__(self, memo: dict) -> Batch:
        return self

    def __reduce__(self) -> tuple:
        # For in-memory transport (multiprocessing, Ray); files never pickle (see io.py).
        return _from_arrays, (self.arrays(),)

    __hash__ = None  # type: ignore[assignment]  # mutable-looking container of arrays: unhashable

    def __repr__(self) -> str:
        return (f"Batch(n={len(self)}, obs_dim={self.obs_dim}, n_episodes={self.n_episodes}, "
                f"terminal={int(self.terminal.sum())}, truncated={int(self.truncated.sum())}, "
                f"synthetic={self.n_synthetic})")  # fmt: skip


def _from_arrays(arrays: dict[str, np.ndarray]) -> Batch:
    return Batch.from_arrays(**arrays)


def _episode_starts(episode_id: np.ndarray) -> np.ndarray:
    if len(episode_id) == 0:
        return np.zeros(0, dtype=np.int64)
    return np.flatnonzero(np.r_[True, episode_id[1:] != episode_id[:-1]]).astype(np.int64)


def _validate(a: dict[str, np.ndarray]) -> np.ndarray:
    """Check shapes, values and episode structure; return the episode start rows."""
    obs, next_obs = a["obs"], a["next_obs"]
    if obs.ndim != 2 or obs.shape[1] < 1:
        raise ValueError(f"Batch field 'obs': expected shape (n, d) with d >= 1, got shape {obs.shape}")
    n = obs.shape[0]
    if next_obs.shape != obs.shape:
        raise ValueError(f"Batch field 'next_obs': expected shape {obs.shape} (as obs), got shape {next_obs.shape}")
    for name in ("action", "cost", "terminal", "truncated", "episode_id", "step", "synthetic"):
        if a[name].shape != (n,):
            raise ValueError(
                f"Batch field {name!r}: expected shape ({n},) (one per transition), got shape {a[name].shape}"
            )
    for name in ("obs", "next_obs", "cost"):
        bad = ~np.isfinite(a[name])
        if bad.any():
            rows = bad.any(axis=1) if bad.ndim == 2 else bad
            raise ValueError(f"Batch field {name!r}: expected finite values, got {int(bad.sum())} NaN/inf "
                             f"(rows {_first_rows(rows)})")  # fmt: skip
    both = a["terminal"] & a["truncated"]
    if both.any():
        raise ValueError(f"Batch fields 'terminal'/'truncated': expected at most one per row (terminal wins: set "
                         f"truncated=False), got both at rows {_first_rows(both)}")  # fmt: skip
    eid, step = a["episode_id"], a["step"]
    if (eid < 0).any():
        raise ValueError(
            f"Batch field 'episode_id': expected ids >= 0, got negative ids at rows {_first_rows(eid < 0)}"
        )
    starts = _episode_starts(eid)
    if n == 0:
        return starts
    run_ids = eid[starts]
    if len(np.unique(run_ids)) != len(run_ids):
        ids, counts = np.unique(run_ids, return_counts=True)
        dup = int(ids[counts > 1][0])
        runs = starts[run_ids == dup]
        raise ValueError(f"Batch field 'episode_id': expected each episode's rows to be contiguous, got episode "
                         f"{dup} in {len(runs)} separate runs (starting at rows {', '.join(map(str, runs[:3]))})")  # fmt: skip
    if (np.diff(run_ids) <= 0).any():
        k = int(np.flatnonzero(np.diff(run_ids) <= 0)[0])
        raise ValueError(f"Batch field 'episode_id': expected ids to increase from one episode to the next, got "
                         f"episode {int(run_ids[k + 1])} (row {int(starts[k + 1])}) after episode {int(run_ids[k])}")  # fmt: skip
    is_start = np.zeros(n, dtype=bool)
    is_start[starts] = True
    expected_step = np.arange(n) - np.repeat(starts, np.diff(np.append(starts, n)))
    if not np.array_equal(step, expected_step):
        r = int(np.flatnonzero(step != expected_step)[0])
        raise ValueError(f"Batch field 'step': expected 0, 1, 2, ... within each episode, got step {int(step[r])} at "
                         f"row {r} (episode {int(eid[r])}, expected step {int(expected_step[r])})")  # fmt: skip
    is_last = np.r_[is_start[1:], True]
    for name in ("terminal", "truncated"):
        early = a[name] & ~is_last
        if early.any():
            raise ValueError(f"Batch field {name!r}: expected only on an episode's last row, got it at rows "
                             f"{_first_rows(early)} that episodes continue after")  # fmt: skip
    mixed = a["synthetic"] != np.repeat(a["synthetic"][starts], np.diff(np.append(starts, n)))
    if mixed.any():
        raise ValueError(f"Batch field 'synthetic': expected one value per episode (an episode is all real or all "
                         f"model-generated), got mixed episodes at rows {_first_rows(mixed)}")  # fmt: skip
    # Time consistency: inside an episode, a transition starts where the previous one ended.
    inner = ~is_last
    broken = inner & np.r_[~np.all(next_obs[:-1] == obs[1:], axis=1), False]
    if broken.any():
        r = int(np.flatnonzero(broken)[0])
        raise ValueError(f"Batch fields 'next_obs'/'obs': expected next_obs[t] == obs[t + 1] within an episode, got "
                         f"next_obs[{r}]={next_obs[r].tolist()} but obs[{r + 1}]={obs[r + 1].tolist()} "
                         f"(episode {int(eid[r])})")  # fmt: skip
    return starts
