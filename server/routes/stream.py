"""WS /v1/stream: a live stream. Frames in, a prediction, the motion value and reflex events out, per frame.

Protocol (JSON text messages unless said otherwise):

* server -> client on connect: ``{"type": "hello", "k", "fps", "fingers", "sensors", "threshold", "reset_s"}``;
* client -> server, one frame: a **binary** message holding an encoded image (JPEG, PNG, ...), or
  ``{"type": "frame", "image": "<base64>", "t": seconds}`` (``t`` optional: default frame index / 30);
* server -> client per frame: ``{"type": "prediction", "frame", "t", "ready", "finger_max", "contact_prob",
  "motion", "events", "forces"?}``; ``ready`` is false (and the values null) for the first K-1 frames;
* client -> server: ``{"type": "config", "threshold"?, "reset_s"?, "forces"?: bool}`` (answered
  ``{"type": "config", ...}``), ``{"type": "reset"}`` to start over;
* a bad message is answered ``{"type": "error", "detail"}`` and the stream goes on;
* ``?viewer=SESSION`` on the URL draws each prediction in that browser tab's 3D view (docs/demo.md).

Each connection has its own :class:`StreamingPredictor`, so a frame costs one frame encoding.
"""

from __future__ import annotations

import math

import numpy as np
from fastapi import APIRouter, WebSocket, WebSocketDisconnect
from fastapi.concurrency import run_in_threadpool

from mtnet.predict import PredictionInputError
from mtnet.reflex import (
    MotionStream,
    ReflexConfig,
    ReflexInputError,
    ReflexStream,
    finger_max,
)
from server.deps import Ctx
from server.media import MediaError, decode_base64_image, decode_image, loads_json

router = APIRouter(tags=["stream"])
FPS = 30.0
FRAME_KEYS = {"type", "image", "t"}
CONFIG_KEYS = {"type", "threshold", "reset_s", "forces"}


class Session:
    def __init__(self, ctx):
        self.p = ctx.predictor
        self.stream = self.p.stream()
        self.cfg = ReflexConfig(ctx.settings.reflex_threshold, ctx.settings.reflex_reset_s)
        self.reflex = ReflexStream(self.p.hand.fingers, self.cfg)
        self.motion = MotionStream()
        self.frame = -1
        self.last_t = -math.inf
        self.forces = False
        self.last_forces: np.ndarray | None = None  # for a 3D view that follows this stream

    def reset(self) -> None:
        self.stream.reset()
        self.reflex = ReflexStream(self.p.hand.fingers, self.cfg)
        self.motion.reset()
        self.frame, self.last_t = -1, -math.inf

    def push(self, img: np.ndarray, t: float | None) -> dict:
        """``t``: the frame's time, s (None: frame index / 30)."""
        frame = self.frame + 1
        untimed, t = t is None, frame / FPS if t is None else t
        if not math.isfinite(t):
            raise ReflexInputError(f"frame time {t} must be a finite number of seconds")
        if t < self.last_t and untimed:  # after a frame with its own time: the index's time lies before it
            raise ReflexInputError(f"frame {frame} has no time, so it is timed by its index ({frame} / {FPS:g} = {t:.4g} s), "
                                   f"which is before the last frame's {self.last_t:.4g} s: once a frame gives its time "
                                   "(\"t\"), give every frame one, or send {\"type\": \"reset\"} to start over")
        if t < self.last_t:
            raise ReflexInputError(f"frame time {t:.4g} s is before the last frame's {self.last_t:.4g} s: times must not go "
                                   "back (a new recording: send {\"type\": \"reset\"} first)")
        pred = self.stream.push(img)
        self.last_forces = None if pred is None else pred.forces
        motion = self.motion.push(img)
        self.frame, self.last_t = frame, t
        out = {"type": "prediction", "frame": frame, "t": t, "ready": pred is not None, "motion": round(motion, 6),
               "finger_max": None, "contact_prob": None, "events": []}  # fmt: skip
        if pred is not None:
            h = self.p.hand
            fm = finger_max(np.linalg.norm(pred.forces, axis=-1)[None], h.taxel_finger, h.n_fingers)[0]
            events = self.reflex.push(t, fm, frame=frame)
            out.update(
                finger_max=dict(zip(h.fingers, np.round(fm, 6).tolist())),
                contact_prob=dict(zip(h.sensor_names, np.round(pred.contact_prob.astype(float), 6).tolist())),
                events=[e.to_dict() for e in events],
            )
            if self.forces:
                out["forces"] = np.round(pred.forces.astype(float), 6).tolist()
        return out


@router.websocket("/stream")
async def stream(ws: WebSocket, ctx: Ctx):
    await ws.accept()
    s = Session(ctx)
    viewer_session = ws.query_params.get("viewer")  # ?viewer=SESSION: draw the predictions in that 3D view
    h = ctx.predictor.hand
    await ws.send_json({"type": "hello", "k": ctx.predictor.k, "fps": FPS, "fingers": h.fingers, "sensors": h.sensor_names,
                        "threshold": s.cfg.threshold, "reset_s": s.cfg.reset_s})  # fmt: skip
    try:
        while True:
            msg = await ws.receive()
            if msg["type"] == "websocket.disconnect":
                return
            try:
                reply = await _handle(s, msg, ctx)
            except (MediaError, PredictionInputError, ReflexInputError, ValueError) as exc:
                reply = {"type": "error", "detail": str(exc)}
            if viewer_session and reply.get("type") == "prediction":  # the page's 3D view follows the stream
                ws.app.state.viewer.show_live(viewer_session, s.last_forces, reply["events"], reply["t"], s.reflex)
            await ws.send_json(reply)
    except WebSocketDisconnect:
        return


async def _handle(s: Session, msg: dict, ctx) -> dict:
    limits = ctx.settings.max_image_pixels, ctx.settings.max_image_bytes  # a binary frame's and a base64 one's alike
    if msg.get("bytes") is not None:
        img = await run_in_threadpool(decode_image, msg["bytes"], f"frame {s.frame + 1}", *limits)
        return await run_in_threadpool(s.push, img, None)
    m = loads_json(msg.get("text") or "", "JSON message")
    if not isinstance(m, dict) or "type" not in m:
        raise MediaError("a text message is a JSON object with a 'type': frame, config or reset")
    kind = m["type"]
    allowed = {"frame": FRAME_KEYS, "reset": {"type"}}.get(kind)
    unknown = sorted(set(m) - allowed) if allowed else []
    if unknown:  # a misspelt key ("time" for "t") was ignored, the frame timed by its index without a word
        raise MediaError(f"unknown {kind} key{'s' if len(unknown) > 1 else ''} {', '.join(map(repr, unknown))}: a {kind} "
                         f"message holds {', '.join(sorted(allowed))}")
    if kind == "frame":
        t = None if m.get("t") is None else _number(m["t"], "t", "a number of seconds")
        img = await run_in_threadpool(decode_base64_image, m.get("image"), f"frame {s.frame + 1}", *limits)
        return await run_in_threadpool(s.push, img, t)
    if kind == "reset":
        s.reset()
        return {"type": "reset"}
    if kind == "config":
        unknown = sorted(set(m) - CONFIG_KEYS)
        if unknown:  # a misspelt key would otherwise leave the setting as it was, silently
            hint = " (the stream's names are threshold and reset_s)" if any(k.startswith("reflex_") for k in unknown) else ""
            raise MediaError(f"unknown config key{'s' if len(unknown) > 1 else ''} {', '.join(map(repr, unknown))}{hint}: "
                             f"a config message may set {', '.join(sorted(CONFIG_KEYS - {'type'}))}")
        th = _number(m.get("threshold", s.cfg.threshold), "threshold")
        rs = _number(m.get("reset_s", s.cfg.reset_s), "reset_s")
        s.cfg = ReflexConfig(th, rs)
        s.reflex.config = s.cfg
        if "forces" in m:
            if not isinstance(m["forces"], bool):
                raise MediaError("'forces' must be true or false")
            s.forces = m["forces"]
        return {"type": "config", "threshold": s.cfg.threshold, "reset_s": s.cfg.reset_s, "forces": s.forces}
    raise MediaError(f"unknown message type {kind!r}: frame, config or reset")


def _number(value, name: str, kind: str = "a number") -> float:
    """A JSON number as a float; a MediaError for anything else, an integer too large
    for a float among them (JSON's integers have no bound, a float's do)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise MediaError(f"'{name}' must be {kind}")
    try:
        return float(value)
    except OverflowError:
        raise MediaError(f"'{name}' is an integer of {len(str(abs(value)))} digits, too large for {kind}") from None
