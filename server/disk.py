"""Telling a write that failed for want of room (a full disk, a quota, a file-size limit) from
other failures, so that the server can say so instead of 'internal error'."""

from __future__ import annotations

import errno
import sqlite3

NO_ROOM = (errno.ENOSPC, errno.EDQUOT, errno.EFBIG)


def no_room(exc: BaseException) -> str | None:
    """Why ``exc`` is a write with no room (the system's words, no file name), or None if it is not."""
    if isinstance(exc, OSError) and exc.errno in NO_ROOM:
        return exc.strerror or "no space left"
    if isinstance(exc, sqlite3.OperationalError) and getattr(exc, "sqlite_errorcode", None) == sqlite3.SQLITE_FULL:
        return str(exc)  # "database or disk is full"
    return None
