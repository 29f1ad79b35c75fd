"""Batch files: one ``.npz`` holding the arrays and a JSON header, never a pickle.

Layout: one ``<field>.npy`` entry per `Batch` field (`batch.FIELDS`, stored dtypes) and a
``header.npy`` entry, a 0-d unicode array holding the header as JSON text. Keeping the header
inside the archive makes a batch file one unit: it is replaced atomically and cannot lose its
metadata. The entries are written as `numpy.savez` writes them (``np.lib.format.write_array``
with ``allow_pickle=False`` into a zip), but with a fixed zip timestamp, so the same batch
and header give the same bytes (a file's SHA-256 is reproducible).

Header (``format_version`` 1)::

    {"format": "brl_mujoco.batch", "format_version": 1,
     "task_id": "brl/MountainCar-v0", "task_version": 0,
     "observation_space": {"type": "Box", "shape": [2], "dtype": "float32", "low": [...], "high": [...]},
     "action_space": {"type": "Discrete", "n": 2, "start": 0},
     "seed": 0, "package_version": "0.1.0",
     "n_transitions": 600, "n_episodes": 2, "obs_dim": 2,
     "arrays": {"obs": {"dtype": "<f4", "shape": [600, 2], "sha256": "..."}, ...},
     "extra": {...}}

Infinite Box bounds are written as the strings ``"inf"`` / ``"-inf"`` (JSON has no infinity).
Writes are atomic: a temporary file in the target's folder, fsync, `os.replace`, so a killed
write leaves the old file (or none), never half a file. `load_batch` checks everything it can
and raises `BatchFileError` with one line naming the file and the problem.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from brl_mujoco.data.atomic import atomic_path
from brl_mujoco.data.batch import FIELDS, Batch
from brl_mujoco.validation import is_integer

__all__ = ["FORMAT", "FORMAT_VERSION", "BatchFileError", "load_batch", "read_header", "save_batch",
           "space_from_json", "space_to_json"]  # fmt: skip

FORMAT = "brl_mujoco.batch"
FORMAT_VERSION = 1
_HEADER = "header"
_ZIP_TIME = (1980, 1, 1, 0, 0, 0)  # the zip epoch: files do not depend on when they were written


class BatchFileError(ValueError):
    """A batch file that cannot be read, is corrupted, or is not what the caller expects."""


def _package_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("brl_mujoco")
    except PackageNotFoundError:  # a checkout without an install
        return "0.0.0+unknown"


def _sha256(arr: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(arr).tobytes()).hexdigest()


def _float(x: float) -> float | str:
    return float(x) if math.isfinite(x) else ("inf" if x > 0 else "-inf" if x < 0 else "nan")


def space_to_json(space: Any) -> dict[str, Any]:
    """A JSON-ready description of a Gymnasium `Box` or `Discrete` space (a dict passes through).

    Raises:
        TypeError: any other kind of space.
    """
    if isinstance(space, dict):
        return json.loads(json.dumps(space, allow_nan=False))  # a checked copy
    import gymnasium as gym

    if isinstance(space, gym.spaces.Box):
        return {"type": "Box", "shape": list(space.shape), "dtype": str(space.dtype),
                "low": [_float(v) for v in space.low.reshape(-1).tolist()],
                "high": [_float(v) for v in space.high.reshape(-1).tolist()]}  # fmt: skip
    if isinstance(space, gym.spaces.Discrete):
        return {"type": "Discrete", "n": int(space.n), "start": int(space.start)}
    raise TypeError(f"space_to_json: expected a gymnasium Box or Discrete space (or a dict), got {space!r}")


def space_from_json(desc: dict[str, Any]) -> Any:
    """The Gymnasium space a `space_to_json` description stands for."""
    import gymnasium as gym

    if desc.get("type") == "Box":
        shape, dtype = tuple(desc["shape"]), np.dtype(desc["dtype"])
        # The bounds were written from arrays of `dtype`, so casting back is exact.
        low = np.array([float(v) for v in desc["low"]]).astype(dtype).reshape(shape)
        high = np.array([float(v) for v in desc["high"]]).astype(dtype).reshape(shape)
        return gym.spaces.Box(low, high, shape=shape, dtype=dtype)
    if desc.get("type") == "Discrete":
        return gym.spaces.Discrete(int(desc["n"]), start=int(desc.get("start", 0)))
    raise ValueError(f"space_from_json: unknown space description {desc!r}")


def _check_spaces(batch: Batch, obs_space: dict[str, Any], act_space: dict[str, Any]) -> None:
    if obs_space.get("type") == "Box" and list(obs_space.get("shape", [])) != [batch.obs_dim]:
        raise ValueError(f"save_batch: observation_space has shape {obs_space.get('shape')}, "
                         f"but the batch's observations have size {batch.obs_dim}")  # fmt: skip
    if act_space.get("type") == "Discrete" and len(batch):
        lo, n = int(act_space.get("start", 0)), int(act_space["n"])
        if batch.action.min() < lo or batch.action.max() >= lo + n:
            raise ValueError(f"save_batch: actions lie in {int(batch.action.min())}..{int(batch.action.max())}, "
                             f"outside action_space {lo}..{lo + n - 1}")  # fmt: skip


def save_batch(batch: Batch, path: str | os.PathLike, *, task_id: str, task_version: int, observation_space: Any,
               action_space: Any, seed: int | None, extra: dict[str, Any] | None = None,
               compress: bool = False) -> Path:  # fmt: skip
    """Write `batch` and its header to `path` (exactly that name), atomically.

    Args:
        batch: the batch to save.
        path: the target file (conventionally ``.npz``); its folder must exist.
        task_id: the Gymnasium id it was collected on (``"brl/MountainCar-v0"``).
        task_version: the task's version (bumped on any change to dynamics, costs or observations).
        observation_space: the env's (single) observation space, or its `space_to_json` dict.
        action_space: the env's (single) action space, or its `space_to_json` dict.
        seed: the collection seed (None where there was none).
        extra: more JSON-serialisable metadata (strings, numbers, lists, dicts).
        compress: deflate the entries (smaller, slower).

    Returns:
        The path written.

    Raises:
        TypeError: `batch` is not a Batch, a space of an unsupported kind, or non-JSON `extra`.
        ValueError: spaces that disagree with the batch.
    """
    if not isinstance(batch, Batch):
        raise TypeError(f"save_batch: expected a Batch, got {type(batch).__name__}")
    if not isinstance(task_id, str) or not task_id:
        raise TypeError(f"save_batch: task_id must be a non-empty string, got {task_id!r}")
    if not is_integer(task_version):
        raise TypeError(f"save_batch: task_version must be an integer, got {task_version!r}")
    if seed is not None and not is_integer(seed):
        raise TypeError(f"save_batch: seed must be an integer or None, got {seed!r}")
    obs_space, act_space = space_to_json(observation_space), space_to_json(action_space)
    _check_spaces(batch, obs_space, act_space)
    arrays = batch.arrays()
    header = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "task_id": task_id,
        "task_version": int(task_version),
        "observation_space": obs_space,
        "action_space": act_space,
        "seed": None if seed is None else int(seed),
        "package_version": _package_version(),
        "n_transitions": len(batch),
        "n_episodes": batch.n_episodes,
        "obs_dim": batch.obs_dim,
        "arrays": {k: {"dtype": a.dtype.str, "shape": list(a.shape), "sha256": _sha256(a)} for k, a in arrays.items()},
        "extra": {} if extra is None else extra,
    }
    try:
        text = json.dumps(header, allow_nan=False, sort_keys=True)
    except (TypeError, ValueError) as e:
        raise TypeError(
            f"save_batch: extra must be JSON-serialisable (finite numbers, strings, lists, dicts): {e}"
        ) from None
    entries = {_HEADER: np.array(text), **arrays}

    method = zipfile.ZIP_DEFLATED if compress else zipfile.ZIP_STORED
    path = Path(path)
    with atomic_path(path) as tmp, zipfile.ZipFile(tmp, "w", compression=method, allowZip64=True) as zf:
        for name, arr in entries.items():
            info = zipfile.ZipInfo(f"{name}.npy", date_time=_ZIP_TIME)
            info.compress_type = method
            info.external_attr = 0o644 << 16
            with zf.open(info, "w", force_zip64=True) as entry:
                np.lib.format.write_array(entry, arr, allow_pickle=False)
    return path


def _read(path: Path) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Every entry of the file and its parsed header, or BatchFileError."""
    if not path.is_file():
        raise FileNotFoundError(f"batch file {path} does not exist")
    try:
        npz = np.load(path, allow_pickle=False)
        if not isinstance(npz, np.lib.npyio.NpzFile):
            raise BatchFileError(f"{path}: not a batch file (a bare .npy array, not an .npz archive)")
        with npz:
            names = set(npz.files)
            if _HEADER not in names:
                raise BatchFileError(f"{path}: not a batch file (no header entry)")
            entries = {name: npz[name] for name in sorted(names)}
    except BatchFileError:
        raise
    except Exception as e:  # noqa: BLE001  (a garbled archive fails in many ways: zip, zlib, npy; all mean "corrupted")
        raise BatchFileError(f"{path}: unreadable or corrupted ({type(e).__name__}: {e})") from None
    raw = entries.pop(_HEADER)
    try:
        if raw.dtype.kind != "U" or raw.shape != ():
            raise ValueError(f"header entry is a {raw.dtype} array of shape {raw.shape}, not a JSON string")
        header = json.loads(str(raw))
        if not isinstance(header, dict):
            raise TypeError("header is not a JSON object")
    except (TypeError, ValueError) as e:
        raise BatchFileError(f"{path}: corrupted header ({e})") from None
    return entries, header


def _check_header(path: Path, header: dict[str, Any]) -> None:
    if header.get("format") != FORMAT:
        raise BatchFileError(f"{path}: not a batch file (format {header.get('format')!r}, expected {FORMAT!r})")
    version = header.get("format_version")
    if not isinstance(version, int) or version < 1:
        raise BatchFileError(f"{path}: corrupted header (format_version {version!r})")
    if version > FORMAT_VERSION:
        raise BatchFileError(f"{path}: written in batch format version {version}, newer than this library's "
                             f"{FORMAT_VERSION}; upgrade brl_mujoco")  # fmt: skip
    for key in ("task_id", "task_version", "observation_space", "action_space", "seed", "arrays"):
        if key not in header:
            raise BatchFileError(f"{path}: corrupted header (no {key!r})")
    if not isinstance(header["arrays"], dict):
        raise BatchFileError(f"{path}: corrupted header ('arrays' is not an object)")


def read_header(path: str | os.PathLike) -> dict[str, Any]:
    """The header of a batch file (format checked; the arrays are read but not verified)."""
    path = Path(path)
    _, header = _read(path)
    _check_header(path, header)
    return header


def load_batch(path: str | os.PathLike, *, expect_task_id: str | None = None,
               expect_task_version: int | None = None) -> tuple[Batch, dict[str, Any]]:  # fmt: skip
    """Read and verify a batch file written by `save_batch`.

    Checks, in order: the archive reads (zip structure, CRCs, ``.npy`` headers, no pickles);
    the header is a batch header of a known format version; the task is the expected one;
    exactly the expected arrays are present with the recorded and the required dtypes and
    shapes; every array's SHA-256 matches the header; the arrays form a valid `Batch`.

    Args:
        path: the file.
        expect_task_id: if given, the task id the file must have been collected on.
        expect_task_version: if given, the task version it must have.

    Returns:
        ``(batch, header)``, the header as the parsed JSON dict.

    Raises:
        FileNotFoundError: there is no such file.
        BatchFileError: anything else wrong, in a one-line message naming the file.
    """
    path = Path(path)
    entries, header = _read(path)
    _check_header(path, header)
    if expect_task_id is not None and header["task_id"] != expect_task_id:
        raise BatchFileError(f"{path}: collected on task {header['task_id']!r}, expected {expect_task_id!r}")
    if expect_task_version is not None and header["task_version"] != expect_task_version:
        raise BatchFileError(f"{path}: collected on {header['task_id']} version {header['task_version']!r}, "
                             f"expected version {expect_task_version}")  # fmt: skip
    recorded = header["arrays"]
    missing = [k for k in FIELDS if k not in entries]
    if missing:
        raise BatchFileError(f"{path}: missing array(s) {missing}")
    unexpected = sorted(set(entries) - set(FIELDS))
    if unexpected:
        raise BatchFileError(f"{path}: unexpected array(s) {unexpected}")
    for name, dtype in FIELDS.items():
        arr, meta = entries[name], recorded.get(name)
        if not isinstance(meta, dict):
            raise BatchFileError(f"{path}: corrupted header (no record of array {name!r})")
        if arr.dtype != dtype:
            raise BatchFileError(f"{path}: array {name!r} has dtype {arr.dtype}, expected {dtype}")
        if arr.dtype.str != meta.get("dtype") or list(arr.shape) != meta.get("shape"):
            raise BatchFileError(f"{path}: array {name!r} is {arr.dtype.str} {list(arr.shape)}, but the header "
                                 f"records {meta.get('dtype')} {meta.get('shape')}")  # fmt: skip
        if _sha256(arr) != meta.get("sha256"):
            raise BatchFileError(f"{path}: array {name!r} fails its SHA-256 check (corrupted)")
    try:
        batch = Batch.from_arrays(**entries)
    except (TypeError, ValueError) as e:
        raise BatchFileError(f"{path}: invalid batch ({e})") from None
    if header.get("n_transitions", len(batch)) != len(batch) or header.get("obs_dim", batch.obs_dim) != batch.obs_dim:
        raise BatchFileError(f"{path}: header says {header.get('n_transitions')} transitions of size "
                             f"{header.get('obs_dim')}, the arrays hold {len(batch)} of size {batch.obs_dim}")  # fmt: skip
    return batch, header
