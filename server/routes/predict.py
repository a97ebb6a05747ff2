"""POST /v1/predict: one window of K frames -> forces, contacts, per-finger maxima (batched)."""

from __future__ import annotations

import asyncio

import numpy as np
import torch
from fastapi import APIRouter, HTTPException, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.exceptions import RequestValidationError
from pydantic import ValidationError
from starlette.datastructures import UploadFile
from starlette.exceptions import HTTPException as StarletteHTTPException

from mtnet.metrics import DEFAULT_THRESHOLD as CONTACT_THRESHOLD
from mtnet.predict import PredictionInputError, preprocess
from server.batching import Busy
from server.deps import Ctx, retry_headers
from server.media import MediaError, decode_base64_image, decode_image, loads_json
from server.schemas import GREY_PNG, BatchInfo, PredictRequest, PredictResponse
from server.uploads import read_limited_body

router = APIRouter(tags=["predict"])
FORM_FIELDS = {"frames", "include_forces"}

REQUEST_BODY = {
    "required": True,
    "content": {
        "application/json": {
            "schema": PredictRequest.model_json_schema(ref_template="#/components/schemas/{model}"),
            "example": {"frames": [GREY_PNG] * 5, "include_forces": False},  # a window the server takes, for "Try it out"
        },
        "multipart/form-data": {
            "schema": {
                "type": "object",
                "required": ["frames"],
                "properties": {
                    "frames": {"type": "array", "items": {"type": "string", "format": "binary"}, "description": "K image files, oldest first (repeat the field)."},
                    "include_forces": {"type": "boolean", "default": True},
                },
            }
        },
    },
}


@router.post(
    "/predict",
    response_model=PredictResponse,
    response_model_exclude_none=True,
    summary="Predict the touch of one window of K frames",
    description=(
        "Send exactly K frames (the model's window, see `GET /v1/models`), oldest first, as multipart image files "
        "(field `frames`, repeated) or as JSON with base64 images. The K frames must be of one size, any size up to "
        "`max_image_pixels` (each is resized to the model's input). The answer is for the last frame. Requests that "
        "arrive together run as one batch (dynamic batching, a bounded wait); `batch` says which."
    ),
    openapi_extra={"requestBody": REQUEST_BODY},
    responses={
        413: {"description": "Body too large, or a frame of more pixels than max_image_pixels"}, 415: {"description": "Neither JSON nor multipart"},
        422: {"description": "Wrong frame count, images that do not decode, malformed JSON"},
        429: {"description": "Too many predictions waiting; see Retry-After"},
    },
)  # fmt: skip
async def predict(request: Request, ctx: Ctx):
    p = ctx.predictor
    body = await read_limited_body(request, ctx.settings.max_image_bytes, "max_image_bytes")
    ctype = request.headers.get("content-type", "").split(";")[0].strip().lower()
    if ctype == "application/json":
        try:
            req = PredictRequest.model_validate(loads_json(body))
        except MediaError as exc:
            raise HTTPException(exc.status, str(exc)) from None
        except ValidationError as exc:  # read by hand (the body may be multipart): answered as FastAPI's own 422s are
            raise RequestValidationError([{**e, "loc": ("body", *e["loc"])} for e in exc.errors()]) from None
        raw, include = req.frames, req.include_forces
        decode = decode_base64_image
    elif ctype == "multipart/form-data":
        try:
            form = await request.form(max_files=64, max_fields=16)
        except StarletteHTTPException as exc:  # Starlette's 400 for a body that does not parse as multipart
            raise HTTPException(422, f"malformed multipart body: {exc.detail}") from None
        files = form.getlist("frames")
        if not files:
            raise HTTPException(422, "no 'frames' field: send the K images as repeated multipart file fields named 'frames'")
        if any(not isinstance(f, UploadFile) for f in files):
            raise HTTPException(422, "each 'frames' field must be an image file, not text")
        unknown = sorted(set(form.keys()) - FORM_FIELDS)
        if unknown:
            raise HTTPException(422, f"unknown field(s) {', '.join(map(repr, unknown))}: a window takes 'frames' (K image files) and 'include_forces'")
        raw = [await f.read() for f in files]
        include = _form_bool(form.get("include_forces", "true"), "include_forces")
        decode = decode_image
    else:
        raise HTTPException(415, f"send application/json or multipart/form-data, not {ctype or 'no content type'!r}")
    if len(raw) != p.k:
        raise HTTPException(422, f"a window is {p.k} frames; got {len(raw)}")

    def prepare() -> torch.Tensor:
        imgs = [decode(r, f"frame {i}", ctx.settings.max_image_pixels) for i, r in enumerate(raw)]
        sizes = {im.shape for im in imgs}
        if len(sizes) > 1:
            raise MediaError(f"the frames differ in size: {sorted((s[1], s[0]) for s in sizes)}")
        return preprocess(np.stack(imgs), p.height, p.width)

    try:
        window = await run_in_threadpool(prepare)
    except (MediaError, PredictionInputError) as exc:
        raise HTTPException(getattr(exc, "status", 422), str(exc)) from None
    try:
        fut = ctx.batcher.submit(window)
    except Busy as exc:
        raise HTTPException(429, f"{exc}; try again shortly", headers=retry_headers(ctx)) from None
    res = await asyncio.wrap_future(fut)
    return _response(ctx, res, include)


def _response(ctx, res, include: bool) -> PredictResponse:
    h = ctx.predictor.hand
    mag = np.linalg.norm(res.forces, axis=-1)
    fmax, smax = {}, {}
    for i, f in enumerate(h.fingers):
        on = h.taxel_finger == i
        fmax[f] = float(mag[on].max()) if on.any() else 0.0
    for i, s in enumerate(h.sensor_names):
        on = h.taxel_sensor == i
        smax[s] = float(mag[on].max()) if on.any() else 0.0
    return PredictResponse(
        model="mtnet",
        finger_max=fmax,
        contact_prob={s: float(v) for s, v in zip(h.sensor_names, res.contact_prob)},
        contact={s: smax[s] > CONTACT_THRESHOLD for s in h.sensor_names},
        forces=np.asarray(res.forces, np.float64).round(6).tolist() if include else None,
        batch=BatchInfo(id=res.batch_id, size=res.batch_size),
    )


def _form_bool(value, name: str) -> bool:
    """A multipart form's boolean: true/false, 1/0, yes/no, on/off (any case); anything else is refused,
    as the JSON form refuses it, rather than read as true."""
    v = str(value).strip().lower()
    if v in ("true", "1", "yes", "on"):
        return True
    if v in ("false", "0", "no", "off"):
        return False
    raise HTTPException(422, f"{name} must be true or false, not {str(value)[:40]!r}")


