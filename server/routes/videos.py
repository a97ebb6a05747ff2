"""POST /v1/videos: upload a video -> 202 and a job that predicts every frame."""

from __future__ import annotations

import contextlib

import math
import shutil
import sqlite3
import uuid

from fastapi import APIRouter, HTTPException, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import JSONResponse
from starlette.datastructures import UploadFile
from starlette.formparsers import MultiPartException, MultiPartParser

from mtnet.io import atomic_path
from server.deps import Ctx, retry_headers, storage_problem
from server.disk import no_room
from server.jobs.queue import QueueFull
from server.jobs.cleanup import UPLOADING
from server.jobs.video import job_dir
from server.media import MediaError, VideoLimits, check_header, probe_video
from server.routes.jobs import public
from server.schemas import JobPublic
from server.uploads import TooLarge, limited_stream

router = APIRouter(tags=["videos"])

REQUEST_BODY = {
    "required": True,
    "content": {
        "multipart/form-data": {
            "schema": {
                "type": "object",
                "required": ["file"],
                "properties": {
                    "file": {"type": "string", "format": "binary", "description": "The video (any container and codec FFmpeg decodes)."},
                    "reflex_threshold": {"type": "number", "minimum": 0, "description": "N [default: the server's, 0.2]"},
                    "reflex_reset_s": {"type": "number", "minimum": 0, "description": "s [default: the server's, 0.5]"},
                },
            }
        }
    },
}


class _CheckingParser(MultiPartParser):
    """Starlette's multipart parser, judging the video's header while the upload still arrives:
    the first bytes of the file part are probed at a few sizes (64 KiB, 512 KiB, 4 MiB) until its
    header is readable; a video over the resolution or duration limit is refused at once."""

    PROBE_AT = (64 << 10, 512 << 10, 4 << 20)

    def __init__(self, *args, limits: VideoLimits, **kw):
        super().__init__(*args, **kw)
        self.limits = limits
        self.head = bytearray()
        self.decided = False

    def on_part_data(self, data: bytes, start: int, end: int) -> None:
        super().on_part_data(data, start, end)
        if self._current_part.file is None or self.decided:
            return
        before = len(self.head)
        self.head.extend(data[start : min(end, start + self.PROBE_AT[-1] - before)])
        for size in self.PROBE_AT:
            if before < size <= len(self.head):
                self.decided = check_header(bytes(self.head), self.limits)  # raises MediaError(413) over a limit
                break
        if self.decided or len(self.head) >= self.PROBE_AT[-1]:
            self.decided = True
            self.head = bytearray()


def _number(form, name: str, default: float) -> float:
    v = form.get(name)
    if v is None or v == "":
        return default
    try:
        x = float(v)
    except (TypeError, ValueError):
        raise HTTPException(422, f"{name} must be a number; got {str(v)[:40]!r}") from None
    if not math.isfinite(x) or x < 0:
        raise HTTPException(422, f"{name} must be a finite number >= 0; got {v}")
    return x


UPLOAD_FIELDS = {"file", "reflex_threshold", "reflex_reset_s"}


def _no_room(exc: Exception) -> Exception:
    """507 for an upload the server's disk has no room for (the user can try again later);
    any other failure is raised as it was."""
    why = no_room(exc)
    if why is None:
        return exc
    return HTTPException(507, f"the server has no room to store the upload ({why}); try again later, or ask its operator to free space")


@router.post(
    "/videos",
    status_code=202,
    response_model=JobPublic,
    summary="Upload a video; a job predicts every frame",
    description=(
        "Multipart field `file`. The upload's size is checked while it streams in; the video is then validated by "
        "decoding it (not by its name) against the duration and resolution limits, and a job is queued. Follow it at "
        "`GET /v1/jobs/{id}` or its server-sent events at `/v1/jobs/{id}/events`. Frame rates other than 30 Hz are "
        "resampled to 30 Hz, and the result says so."
    ),
    openapi_extra={"requestBody": REQUEST_BODY},
    responses={
        413: {"description": "Over the size, duration or resolution limit"}, 415: {"description": "Not multipart"},
        422: {"description": "Not a video, truncated, no frames, bad field"},
        503: {"description": "The job queue is full; see Retry-After"},
        507: {"description": "The server's disk has no room for the upload"},
    },
)  # fmt: skip
async def upload_video(request: Request, ctx: Ctx):
    s = ctx.settings
    ctype = request.headers.get("content-type", "")
    if not ctype.lower().startswith("multipart/form-data"):
        raise HTTPException(415, "upload the video as multipart/form-data with the field 'file'")
    if (problem := storage_problem(ctx)) is not None:  # a 202 now would be a job lost at the next start
        raise HTTPException(503, problem, headers=retry_headers(ctx))
    if ctx.queue.counts()["queued"] >= s.max_queued_jobs:
        raise HTTPException(503, f"the job queue is full ({s.max_queued_jobs} waiting); try again later", headers=retry_headers(ctx))
    limits = VideoLimits(s.max_duration_s, s.max_width, s.max_height)
    parser = _CheckingParser(request.headers, limited_stream(request, s.max_upload_bytes, "upload", "max_upload_mb"), max_files=1, max_fields=8, limits=limits)
    try:
        form = await parser.parse()
    except TooLarge as exc:
        raise HTTPException(413, str(exc)) from None
    except MediaError as exc:  # the header, read while the upload arrived, is over a limit
        raise HTTPException(exc.status, f"the upload: {exc}") from None
    except MultiPartException as exc:
        raise HTTPException(422, f"malformed multipart body: {exc.message}") from None
    except OSError as exc:  # spooling the upload to the temporary directory
        raise _no_room(exc) from None
    job_id = uuid.uuid4().hex
    d = job_dir(s.data_dir, job_id)
    try:
        up = form.get("file")
        if not isinstance(up, UploadFile):
            raise HTTPException(422, "no file: send the video in the multipart field 'file'")
        unknown = sorted(set(form.keys()) - UPLOAD_FIELDS)
        if unknown:  # a misspelt reflex_threshold would otherwise run the job with the default
            raise HTTPException(422, f"unknown field(s) {', '.join(map(repr, unknown))}: a video upload takes {', '.join(sorted(UPLOAD_FIELDS))}")
        threshold = _number(form, "reflex_threshold", s.reflex_threshold)
        reset_s = _number(form, "reflex_reset_s", s.reflex_reset_s)
        name = "input.video"  # never the client's name: files are validated by decoding

        def store_and_probe() -> dict:
            d.mkdir(parents=True, exist_ok=True)
            (d / UPLOADING).touch()  # until the job is in the database: a server killed meanwhile leaves it marked for removal
            with atomic_path(d / name) as tmp, open(tmp, "wb") as out:
                up.file.seek(0)
                shutil.copyfileobj(up.file, out, 1 << 20)
            return probe_video(d / name, limits, min_frames=ctx.predictor.k)

        try:
            info = await run_in_threadpool(store_and_probe)
        except MediaError as exc:
            raise HTTPException(exc.status, f"{up.filename or 'the upload'}: {exc}") from None
        except OSError as exc:
            raise _no_room(exc) from None
        params = {"file": name, "filename": up.filename, "video": info, "reflex_threshold": threshold, "reflex_reset_s": reset_s}
        try:
            job = ctx.queue.submit("video", params, job_id=job_id, limit=s.max_queued_jobs)
        except QueueFull as exc:
            raise HTTPException(503, f"the job queue is full ({exc}); try again later", headers=retry_headers(ctx)) from None
        except sqlite3.OperationalError as exc:
            raise _no_room(exc) from None
        with contextlib.suppress(OSError):  # queued now: a mark left behind only keeps a finished job's folder the same
            (d / UPLOADING).unlink()
    except BaseException:
        shutil.rmtree(d, ignore_errors=True)
        raise
    finally:
        await form.close()
    ctx.pool.wake()
    body = public(job)
    return JSONResponse(body.model_dump(), status_code=202, headers={"Location": body.links["self"]})
