"""Video jobs: state, progress as server-sent events, results as JSON, NPZ or CSV; list and delete."""

from __future__ import annotations

import asyncio
import csv
import io
import json
import shutil
from typing import Literal

import numpy as np
from fastapi import APIRouter, HTTPException, Query, Request, Response
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import FileResponse, StreamingResponse

from server.deps import Ctx
from server.jobs.queue import TERMINAL, Job
from server.jobs.video import DAMAGED, RESULT, ResultDamaged, job_dir, load_result, result_readable
from server.schemas import JobList, JobPublic

router = APIRouter(prefix="/jobs", tags=["jobs"])
NOT_FOUND = {404: {"description": "No job with that id"}}
POLL_S = 0.2
HEARTBEAT_S = 15.0


def public(job: Job) -> JobPublic:
    base = f"/v1/jobs/{job.id}"
    return JobPublic(
        id=job.id, kind=job.kind, state=job.state, progress=job.progress, stage=job.stage, attempts=job.attempts,
        created=job.created, started=job.started, finished=job.finished, error=job.error,
        filename=job.params.get("filename"), video=job.params.get("video"),
        reflex={"threshold": job.params.get("reflex_threshold"), "reset_s": job.params.get("reflex_reset_s")},
        result=job.result,
        links={"self": base, "events": f"{base}/events", "result": f"{base}/result"},
    )  # fmt: skip


def _job(ctx, job_id: str) -> Job:
    job = ctx.queue.get(job_id)
    if job is None:
        raise HTTPException(404, f"no job {job_id!r} (never existed, or deleted)")
    return job


@router.get("", response_model=JobList, summary="List jobs, newest first")
def list_jobs(ctx: Ctx, state: Literal["queued", "running", "done", "failed"] | None = None,
              limit: int = Query(100, ge=1, le=1000), offset: int = Query(0, ge=0, le=2**62)) -> JobList:  # fmt: skip
    return JobList(jobs=[public(j) for j in ctx.queue.list(state, limit, offset)], counts=ctx.queue.counts())


@router.get("/{job_id}", response_model=JobPublic, summary="A job's state and progress", responses=NOT_FOUND)
def get_job(job_id: str, ctx: Ctx) -> JobPublic:
    return public(_job(ctx, job_id))


@router.delete("/{job_id}", status_code=204, summary="Delete a job, its upload and its result", responses=NOT_FOUND)
def delete_job(job_id: str, request: Request, ctx: Ctx) -> Response:
    _job(ctx, job_id)
    ctx.queue.delete(job_id)  # a worker running it notices at its next step and stops
    shutil.rmtree(job_dir(ctx.settings.data_dir, job_id), ignore_errors=True)
    request.app.state.viewer.forget_job(job_id)  # its frames held for the 3D views go too
    return Response(status_code=204)


@router.get(
    "/{job_id}/events",
    summary="The job's progress as server-sent events, in order",
    description=(
        "`text/event-stream`. Each event has `id` (its sequence number, increasing), `event` (queued, running, "
        "progress, requeued, done, failed) and JSON `data`. The stream replays from the start (or after "
        "`Last-Event-ID` / `?after=`) and ends after `done` or `failed`, or with an `event: deleted` (no `id`; `data` "
        "holds the job's id) when the job is deleted while followed. The event type is on the `event:` line only, "
        "not in `data`. A `requeued` event's `data.stopped` is true when a graceful stop put the job back."
    ),
    response_class=StreamingResponse,
    responses={200: {"content": {"text/event-stream": {"example": 'id: 3\nevent: progress\ndata: {"progress": 0.5, "stage": "predicting"}\n\n'}}}, **NOT_FOUND},
)  # fmt: skip
async def job_events(job_id: str, request: Request, ctx: Ctx, after: int = Query(0, ge=0, le=2**62)):
    _job(ctx, job_id)
    last = request.headers.get("last-event-id")
    if last is not None:
        try:
            after = min(max(after, int(last)), 2**62)
        except ValueError:
            raise HTTPException(422, "Last-Event-ID must be an event sequence number") from None

    async def stream():
        nonlocal after
        idle = 0.0
        yield ": job events\n\n"
        while True:
            events = await run_in_threadpool(ctx.queue.events, job_id, after)
            for e in events:
                after = e.seq
                yield f"id: {e.seq}\nevent: {e.type}\ndata: {json.dumps({**e.data, 'time': e.time})}\n\n"
                if e.type in TERMINAL:
                    return
            if not events:
                job = await run_in_threadpool(ctx.queue.get, job_id)
                if job is None:
                    yield f"event: deleted\ndata: {json.dumps({'id': job_id})}\n\n"
                    return
                if job.state in TERMINAL:  # finished, and the client asked only for events after its last one
                    return
                if await request.is_disconnected():
                    return
                idle += POLL_S
                if idle >= HEARTBEAT_S:
                    idle = 0.0
                    yield ": heartbeat\n\n"
            else:
                idle = 0.0
            await asyncio.sleep(POLL_S)

    return StreamingResponse(stream(), media_type="text/event-stream", headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"})


def _nan_to_none(a: np.ndarray):
    a = np.asarray(a, dtype=np.float64)
    return np.where(np.isnan(a), None, np.round(a, 6)).tolist()


@router.get(
    "/{job_id}/result",
    summary="The job's result as JSON, NPZ or CSV",
    description=(
        "JSON: meta (fps, resampling, fingers, sensors, reflex settings and events), per-frame `times`, "
        "`finger_max` (per finger), `contact_prob` and `contact` (per sensor), `motion`; per-taxel `forces` only "
        "with `forces=true` (large). NPZ: every array, forces included (see server/jobs/video.py). CSV: one row per "
        "frame: time, source frame, motion, per-finger maxima, per-sensor contact probabilities and contacts; with "
        "`forces=true` also three columns per taxel, `taxel{i}_normal_N`, `taxel{i}_shear_u_N`, `taxel{i}_shear_v_N` "
        "(i: the taxel's index in the hand description and the NPZ). The reflex events are in JSON and NPZ only. The "
        "first K-1 frames (from `meta.first_predicted_frame`) have no prediction: null in JSON (with `forces=true`, "
        "each such frame's N x 3 array of nulls; `contact` null too), NaN in the NPZ (its boolean `contact` is False "
        "there), empty cells in the CSV."
    ),
    responses={
        200: {"content": {"application/json": {}, "application/octet-stream": {}, "text/csv": {}}},
        409: {"description": "Not done yet, or failed"}, **NOT_FOUND,
    },
)  # fmt: skip
def job_result(job_id: str, ctx: Ctx, format: Literal["json", "npz", "csv"] = "json", forces: bool = False):
    job = _job(ctx, job_id)
    if job.state == "failed":
        raise HTTPException(409, f"the job failed: {job.error}")
    if job.state != "done":
        raise HTTPException(409, f"the job is {job.state} ({job.progress:.0%}); the result is not ready yet")
    path = job_dir(ctx.settings.data_dir, job_id) / RESULT
    if not path.exists():
        raise HTTPException(410, "the job's result file is gone from the data directory")
    if format == "npz":
        if not result_readable(path):  # it was sent as it lay, broken
            raise HTTPException(500, DAMAGED)
        return FileResponse(path, media_type="application/octet-stream", filename=f"{job_id}.npz")
    try:
        r = load_result(ctx.settings.data_dir, job_id)
    except ResultDamaged as exc:
        raise HTTPException(500, str(exc)) from None
    meta = r["meta"]
    if format == "json":
        out = {
            "meta": meta,
            "times": r["times"].tolist(),
            "source_frame": r["source_frame"].tolist(),
            "motion": np.round(r["motion"].astype(np.float64), 6).tolist(),
            "finger_max": {f: _nan_to_none(r["finger_max"][:, i]) for i, f in enumerate(meta["fingers"])},
            "contact_prob": {s: _nan_to_none(r["contact_prob"][:, i]) for i, s in enumerate(meta["sensors"])},
            # null, not false, where no window has ended yet: "no prediction", as the other series say it
            "contact": {s: [None if t < meta["first_predicted_frame"] else v for t, v in enumerate(r["contact"][:, i].tolist())]
                        for i, s in enumerate(meta["sensors"])},  # fmt: skip
            "events": meta["reflex"]["events"],
        }
        if forces:
            out["forces"] = _nan_to_none(r["forces"])
        return Response(json.dumps(out), media_type="application/json")
    name = f"{job_id}-forces.csv" if forces else f"{job_id}.csv"
    return StreamingResponse(_csv_rows(r, forces), media_type="text/csv", headers={"Content-Disposition": f'attachment; filename="{name}"'})


CSV_ROWS_PER_CHUNK = 64


def _csv_rows(r: dict, forces: bool):
    """The CSV result, streamed a few rows at a time: one row per frame; with ``forces`` also
    three columns per taxel (``taxel{i}_normal_N``, ``_shear_u_N``, ``_shear_v_N``, i as in the
    hand description and the NPZ): up to 41 KB a row for 1,140 taxels, ~75 MB for a 60 s video."""
    meta = r["meta"]
    fingers, sensors = meta["fingers"], meta["sensors"]
    n_taxels = r["forces"].shape[1] if forces else 0
    header = ["frame", "time_s", "source_frame", "motion", *[f"{f}_max_N" for f in fingers],
              *[f"{s}_contact_prob" for s in sensors], *[f"{s}_contact" for s in sensors]]  # fmt: skip
    for i in range(n_taxels):
        header += [f"taxel{i}_normal_N", f"taxel{i}_shear_u_N", f"taxel{i}_shear_v_N"]
    buf = io.StringIO()
    csv.writer(buf).writerow(header)  # names quoted where they need it; every other cell is a number or empty
    yield buf.getvalue()
    taxel_fmt = ",%.6g" * (3 * n_taxels)  # one % for a whole row: far faster than a cell at a time
    taxel_empty = "," * (3 * n_taxels)

    def cell(x):
        return "" if np.isnan(x) else f"{x:.6g}"

    first = meta["first_predicted_frame"]
    rows: list[str] = []
    for i in range(len(r["times"])):
        has = i >= first
        cells = [str(i), f"{r['times'][i]:.6f}", str(int(r["source_frame"][i])), f"{r['motion'][i]:.6g}",
                 *[cell(x) for x in r["finger_max"][i]], *[cell(x) for x in r["contact_prob"][i]],
                 *[(str(int(x)) if has else "") for x in r["contact"][i]]]  # fmt: skip
        taxels = (taxel_fmt % tuple(r["forces"][i].ravel().tolist()) if has else taxel_empty) if n_taxels else ""
        rows.append(",".join(cells) + taxels + "\r\n")
        if len(rows) == CSV_ROWS_PER_CHUNK:
            yield "".join(rows)
            rows.clear()
    yield "".join(rows)
