"""Liveness and readiness."""

from __future__ import annotations

import time

from fastapi import APIRouter
from fastapi.responses import JSONResponse

from mtnet import __version__
from server.deps import Ctx, storage_problem
from server.schemas import Health, Metrics, Ready

router = APIRouter(tags=["health"])


@router.get("/health", response_model=Health, summary="The server is up")
def health(ctx: Ctx) -> Health:
    return Health(version=__version__, uptime_s=round(time.time() - ctx.started, 3))


@router.get("/ready", response_model=Ready, summary="The model is loaded and the workers run",
            responses={503: {"description": "Not ready (yet, or any more)"}})  # fmt: skip
def ready(ctx: Ctx):
    problem = storage_problem(ctx)
    ok = not ctx.pool.stopping.is_set() and problem is None
    body = Ready(ready=ok, model="mtnet", workers=ctx.pool.n, jobs=ctx.queue.counts(), predict_waiting=ctx.batcher.waiting,
                 problem=problem)
    return body if ok else JSONResponse(body.model_dump(), status_code=503)


@router.get("/metrics", response_model=Metrics, summary="Batching and job counters")
def metrics(ctx: Ctx) -> Metrics:
    return Metrics(predict=ctx.batcher.stats(), jobs=ctx.queue.counts(), workers=ctx.pool.n)
