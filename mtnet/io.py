"""Atomic file writes (a reader never sees a half-written file) and JSON reads
whose errors name the file.

Everything the package stores goes through here: the data is written to a
temporary file in the same directory, flushed to disk and renamed over the
target (``os.replace`` is atomic on POSIX), so an interrupted run leaves either
the old file or the new one, never a truncated one.
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from pathlib import Path
from typing import Iterator

import numpy as np


def _read_umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


# read once, at import: setting the umask to read it is process-wide, and the
# server writes files from several threads
_UMASK = _read_umask()


@contextlib.contextmanager
def atomic_path(path: str | Path, mode: int | None = None) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success rename it into place.

    The file ends with ``mode`` if given (0o600 for a secret), else with the mode
    a plain ``open(path, "w")`` would give it: the old file's, or 0o666 less the
    umask, not the temporary file's private 0o600.
    """
    path = writable_path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    except OSError as exc:  # name the caller's path, not the temporary file's (as the filename, as below)
        raise type(exc)(exc.errno, exc.strerror, str(path)) from None
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        try:
            yield tmp_path
            with open(tmp_path, "rb+") as fh:
                os.fsync(fh.fileno())
            if mode is None:
                try:
                    mode = path.stat().st_mode & 0o7777
                except FileNotFoundError:
                    mode = 0o666 & ~_UMASK
            os.chmod(tmp_path, mode)
            os.replace(tmp_path, path)
        except OSError as exc:
            if exc.errno is None or exc.filename is not None:
                raise
            # a full disk, say: the writer's bare "No space left on device" names
            # no file (nor which disk), so name the one being written, as the
            # error's filename: the CLI prints it, a server keeps its paths to itself
            raise OSError(exc.errno, exc.strerror, str(path)) from None
    finally:
        if tmp_path.exists():
            tmp_path.unlink()


def writable_path(path: str | Path) -> Path:
    """``path``, checked before any work is done for it: not a directory, and
    under no file posing as a directory. Raises ValueError naming it."""
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"cannot write {path}: it is a directory; give a file name")
    _check_writable(path.parent, path)
    return path


def writable_dir(path: str | Path) -> Path:
    """``path``, a directory to write in (made if need be), checked before any
    work is done for it: not a file, and in a place this process may write."""
    path = Path(path)
    _check_writable(path, path)
    return path


def _check_writable(start: Path, shown: Path) -> None:
    """The nearest existing directory at or above ``start`` must be one this
    process can write in: a read-only mount, or another user's folder, is
    refused now rather than after the work."""
    for p in (start, *start.parents):
        if p.exists():
            if not p.is_dir():
                raise ValueError(f"cannot write {shown}: {p} is a file, not a directory")
            if not os.access(p, os.W_OK | os.X_OK):
                raise ValueError(f"cannot write {shown}: {p} is not writable here (a read-only place, or another user's)")
            return


def atomic_write_text(path: str | Path, text: str, mode: int | None = None) -> None:
    with atomic_path(path, mode) as tmp:
        tmp.write_text(text)


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def atomic_savez(path: str | Path, compress: bool = True, **arrays: np.ndarray) -> None:
    """``np.savez[_compressed]`` to ``path`` atomically (no pickled objects)."""
    save = np.savez_compressed if compress else np.savez
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            save(fh, **arrays)


def read_json(path: str | Path, error: type[Exception] = ValueError):
    """The JSON document in ``path``. A file that is not UTF-8 text or not
    JSON raises ``error`` naming it (a binary file's bare ``UnicodeDecodeError``
    says neither); a missing or unreadable one raises the usual ``OSError``."""
    path = Path(path)
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except UnicodeDecodeError:
        raise error(f"{path}: not valid JSON (not UTF-8 text: a binary file?)") from None
    except json.JSONDecodeError as exc:
        raise error(f"{path}: not valid JSON ({exc})") from None
