"""At start, the files a killed server left in ``DATA/jobs/``: the folder of an upload that was
being stored or probed (its job was never queued, so nothing would ever delete it) and the
temporary files of a write cut short (``mtnet.io.atomic_path``'s ``.NAME.*.tmp``). Run while the
data directory's lock is held and before the workers start, so that nothing is writing them."""

from __future__ import annotations

import re
import shutil
from pathlib import Path

from server.jobs.queue import JobQueue

JOB_ID = re.compile(r"[0-9a-f]{32}")  # the server's job ids (uuid4 hex); anything else there is left alone
#: An upload's folder holds this until its job is in the database: only a folder marked so (or holding
#: nothing but temporary files) was being stored when the server died. A folder without a row and
#: without the mark is a job the database lost (a damaged or replaced database): it is kept.
UPLOADING = ".uploading"


def sweep(jobs_dir: Path, queue: JobQueue) -> tuple[list[Path], list[Path]]:
    """Remove the leftovers -> (what was removed, the job folders kept though the database has no
    row for them: a database that was emptied, damaged or replaced lost them, and deleting the
    uploads and results with it was the wrong way round)."""
    removed: list[Path] = []
    kept: list[Path] = []
    if not jobs_dir.is_dir():
        return removed, kept
    for d in sorted(jobs_dir.iterdir()):
        if not d.is_dir() or not JOB_ID.fullmatch(d.name):
            continue
        if queue.get(d.name) is None:
            stored = [f for f in d.iterdir() if not (f.name.startswith(".") and f.name.endswith(".tmp"))]
            if (d / UPLOADING).exists() or not stored:
                shutil.rmtree(d, ignore_errors=True)
                removed.append(d)
            else:
                kept.append(d)
            continue
        for tmp in d.glob(".*.tmp"):
            tmp.unlink(missing_ok=True)
            removed.append(tmp)
    return removed, kept
