"""The browser pages: Predict (``/``), Live (``/live``), their static files (``/static``), and a job's video.

The pages are plain HTML and JavaScript in ``webui/`` (no build step); the plots
use the vendored uPlot (``webui/vendor/``). Nothing is fetched from elsewhere.
"""

from __future__ import annotations

import functools
import json
from pathlib import Path

from fastapi import APIRouter, HTTPException
from fastapi.responses import FileResponse, JSONResponse
from fastapi.staticfiles import StaticFiles

from server.deps import Ctx
from server.jobs.video import job_dir

WEBUI = Path(__file__).resolve().parents[2] / "webui"
router = APIRouter(include_in_schema=False)
api = APIRouter(tags=["jobs"])


def static_files() -> StaticFiles:
    return StaticFiles(directory=WEBUI)


def _page(name: str) -> FileResponse:
    return FileResponse(WEBUI / name, media_type="text/html", headers={"Cache-Control": "no-cache"})


@router.get("/")
def predict_page():
    return _page("index.html")


@router.get("/live")
def live_page():
    return _page("live.html")


@router.get("/static/samples/samples.json")
def samples_list(ctx: Ctx):
    """The samples' list (``webui/samples/samples.json``, served before the static files) with what the
    pages must know of this server when they load: its upload limit, so that a file over it is
    refused before its bytes are sent; whether it has a token (a link to a result then works only
    for someone who opened the share link); and its model: whether the sample clips (of the built-in
    hand) fit its hand, and whether it is the shipped one, of which the pages' hints speak."""
    data = json.loads((WEBUI / "samples" / "samples.json").read_text())
    s, hand = ctx.settings, ctx.predictor.hand
    data["server"] = {"max_upload_bytes": s.max_upload_bytes, "max_upload_mb": s.max_upload_mb, "token": s.token is not None,
                      # the clips film the built-in hand: a model of another hand would be shown them without a word
                      "model_hand": hand.name, "samples_fit_model": hand.identity() == _builtin_hand_identity(),
                      "shipped_model": s.checkpoint is None}
    return JSONResponse(data, headers={"Cache-Control": "no-cache"})


@functools.cache
def _builtin_hand_identity() -> str:
    from mtnet.hand.robot import default_robot_hand

    return default_robot_hand().identity()


def _video_type(path: Path) -> str:
    with open(path, "rb") as fh:
        head = fh.read(12)
    if head[4:8] == b"ftyp":
        return "video/mp4"
    if head[:4] == b"\x1a\x45\xdf\xa3":
        return "video/webm"  # Matroska or WebM: browsers play the WebM codecs
    return "application/octet-stream"


@api.get("/jobs/{job_id}/video", summary="The job's uploaded video, as it was uploaded (HEAD too, for a player probing it)",
         response_class=FileResponse, responses={200: {"content": {"video/mp4": {}, "video/webm": {}}}, 404: {"description": "No job with that id"}})  # fmt: skip
@api.head("/jobs/{job_id}/video", include_in_schema=False, response_class=FileResponse)
def job_video(job_id: str, ctx: Ctx):
    job = ctx.queue.get(job_id)
    if job is None:
        raise HTTPException(404, f"no job {job_id!r} (never existed, or deleted)")
    path = job_dir(ctx.settings.data_dir, job_id) / job.params.get("file", "input.video")
    if not path.exists():
        raise HTTPException(410, "the job's video is gone from the data directory")
    return FileResponse(path, media_type=_video_type(path))  # FileResponse answers Range requests (seeking)
