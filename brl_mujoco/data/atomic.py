"""Atomic file writes: a temporary file beside the target, fsync, then ``os.replace``.

Every file the library saves (batch files, run directories, sweep results) goes through
here, so a process killed at any moment leaves each file either as it was or complete.
"""

from __future__ import annotations

import contextlib
import os
import secrets
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

__all__ = ["TMP_PREFIX", "atomic_path", "atomic_write_bytes", "atomic_write_text", "fsync_dir"]

TMP_PREFIX = ".tmp-"  # hidden temporary names; a folder's leftovers from a kill match TMP_PREFIX*


def fsync_dir(folder: Path) -> None:
    """Make a rename in `folder` durable (POSIX); a no-op where folders cannot be opened (Windows)."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


@contextmanager
def atomic_path(path: str | os.PathLike[str]) -> Iterator[Path]:
    """A temporary path beside `path` to write to; moved onto `path` when the block succeeds.

    The temporary name is hidden and keeps `path`'s suffix (writers such as Rerun and matplotlib
    look at it). On an exception, or a kill, `path` keeps its old content. Creates the folder.
    An `OSError` (a full disk, a read-only folder) is re-raised naming `path`, with its errno.
    """
    path = Path(path)
    tmp = path.with_name(f"{TMP_PREFIX}{os.getpid()}-{secrets.token_hex(4)}-{path.name}")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        yield tmp
        if tmp.is_file():
            with open(tmp, "rb+") as fh:
                os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException as error:
        with contextlib.suppress(OSError):  # a read-only folder: there is no temporary to remove
            tmp.unlink(missing_ok=True)
        if isinstance(error, OSError) and error.errno is not None and error.filename in (None, os.fspath(tmp)):
            # Name the file being saved, not its temporary (or nothing, for a failed write or fsync).
            raise OSError(error.errno, error.strerror or str(error), os.fspath(path)) from error
        raise
    fsync_dir(path.parent)


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> Path:
    """Write `data` to `path` atomically."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def atomic_write_text(path: str | os.PathLike[str], text: str) -> Path:
    """Write `text` (UTF-8) to `path` atomically."""
    return atomic_write_bytes(path, text.encode("utf-8"))
