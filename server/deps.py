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


def get_context(conn: HTTPConnection) -> Context:
    return conn.app.state.ctx


Ctx = Annotated[Context, Depends(get_context)]


def retry_headers(ctx: Context) -> dict[str, str]:
    return {"Retry-After": str(ctx.settings.retry_after_s)}
