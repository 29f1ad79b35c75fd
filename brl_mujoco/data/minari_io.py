"""Minari interop: a `Batch` as a Minari dataset and back (Minari 0.5, its HDF5 storage).

Mapping (Minari stores one episode as T + 1 observations and T actions, rewards and flags):

- ``observations`` = the episode's ``obs`` rows followed by its last ``next_obs`` (so
  ``next_obs[t] == observations[t + 1]``, the `Batch` invariant, holds both ways);
- ``rewards`` = ``-cost`` (our cost convention; negation is exact, so costs round-trip bit for bit);
- ``terminations`` = ``terminal`` and ``truncations`` = ``truncated``, kept apart (a time limit
  still bootstraps);
- each episode's metadata keeps our ``episode_id`` and ``synthetic`` flag, and the dataset's
  metadata the batch file's ``seed`` and ``extra`` (``brl_seed``, ``brl_extra``), so a round trip
  gives an identical batch and header; a dataset written by another tool numbers its episodes
  0, 1, 2, ..., has no synthetic ones, no seed, and ``extra`` naming the dataset.

The dataset's ``env_spec`` is the registered Gymnasium spec of the environment id given at
export (e.g. ``brl/MountainCar-v0``, whose string entry point imports brl_mujoco), so
``minari.load_dataset(id).recover_environment()`` builds our environment.

Minari keeps datasets under one root folder, ``MINARI_DATASETS_PATH`` (default
``~/.minari/datasets``); every function here takes ``data_path`` to use another root for the
call (it sets that variable while it runs, so calls with different roots must not run in
parallel threads of one process). An export is written in a hidden folder of the root and
renamed into place, so a killed export leaves no half dataset under the id.

Minari is optional: it is imported when a function here is called, with an install hint if
it is missing (``pip install 'brl_mujoco[minari]'``).
"""

from __future__ import annotations

import errno
import json
import os
import re
import secrets
import shutil
import tempfile
import warnings
from collections.abc import Collection, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from brl_mujoco.data.batch import Batch
from brl_mujoco.data.io import _package_version, space_to_json
from brl_mujoco.validation import is_integer

__all__ = ["DATASET_ID_RULE", "export_minari", "load_minari", "minari_dataset_path"]

_ENV_VAR = "MINARI_DATASETS_PATH"
# Minari's dataset id: (namespace/)name-vN; the version is required here, as load_dataset needs it,
# and an empty namespace part ('a//b') is refused (Minari would store it under another id).
_DATASET_ID = re.compile(r"^(?!.*//)(?:[-_\w][-_\w/]*[-_\w]+/)?[-_\w]+?-v\d+$")
DATASET_ID_RULE = ("a Minari dataset id is (namespace/)name-vN: letters, digits, '-' and '_', a version after '-v', "
                   "an optional namespace of at least 2 characters ('/' separates its parts), "
                   "e.g. 'brl/mountaincar-nfq-v0'")  # fmt: skip
_EPISODE_ID_KEY, _SYNTHETIC_KEY = "brl_episode_id", "brl_synthetic"
_SEED_KEY, _EXTRA_KEY = "brl_seed", "brl_extra"
_EXPORT_PREFIX = ".brl-export-"  # hidden: Minari's listings skip folders whose names start with '.'


def _minari() -> Any:
    try:
        import minari
    except ImportError:
        raise ImportError("Minari interop needs the minari package with HDF5 storage: "
                          "pip install 'brl_mujoco[minari]' (or pip install 'minari[hdf5]')") from None  # fmt: skip
    return minari


def _datasets_root(data_path: str | os.PathLike[str] | None) -> Path:
    """The datasets root Minari uses for `data_path` (as `_root` sets it), without creating it."""
    if data_path is not None:
        return Path(data_path).resolve()
    env = os.environ.get(_ENV_VAR)
    return Path(env).resolve() if env is not None else Path.home() / ".minari" / "datasets"


def minari_dataset_path(dataset_id: str, *, data_path: str | os.PathLike[str] | None = None) -> Path:
    """The folder Minari keeps dataset `dataset_id` in (it may not exist): ``<root>/<dataset_id>``.

    Args:
        dataset_id: Minari's ``(namespace/)name-vN`` (`DATASET_ID_RULE`).
        data_path: the datasets root (default: ``MINARI_DATASETS_PATH`` or ``~/.minari/datasets``).

    Raises:
        ValueError: a malformed dataset id, the message stating the rule.
    """
    if not isinstance(dataset_id, str) or not _DATASET_ID.fullmatch(dataset_id):
        raise ValueError(f"{dataset_id!r} is not a valid dataset id: {DATASET_ID_RULE}")
    return _datasets_root(data_path) / dataset_id


@contextmanager
def _root(data_path: str | os.PathLike[str] | None) -> Iterator[None]:
    """Point Minari at `data_path` for the block (Minari reads its root from the environment only)."""
    if data_path is None:
        yield
        return
    old = os.environ.get(_ENV_VAR)
    os.environ[_ENV_VAR] = str(Path(data_path).resolve())
    try:
        yield
    finally:
        if old is None:
            os.environ.pop(_ENV_VAR, None)
        else:
            os.environ[_ENV_VAR] = old


def export_minari(batch: Batch, dataset_id: str, env_id: str, *, data_path: str | os.PathLike[str] | None = None,
                  seed: int | None = None, extra: dict[str, Any] | None = None, overwrite: bool = False,
                  algorithm_name: str | None = None, author: str | None = None, author_email: str | None = None,
                  code_permalink: str | None = None, description: str | None = None) -> Any:  # fmt: skip
    """Write `batch` as a Minari dataset of environment `env_id`.

    Args:
        batch: the transitions (episodes in order; an unfinished last episode is kept as one
            with neither flag set).
        dataset_id: Minari's ``(namespace/)name-vN`` (`DATASET_ID_RULE`), e.g.
            ``"brl/mountaincar-random-v0"``.
        env_id: the registered Gymnasium id the batch was collected on (``"brl/MountainCar-v0"``);
            its spec becomes the dataset's ``env_spec``.
        data_path: the datasets root for this call (default: ``MINARI_DATASETS_PATH`` or
            ``~/.minari/datasets``).
        seed: the collection seed (a batch file header's ``seed``), kept as ``brl_seed``.
        extra: JSON metadata (a batch file header's ``extra``), kept as ``brl_extra``.
        overwrite: replace an existing dataset of that id; the old one stays in place until the
            new one is complete.
        algorithm_name, author, author_email, code_permalink, description: Minari's metadata.

    Returns:
        The `minari.MinariDataset` written.

    Raises:
        ImportError: minari (with h5py) is not installed.
        TypeError: `batch` is not a Batch, a non-integer `seed`, or non-JSON `extra`.
        ValueError: a malformed dataset id, an existing one (without `overwrite`), an unknown
            env id, or a batch whose observation size or actions do not fit the environment's spaces.
    """
    if not isinstance(batch, Batch):
        raise TypeError(f"export_minari: expected a Batch, got {type(batch).__name__}")
    try:
        final = minari_dataset_path(dataset_id, data_path=data_path)
    except ValueError as e:
        raise ValueError(f"export_minari: {e}") from None
    if seed is not None and not is_integer(seed):
        raise TypeError(f"export_minari: seed must be an integer or None, got {seed!r}")
    extra = {} if extra is None else extra
    try:
        json.dumps(extra, allow_nan=False)
    except (TypeError, ValueError) as e:
        raise TypeError(f"export_minari: extra must be JSON-serialisable: {e}") from None
    if final.exists() and not overwrite:
        raise ValueError(_exists_message(dataset_id, final))
    minari = _minari()
    import gymnasium as gym
    from minari.data_collector.episode_buffer import EpisodeBuffer

    try:
        gym.spec(env_id)
    except gym.error.Error as e:
        raise ValueError(f"export_minari: unknown environment id {env_id!r} ({e})") from None
    env = gym.make(env_id)
    try:
        obs_space, act_space = env.observation_space, env.action_space
        if not isinstance(act_space, gym.spaces.Discrete) or obs_space.shape != (batch.obs_dim,):
            raise ValueError(f"export_minari: {env_id} has observations {obs_space} and actions {act_space}; the "
                             f"batch has {batch.obs_dim} observation features and discrete actions")  # fmt: skip
        bad = (batch.action < 0) | (batch.action >= act_space.n)
        if bad.any():
            raise ValueError(f"export_minari: actions {np.unique(batch.action[bad]).tolist()} lie outside "
                             f"0..{act_space.n - 1} ({env_id}'s action space {act_space})")  # fmt: skip
        buffers = []
        for k, ep in enumerate(batch.episodes()):
            buffers.append(EpisodeBuffer(
                id=k, observations=np.concatenate([ep.obs, ep.next_obs[-1:]]),
                actions=ep.action + int(act_space.start),  # Batch actions index the set; the space may not start at 0
                rewards=-ep.cost, terminations=np.array(ep.terminal), truncations=np.array(ep.truncated),
            ))  # fmt: skip
        root = _datasets_root(data_path)
        root.mkdir(parents=True, exist_ok=True)
        staging = Path(tempfile.mkdtemp(prefix=_EXPORT_PREFIX, dir=root))
        try:
            with _root(staging), warnings.catch_warnings():
                # Minari nags about each missing piece of optional metadata; that is the caller's choice.
                warnings.filterwarnings("ignore", message=r"`\w+` is set to None", category=UserWarning)
                try:
                    written = minari.create_dataset_from_buffers(
                        dataset_id, buffers, env=env, algorithm_name=algorithm_name, author=author,
                        author_email=author_email, code_permalink=code_permalink, description=description,
                        requirements=[f"brl_mujoco>={_package_version()}"], data_format="hdf5",
                    )  # fmt: skip
                except ValueError as e:
                    raise ValueError(f"export_minari: {e}") from None
                written.storage.update_metadata({_SEED_KEY: None if seed is None else int(seed), _EXTRA_KEY: extra})
                if buffers:
                    starts, _ = batch.episode_bounds()
                    written.storage.update_episode_metadata(
                        [{_EPISODE_ID_KEY: int(batch.episode_id[s]), _SYNTHETIC_KEY: bool(batch.synthetic[s])}
                         for s in starts.tolist()], range(len(buffers)))  # fmt: skip
            _move_into_place(staging / dataset_id, final, dataset_id, overwrite)
        finally:
            shutil.rmtree(staging, ignore_errors=True)
    finally:
        env.close()
    with _root(root):
        from minari.namespace import create_namespace, list_local_namespaces

        namespace = dataset_id.rpartition("/")[0]
        if namespace and namespace not in list_local_namespaces():  # as Minari's own create_dataset does
            create_namespace(namespace)
        return minari.load_dataset(dataset_id)


def _exists_message(dataset_id: str, path: Path) -> str:
    return (f"export_minari: Minari dataset {dataset_id!r} already exists at {path}; choose another name or version, "
            "or pass overwrite=True to replace it")  # fmt: skip


def _move_into_place(src: Path, dst: Path, dataset_id: str, overwrite: bool) -> None:
    """Rename the complete dataset folder `src` to `dst` (same file system), the old `dst` kept until then."""
    dst.parent.mkdir(parents=True, exist_ok=True)
    old = None
    if overwrite and dst.exists():
        old = dst.with_name(f"{_EXPORT_PREFIX}old-{secrets.token_hex(4)}-{dst.name}")
        os.rename(dst, old)
    try:
        os.rename(src, dst)  # refused if another process put a dataset there meanwhile
    except OSError as e:
        if old is not None:
            os.rename(old, dst)
        if e.errno in (errno.EEXIST, errno.ENOTEMPTY):
            raise ValueError(_exists_message(dataset_id, dst)) from None
        raise
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def load_minari(dataset: Any, *, data_path: str | os.PathLike[str] | None = None,
                expect_task_ids: Collection[str] | None = None) -> tuple[Batch, dict[str, Any]]:  # fmt: skip
    """Read a Minari dataset (ours or any with flat `Box` observations and `Discrete` actions) as a `Batch`.

    Args:
        dataset: a `minari.MinariDataset`, or a dataset id found under the root.
        data_path: the datasets root for an id (default: ``MINARI_DATASETS_PATH`` or
            ``~/.minari/datasets``).
        expect_task_ids: if given, the environment ids the dataset's ``env_spec`` may name;
            checked before any episode is read.

    Returns:
        ``(batch, header)``: ``cost = -reward``; terminal and truncated from Minari's
        terminations and truncations (truncated dropped where terminal is set, as in
        `Batch`). The header mirrors `brl_mujoco.data.read_header`'s keys where Minari knows
        them: ``task_id`` and ``task_version`` (from ``env_spec``, None without one),
        ``observation_space`` and ``action_space`` (JSON descriptions), ``seed`` and ``extra``
        (as `export_minari` kept them; None and ``{"minari_dataset": id}`` for a dataset of
        another tool), ``dataset_id``, ``minari_version``, ``n_transitions``, ``n_episodes``.

    Raises:
        ImportError: minari is not installed.
        FileNotFoundError: no dataset of that id under the root.
        TypeError: spaces other than a flat Box and Discrete.
        ValueError: a malformed dataset id, an environment not in `expect_task_ids`, or episodes
            that do not form a valid `Batch` (e.g. a flag before the last step).
    """
    minari = _minari()
    import gymnasium as gym

    if isinstance(dataset, str):
        try:
            minari_dataset_path(dataset)
        except ValueError as e:
            raise ValueError(f"load_minari: {e}") from None
        with _root(data_path):
            try:
                dataset = minari.load_dataset(dataset)
            except FileNotFoundError:
                raise
            except (OSError, ValueError, KeyError, TypeError) as e:  # a half-written or foreign folder
                raise ValueError(f"load_minari: {minari_dataset_path(dataset, data_path=data_path)} is not a readable "
                                 f"Minari dataset ({type(e).__name__}: {e})") from None  # fmt: skip
    spec = dataset.env_spec
    if expect_task_ids is not None and (spec is None or spec.id not in expect_task_ids):
        found = "has no environment spec" if spec is None else f"was collected on environment {spec.id!r}"
        raise ValueError(f"load_minari: dataset {dataset.id!r} {found}; expected one of {sorted(expect_task_ids)}")
    obs_space, act_space = dataset.observation_space, dataset.action_space
    if not (isinstance(obs_space, gym.spaces.Box) and len(obs_space.shape) == 1) or not isinstance(
        act_space, gym.spaces.Discrete
    ):
        raise TypeError(f"load_minari: {dataset.id} has observations {obs_space} and actions {act_space}; a Batch "
                        "needs a flat Box and Discrete actions")  # fmt: skip
    d = int(obs_space.shape[0])
    indices = [int(i) for i in dataset.episode_indices]
    metas = list(dataset.storage.get_episode_metadata(indices)) if indices else []
    parts: dict[str, list[np.ndarray]] = {k: [] for k in ("obs", "action", "cost", "next_obs", "terminal",
                                                          "truncated", "episode_id", "step", "synthetic")}  # fmt: skip
    for k, (ep, meta) in enumerate(zip(dataset.iterate_episodes(indices), metas)):
        o = np.asarray(ep.observations)
        t = len(ep.rewards)
        if o.shape != (t + 1, d):
            raise ValueError(f"load_minari: {dataset.id} episode {ep.id}: expected {t + 1} observations of size {d} "
                             f"for {t} steps, got shape {o.shape}")  # fmt: skip
        term = np.asarray(ep.terminations, dtype=bool)
        eid = int(meta.get(_EPISODE_ID_KEY, k))
        parts["obs"].append(o[:-1])
        parts["next_obs"].append(o[1:])
        parts["action"].append(np.asarray(ep.actions).astype(np.int64) - int(act_space.start))
        parts["cost"].append(-np.asarray(ep.rewards, dtype=np.float64))
        parts["terminal"].append(term)
        parts["truncated"].append(np.asarray(ep.truncations, dtype=bool) & ~term)
        parts["episode_id"].append(np.full(t, eid, dtype=np.int64))
        parts["step"].append(np.arange(t, dtype=np.int64))
        parts["synthetic"].append(np.full(t, bool(meta.get(_SYNTHETIC_KEY, False))))
    if not parts["obs"]:
        batch = Batch.empty(d)
    else:
        batch = Batch.from_arrays(**{k: np.concatenate(v) for k, v in parts.items()})
    metadata = dataset.storage.metadata
    ours = _EXTRA_KEY in metadata
    header = {
        "task_id": spec.id if spec is not None else None,
        "task_version": spec.version if spec is not None else None,
        "observation_space": space_to_json(obs_space), "action_space": space_to_json(act_space),
        "seed": metadata.get(_SEED_KEY) if ours else None,
        "extra": metadata[_EXTRA_KEY] if ours else {"minari_dataset": dataset.id},
        "dataset_id": dataset.id, "minari_version": dataset.minari_version,
        "n_transitions": len(batch), "n_episodes": batch.n_episodes,
    }  # fmt: skip
    return batch, header
