"""What routes share: the server context (settings, model, job queue, batcher), as a dependency."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Annotated

from fastapi import Depends
from fastapi.requests import HTTPConnection

from mtnet.predict import Predictor
from server.batching import Batcher
from server.jobs.queue import JobQueue
from server.jobs.worker import WorkerPool
from server.settings import Settings


@dataclass
class Context:
    settings: Settings
    predictor: Predictor
    queue: JobQueue
    pool: WorkerPool
    batcher: Batcher
    checkpoint: str
    started: float = field(default_factory=time.time)


def storage_problem(ctx: Context) -> str | None:
    """What is wrong with the job store under a running server, or None: a data directory removed
    or moved while the server ran left the open database writing to a deleted file, every job
    accepted since then lost at the next start, while /v1/ready said 200 (the lock file went too,
    so a second server could start on the directory)."""
    path = getattr(ctx.queue, "path", None)  # the SQLite store's file; another store reports itself
    if path is not None and not path.is_file():
        return (f"the job database {path} is gone (the data directory was removed or moved while the server ran): "
                "nothing can be stored; restart the server")
    return None


def get_context(conn: HTTPConnection) -> Context:
    return conn.app.state.ctx


Ctx = Annotated[Context, Depends(get_context)]


def retry_headers(ctx: Context) -> dict[str, str]:
    return {"Retry-After": str(ctx.settings.retry_after_s)}
