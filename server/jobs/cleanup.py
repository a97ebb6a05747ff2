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


def sweep(jobs_dir: Path, queue: JobQueue) -> list[Path]:
    """Remove the leftovers; return what was removed."""
    removed: list[Path] = []
    if not jobs_dir.is_dir():
        return removed
    for d in sorted(jobs_dir.iterdir()):
        if not d.is_dir() or not JOB_ID.fullmatch(d.name):
            continue
        if queue.get(d.name) is None:
            shutil.rmtree(d, ignore_errors=True)
            removed.append(d)
            continue
        for tmp in d.glob(".*.tmp"):
            tmp.unlink(missing_ok=True)
            removed.append(tmp)
    return removed
