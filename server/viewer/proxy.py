"""The 3D view behind the FastAPI server's port: viser's page, its WebSocket, the playback control, the export.

* ``GET /viewer/s/{session}/``: viser's client (the one ``index.html`` of the installed viser);
* ``WS /viewer/s/{session}``: the client's WebSocket, relayed to the loopback viser server
  (the subprotocol ``viser-v{version}`` is passed on; frames both ways untouched);
* ``WS /viewer/control/{session}``: the page's playback messages (JSON):
  ``{"type": "job", "job": ID}`` -> ``{"type": "job", "job", "frames", "scale_max", "duration_s"}``;
  the session's playback clock, which runs on the server (no answer to these):
  ``{"type": "play", "t": seconds, "rate": 1.0}`` (the video plays from ``t``; sent again as a
  resync about once a second, or when the video drifts from the clock by over a frame),
  ``{"type": "pause", "t": seconds}``, ``{"type": "seek", "t": seconds}`` (playing or paused as it was),
  ``{"type": "time", "t": seconds, "playing": bool}`` (the older form: the clock is set to ``t``,
  running at the session's rate if ``playing``; a client may still send it at every frame);
  ``{"type": "arrows", "mode": "off" | "top" | "all"}`` -> ``{"type": "arrows", "mode"}``;
  ``{"type": "state"}`` -> ``{"type": "state", "t", "playing", "rate", "frame", "updates", "job", "viewer", "flick"}``
  (where the clock is and what the scene last drew; ``flick``: each finger's flick pose, 0-12); a bad message gets ``{"type": "error", "detail"}``;
* ``GET /v1/jobs/{id}/replay.html``: the job's 3D replay as one standalone HTML file.

The token middleware guards every one of these, as every other route.
"""

from __future__ import annotations

import asyncio
import json
import math
import re
import shutil
from pathlib import Path

import websockets
from fastapi import APIRouter, HTTPException, Request, Response, WebSocket, WebSocketDisconnect
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import HTMLResponse

from server.deps import Ctx
from server.jobs.video import RESULT, job_dir
from server.viewer.bridge import ViewerError

router = APIRouter(include_in_schema=False)
api = APIRouter(tags=["jobs"])
SESSION = re.compile(r"^[A-Za-z0-9_-]{8,64}$")
REPLAY = "replay.html"


def _client_html() -> bytes:
    import viser

    return (Path(viser.__file__).parent / "client" / "build" / "index.html").read_bytes()


def _check(sid: str) -> None:
    if not SESSION.match(sid):
        raise HTTPException(404, "a viewer session id is 8-64 letters, digits, '-' or '_'")


@router.get("/viewer/s/{sid}/", response_class=HTMLResponse)
async def viewer_page(sid: str):
    _check(sid)
    # the client derives its WebSocket URL from this page's (http -> ws, trailing '/' stripped)
    return HTMLResponse(_client_html(), headers={"Cache-Control": "no-cache"})


@router.websocket("/viewer/s/{sid}")
async def viewer_socket(ws: WebSocket, sid: str, ctx: Ctx):
    viewer = ws.app.state.viewer
    offered = [p.strip() for p in ws.headers.get("sec-websocket-protocol", "").split(",") if p.strip()]
    if not SESSION.match(sid):
        await ws.close(1008, "bad session id")
        return
    try:
        upstream = await websockets.connect(f"ws://127.0.0.1:{viewer.port}/{sid}", subprotocols=offered or None,
                                            max_size=None, compression=None, open_timeout=10)  # fmt: skip
    except (TimeoutError, OSError, websockets.exceptions.WebSocketException):
        await ws.close(1011, "the 3D view is not available")
        return
    try:
        await ws.accept(subprotocol=upstream.subprotocol)
    except BaseException:  # the browser left while we connected upstream (uvicorn: ClientDisconnected)
        await upstream.close()  # else viser keeps that connection, and answers its pings, for the server's life
        raise

    async def down():  # viser -> browser
        async for msg in upstream:
            if isinstance(msg, bytes):
                await ws.send_bytes(msg)
            else:
                await ws.send_text(msg)

    async def up():  # browser -> viser
        while True:
            msg = await ws.receive()
            if msg["type"] == "websocket.disconnect":
                return
            if msg.get("bytes") is not None:
                await upstream.send(msg["bytes"])
            elif msg.get("text") is not None:
                await upstream.send(msg["text"])

    tasks = [asyncio.create_task(down()), asyncio.create_task(up())]
    try:
        await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
    finally:
        for t in tasks:
            t.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
        await upstream.close()
        try:
            await ws.close()
        except (RuntimeError, WebSocketDisconnect):  # already closed by the browser (a tab closed or left)
            pass


@router.websocket("/viewer/control/{sid}")
async def viewer_control(ws: WebSocket, sid: str, ctx: Ctx):
    await ws.accept()
    viewer = ws.app.state.viewer
    if not SESSION.match(sid):
        await ws.send_json({"type": "error", "detail": "bad session id"})
        await ws.close(1008)
        return
    try:
        s = viewer.control_opened(sid)
    except ViewerError as exc:
        await ws.send_json({"type": "error", "detail": str(exc)})
        await ws.close(1013)
        return
    try:
        while True:
            text = await ws.receive_text()
            try:
                reply = await _control(viewer, s, text, ctx)
            except ViewerError as exc:
                reply = {"type": "error", "detail": str(exc)}
            if reply is not None:
                await ws.send_json(reply)
    except WebSocketDisconnect:
        pass
    finally:
        viewer.control_closed(s)


async def _control(viewer, s, text: str, ctx) -> dict | None:
    try:
        m = json.loads(text)
    except json.JSONDecodeError:
        raise ViewerError("a control message is a JSON object") from None
    kind = m.get("type") if isinstance(m, dict) else None
    if kind in ("time", "play", "pause", "seek"):
        t = m.get("t")
        if isinstance(t, bool) or not isinstance(t, (int, float)) or not math.isfinite(t) or t < 0:
            raise ViewerError("'t' must be a number of seconds >= 0")
        if kind == "play":
            rate = m.get("rate", 1.0)
            if isinstance(rate, bool) or not isinstance(rate, (int, float)):
                raise ViewerError("'rate' must be a number")
            viewer.play(s, float(t), float(rate))
        elif kind == "pause":
            viewer.pause(s, float(t))
        elif kind == "seek":
            viewer.seek(s, float(t))
        else:
            viewer.seek(s, float(t), bool(m.get("playing", False)))
        return None
    if kind == "state":
        return viewer.state(s)
    if kind == "arrows":
        viewer.set_arrows(s, str(m.get("mode")))
        return {"type": "arrows", "mode": s.arrows}
    if kind == "job":
        job_id = str(m.get("job", ""))
        job = ctx.queue.get(job_id)
        if job is None:
            raise ViewerError(f"no job {job_id!r}: it was deleted, or never existed")
        if job.state != "done":
            raise ViewerError(f"the job is {job.state}; its 3D replay is ready once it is done")
        try:
            jf = await run_in_threadpool(viewer.show_job, s, job_id)
        except FileNotFoundError:
            raise ViewerError("the job's result file is gone from the server's data directory") from None
        return {"type": "job", "job": job_id, "frames": len(jf.magnitude), "scale_max": jf.scale_max, "duration_s": jf.duration_s}
    raise ViewerError(f"unknown control message {kind!r}: job, play, pause, seek, time, arrows or state")


@api.get(
    "/jobs/{job_id}/replay.html",
    summary="The job's 3D replay as one standalone HTML file",
    description="viser's recording of the hand, its taxel colours and the reflex flicks, with viser's client, in one file "
    "that plays (play, pause, scrub) without the server. At most 900 frames: longer results are strided.",
    response_class=HTMLResponse,
    responses={404: {"description": "No job with that id (or deleted while its replay was made)"},
               409: {"description": "Not done, or predicted for another hand"}},
)
async def replay_html(job_id: str, request: Request, ctx: Ctx):
    job = ctx.queue.get(job_id)
    if job is None:
        raise HTTPException(404, f"no job {job_id!r} (never existed, or deleted)")
    if job.state != "done":
        raise HTTPException(409, f"the job is {job.state}; the replay is ready once it is done")
    d = job_dir(ctx.settings.data_dir, job_id)
    if not (d / RESULT).exists():
        raise HTTPException(410, "the job's result file is gone from the data directory")
    out = d / REPLAY
    try:
        if not out.exists():
            await run_in_threadpool(request.app.state.viewer.export_html, job_id, out)
            if ctx.queue.get(job_id) is None:
                # deleted while its replay waited for its turn or was recorded: the atomic write made
                # the removed directory again for it; nothing of the job may stay
                shutil.rmtree(d, ignore_errors=True)
                raise FileNotFoundError(out)
        # read now, not streamed from the file afterwards: a deletion from here on cannot make it a 500
        html = await run_in_threadpool(out.read_bytes)
    except ViewerError as exc:  # predicted for another hand than this server's, or its result damaged
        raise HTTPException(409, str(exc)) from None
    except FileNotFoundError:  # its result (being read) or its replay went with a deletion
        if ctx.queue.get(job_id) is None:
            raise HTTPException(404, f"job {job_id!r} was deleted while its replay was being made") from None
        raise HTTPException(410, "the job's result file is gone from the data directory") from None
    name = f"mirror-touch-{job_id[:8]}.html"
    return Response(html, media_type="text/html", headers={"Content-Disposition": f'attachment; filename="{name}"'})
