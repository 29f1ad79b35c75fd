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
     "extra": {...}, "header_sha256": "..."}

``header_sha256`` is the header's own checksum: the SHA-256 of its JSON without that key (keys
sorted, ``json.dumps`` separators), so an edited seed or ``extra`` is caught like an edited
array; files written before it existed have none (`load_batch`'s ``require_header_checksum``).
Entry names, sizes and the header are checked from the zip directory before any array is
inflated, so a small file that would inflate to gigabytes is refused cheaply.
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
_HEADER_SHA256 = "header_sha256"
_MAX_HEADER_BYTES = 64 * 2**20  # a header is JSON of kilobytes (the Box bounds grow with the observation size)
_MAX_NPY_HEADER_BYTES = 65536 + 16  # a .npy entry is its header (at most 64 KiB, numpy's limit) plus the data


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
        header[_HEADER_SHA256] = _header_digest(header)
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


def _header_digest(header: dict[str, Any]) -> str:
    """The header's own checksum: SHA-256 of its JSON (keys sorted) without the ``header_sha256`` key."""
    body = {k: v for k, v in header.items() if k != _HEADER_SHA256}
    return hashlib.sha256(json.dumps(body, allow_nan=False, sort_keys=True).encode()).hexdigest()


def _parse_header(path: Path, raw: np.ndarray) -> dict[str, Any]:
    try:
        if raw.dtype.kind != "U" or raw.shape != ():
            raise ValueError(f"header entry is a {raw.dtype} array of shape {raw.shape}, not a JSON string")
        header = json.loads(str(raw))
        if not isinstance(header, dict):
            raise TypeError("header is not a JSON object")
    except (TypeError, ValueError) as e:
        raise BatchFileError(f"{path}: corrupted header ({e})") from None
    return header


def _entry_bytes(meta: Any) -> int | None:
    """The data bytes of the array a header's ``arrays`` record describes, or None if it describes none."""
    if not isinstance(meta, dict) or not isinstance(meta.get("shape"), list) or not isinstance(meta.get("dtype"), str):
        return None
    if not all(is_integer(n, 0) for n in meta["shape"]):
        return None
    try:
        itemsize = np.dtype(meta["dtype"]).itemsize
    except (TypeError, ValueError):
        return None
    return math.prod(meta["shape"]) * itemsize


def _check_directory(path: Path, zf: zipfile.ZipFile) -> dict[str, zipfile.ZipInfo]:
    """The archive's entries by name, after the checks its zip directory allows without inflating anything."""
    infos: dict[str, zipfile.ZipInfo] = {}
    for info in zf.infolist():
        if info.filename in infos:
            raise BatchFileError(f"{path}: not a batch file (two entries named {info.filename!r})")
        infos[info.filename] = info
    if f"{_HEADER}.npy" not in infos:
        raise BatchFileError(f"{path}: not a batch file (no header entry)")
    expected = {f"{name}.npy" for name in FIELDS} | {f"{_HEADER}.npy"}
    unexpected = sorted(n.removesuffix(".npy") for n in set(infos) - expected)
    if unexpected:
        raise BatchFileError(f"{path}: unexpected array(s) {unexpected} (a batch file holds only {[*FIELDS]} "
                             "and its header)")  # fmt: skip
    missing = sorted(n.removesuffix(".npy") for n in expected - set(infos))
    if missing:
        raise BatchFileError(f"{path}: missing array(s) {missing}")
    size = infos[f"{_HEADER}.npy"].file_size
    if size > _MAX_HEADER_BYTES:
        raise BatchFileError(f"{path}: not a batch file (its header entry holds {size} bytes; a header has at most "
                             f"{_MAX_HEADER_BYTES})")  # fmt: skip
    return infos


def _check_sizes(path: Path, infos: dict[str, zipfile.ZipInfo], header: dict[str, Any]) -> None:
    """Every array entry holds what the header records for it (data plus a .npy header), before it is inflated."""
    recorded = header["arrays"]
    for name in FIELDS:
        info, want = infos[f"{name}.npy"], _entry_bytes(recorded.get(name))
        if want is None:
            raise BatchFileError(f"{path}: corrupted header (no record of array {name!r})")
        if not want <= info.file_size <= want + _MAX_NPY_HEADER_BYTES:
            raise BatchFileError(f"{path}: entry '{name}.npy' holds {info.file_size} bytes, but the header records "
                                 f"a {recorded[name]['dtype']} {recorded[name]['shape']} array of {want} bytes")  # fmt: skip


def _read_entry(zf: zipfile.ZipFile, info: zipfile.ZipInfo) -> np.ndarray:
    with zf.open(info) as fh:
        return np.lib.format.read_array(fh, allow_pickle=False)


def _open(path: Path) -> tuple[zipfile.ZipFile, dict[str, zipfile.ZipInfo], dict[str, Any]]:
    """The open archive, its entries by name and its parsed header; only the header entry is inflated."""
    if not path.is_file():
        raise FileNotFoundError(f"batch file {path} does not exist")
    zf = None
    try:
        if not zipfile.is_zipfile(path):
            with open(path, "rb") as fh:
                bare = fh.read(6) == b"\x93NUMPY"
            raise BatchFileError(f"{path}: not a batch file (a bare .npy array, not an .npz archive)" if bare else
                                 f"{path}: unreadable or corrupted (BadZipFile: not a zip archive)")  # fmt: skip
        zf = zipfile.ZipFile(path)
        infos = _check_directory(path, zf)
        raw = _read_entry(zf, infos[f"{_HEADER}.npy"])
    except BatchFileError:
        if zf is not None:
            zf.close()
        raise
    except Exception as e:  # noqa: BLE001  (a garbled archive fails in many ways: zip, zlib, npy; all mean "corrupted")
        if zf is not None:
            zf.close()
        raise BatchFileError(f"{path}: unreadable or corrupted ({type(e).__name__}: {e})") from None
    try:
        header = _parse_header(path, raw)
    except BatchFileError:
        zf.close()
        raise
    return zf, infos, header


def _read(path: Path) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Every entry of the file and its header (checked: `_check_header`, sizes), or BatchFileError.

    Names, sizes and the header are checked before any array is inflated, so a small file that
    would inflate to gigabytes (a zip bomb) is refused at the cost of reading its directory.
    """
    zf, infos, header = _open(path)
    with zf:
        _check_header(path, header)
        _check_sizes(path, infos, header)
        try:
            entries = {name: _read_entry(zf, infos[f"{name}.npy"]) for name in FIELDS}
        except Exception as e:  # noqa: BLE001  (as in _open)
            raise BatchFileError(f"{path}: unreadable or corrupted ({type(e).__name__}: {e})") from None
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
    if _HEADER_SHA256 in header and header[_HEADER_SHA256] != _header_digest(header):
        raise BatchFileError(f"{path}: the header fails its SHA-256 check (edited or corrupted)")


def read_header(path: str | os.PathLike) -> dict[str, Any]:
    """The header of a batch file (format, checksum and entry sizes checked; the arrays are not read)."""
    path = Path(path)
    zf, infos, header = _open(path)
    with zf:
        _check_header(path, header)
        _check_sizes(path, infos, header)
    return header


def load_batch(path: str | os.PathLike, *, expect_task_id: str | None = None,
               expect_task_version: int | None = None,
               require_header_checksum: bool = False) -> tuple[Batch, dict[str, Any]]:  # fmt: skip
    """Read and verify a batch file written by `save_batch`.

    Checks, in order: the archive's directory (exactly the expected entries, a header entry of
    sane size), then its header (a batch header of a known format version, its own SHA-256 where
    it has one), then each entry's size against the header's record, all before any array is
    inflated; then the arrays read (zip CRCs, ``.npy`` headers, no pickles); the task is the
    expected one; the arrays have the recorded and the required dtypes and shapes; every array's
    SHA-256 matches the header; the arrays form a valid `Batch`.

    Args:
        path: the file.
        expect_task_id: if given, the task id the file must have been collected on.
        expect_task_version: if given, the task version it must have.
        require_header_checksum: refuse a header without ``header_sha256`` (files written before
            it existed have none; a run directory's batch always has one).

    Returns:
        ``(batch, header)``, the header as the parsed JSON dict.

    Raises:
        FileNotFoundError: there is no such file.
        BatchFileError: anything else wrong, in a one-line message naming the file.
    """
    path = Path(path)
    entries, header = _read(path)
    if require_header_checksum and _HEADER_SHA256 not in header:
        raise BatchFileError(f"{path}: the header has no {_HEADER_SHA256} (not written by this library, or edited)")
    if expect_task_id is not None and header["task_id"] != expect_task_id:
        raise BatchFileError(f"{path}: collected on task {header['task_id']!r}, expected {expect_task_id!r}")
    if expect_task_version is not None and header["task_version"] != expect_task_version:
        raise BatchFileError(f"{path}: collected on {header['task_id']} version {header['task_version']!r}, "
                             f"expected version {expect_task_version}")  # fmt: skip
    recorded = header["arrays"]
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
