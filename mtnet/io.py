"""Atomic file writes (a reader never sees a half-written file) and JSON reads
whose errors name the file.

Everything the package stores goes through here: the data is written to a
temporary file in the same directory, flushed to disk and renamed over the
target (``os.replace`` is atomic on POSIX), so an interrupted run leaves either
the old file or the new one, never a truncated one. A writer killed outright (kill -9,
a power cut) leaves its temporary file, ``.NAME.XXXXXXXX.tmp``, which readers
ignore; the writer holds a lock on it while it lives, so that
:func:`stale_temp_files` tells a dead writer's leftover from a file being written.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import json
import os
import re
import tempfile
from pathlib import Path
from typing import Callable, Iterator

import numpy as np


def _read_umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


# read once, at import: setting the umask to read it is process-wide, and the
# server writes files from several threads
_UMASK = _read_umask()

# atomic_path's temporary files: "." + the target's name + tempfile's 8 random characters + ".tmp"
_TEMP_NAME = re.compile(r"\.(?P<target>.+)\.[a-z0-9_]{8}\.tmp")


@contextlib.contextmanager
def atomic_path(path: str | Path, mode: int | None = None, exclusive: bool = False) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success rename it into place.

    The file ends with ``mode`` if given (0o600 for a secret), else with the mode
    a plain ``open(path, "w")`` would give it: the old file's, or 0o666 less the
    umask, not the temporary file's private 0o600.

    ``exclusive``: never replace a file, even one made by another process while this
    one was writing: then FileExistsError, and the other file stays as it was.

    A symbolic link is written through, as ``open`` writes through it: the file it
    names is replaced, the link stays. A path that is no regular file (a device such as
    ``/dev/stdout``, a named pipe) is yielded as it is and written to directly: a rename
    would put a regular file in its place (``--json /dev/full`` once replaced that device).
    """
    path = writable_path(path)
    if path.exists() and not path.is_file():  # both follow a link: a device or a pipe, linked to or not
        if exclusive:
            raise FileExistsError(errno.EEXIST, os.strerror(errno.EEXIST), str(path))
        yield path
        return
    if path.is_symlink():
        path = Path(os.path.realpath(path))
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    except OSError as exc:  # name the caller's path, not the temporary file's (as the filename, as below)
        raise type(exc)(exc.errno, exc.strerror, str(path)) from None
    # held until the file is renamed or removed: while it is, the file is no leftover
    # (stale_temp_files); the kernel lets go of it when the process dies, however it dies
    with contextlib.suppress(OSError):  # a file system without locks: then no clean-up takes it for a leftover
        fcntl.flock(fd, fcntl.LOCK_EX)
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
            if exclusive:
                _publish_exclusive(tmp_path, path)
            else:
                os.replace(tmp_path, path)
        except OSError as exc:
            if exc.errno is None or exc.filename is not None:
                raise
            # a full disk, say: the writer's bare "No space left on device" names
            # no file (nor which disk), so name the one being written, as the
            # error's filename: the CLI prints it, a server keeps its paths to itself
            raise OSError(exc.errno, exc.strerror, str(path)) from None
    finally:
        try:
            if tmp_path.exists():
                tmp_path.unlink()
        finally:
            os.close(fd)


def _publish_exclusive(tmp: Path, path: Path) -> None:
    """Give ``tmp``'s file the name ``path`` unless that name exists (FileExistsError): a hard link is
    atomic and refused where the name exists, which a rename is not. A file system without hard links
    gets the name claimed by an exclusive create and then replaced, empty for that instant."""
    try:
        os.link(tmp, path)
    except OSError as exc:  # FileExistsError (EEXIST) among them: raised as it is
        if exc.errno not in (errno.EPERM, errno.EOPNOTSUPP, errno.ENOTSUP, errno.EMLINK):
            raise
        os.close(os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600))
        os.replace(tmp, path)


def stale_temp_files(directory: str | Path, target: Callable[[str], bool] | None = None) -> list[Path]:
    """The temporary files :func:`atomic_path` left in ``directory`` when their
    writer died (a kill -9, a power cut), of targets whose name ``target``
    accepts (default: any). A file being written is not one: its writer holds
    its lock. Only files of atomic_path's own pattern are considered."""
    directory = Path(directory)
    found: list[Path] = []
    try:
        entries = sorted(directory.iterdir())
    except OSError:  # no such directory (yet), or unreadable: nothing of ours to find
        return found
    for p in entries:
        m = _TEMP_NAME.fullmatch(p.name)
        if m is None or (target is not None and not target(m["target"])):
            continue
        if p.is_symlink() or not p.is_file() or in_use(p):
            continue
        found.append(p)
    return found


def remove_files(paths) -> tuple[int, int]:
    """Delete the files ``paths`` (leftovers, say); return how many and their bytes.
    One already gone (another clean-up was first) is not counted."""
    count = size = 0
    for p in paths:
        try:
            n = p.stat().st_size
            p.unlink()
        except FileNotFoundError:
            continue
        count, size = count + 1, size + n
    return count, size


def in_use(path: Path) -> bool:
    """Whether a live process holds a lock on ``path`` (a file or a directory),
    as :func:`atomic_path` on its temporary file; when it cannot be told (it
    cannot be opened, or locked, here) it is taken to be in use."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW)
    except OSError:
        return True
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        return False
    except OSError:
        return True
    finally:
        os.close(fd)  # releases the lock, if this took it


def disk_bytes(path: str | Path) -> int:
    """The bytes ``path`` takes: a file's size, the sum of a folder's files
    (links not followed), 0 for what is not there (or went while it was read)."""
    path = Path(path)
    try:
        if not path.is_dir() or path.is_symlink():
            return path.stat().st_size if path.is_file() else 0
        return sum(f.stat().st_size for f in path.rglob("*") if f.is_file() and not f.is_symlink())
    except FileNotFoundError:
        return 0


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
