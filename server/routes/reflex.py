"""POST /v1/reflex: the reflex simulator over a given force or per-finger sequence (a real robot's recording, say)."""

from __future__ import annotations

import numpy as np
from fastapi import APIRouter, Depends, HTTPException, Request

from mtnet.reflex import ReflexConfig, ReflexInputError, finger_max, simulate_reflex
from server.deps import Ctx
from server.schemas import ReflexRequest, ReflexResponse

router = APIRouter(tags=["reflex"])


def json_body(request: Request) -> None:
    """415 for a body that is not JSON (before FastAPI would call it a missing object)."""
    ctype = request.headers.get("content-type", "").split(";")[0].strip().lower()
    kind, _, subtype = ctype.partition("/")
    if kind != "application" or not (subtype == "json" or subtype.endswith("+json")):  # FastAPI's own JSON rule
        raise HTTPException(415, f"send application/json, not {ctype or 'no content type'!r}")


def _array(rows, ndim: int, name: str) -> np.ndarray:
    try:
        a = np.asarray(rows, dtype=np.float64)
    except ValueError:
        raise HTTPException(422, f"{name} is ragged: every frame needs the same number of values") from None
    if a.ndim != ndim or a.shape[0] == 0 or 0 in a.shape:
        raise HTTPException(422, f"{name} must be a non-empty array with {ndim} axes; got shape {a.shape}")
    return a


@router.post(
    "/reflex",
    response_model=ReflexResponse,
    response_model_exclude_none=True,
    summary="Run the reflex simulator over a force sequence",
    description=(
        "Give exactly one of `finger_max` (T, F), `magnitudes` (T, N) or `forces` (T, N, 3) of the model's hand, "
        "and `times` or `fps` (default 30). A finger flicks when its force exceeds `threshold` (default 0.2 N) and "
        "is ready again after `reset_s` (default 0.5 s) at or below it. NaN and infinite values are refused. The body is at "
        "most `max_body_bytes` (8 MiB: about 250 frames of `forces`); send `finger_max` for a long recording."
    ),
    responses={415: {"description": "Not JSON"}, 422: {"description": "Malformed input, NaN values, wrong shapes"}},
    dependencies=[Depends(json_body)],
)  # fmt: skip
def reflex(req: ReflexRequest, ctx: Ctx) -> ReflexResponse:
    hand = ctx.predictor.hand
    curve = None
    if req.finger_max is not None:
        fm = _array(req.finger_max, 2, "finger_max")
        default = hand.fingers if fm.shape[1] == hand.n_fingers else [f"finger{i}" for i in range(fm.shape[1])]
        fingers = req.fingers if req.fingers is not None else default  # [] is a wrong count, not "the default"
    else:
        a = _array(req.forces, 3, "forces") if req.forces is not None else _array(req.magnitudes, 2, "magnitudes")
        if a.shape[1] != hand.n_taxels:
            raise HTTPException(422, f"the model's hand {hand.name!r} has {hand.n_taxels} taxels; the sequence has {a.shape[1]}")
        if req.forces is not None and a.shape[2] != 3:
            raise HTTPException(422, f"forces must be (T, N, 3); got shape {a.shape}")
        fm = finger_max(a, hand.taxel_finger, hand.n_fingers)
        fingers = req.fingers if req.fingers is not None else hand.fingers
        curve = np.round(fm, 6).tolist()
    try:
        cfg = ReflexConfig(
            req.threshold if req.threshold is not None else ctx.settings.reflex_threshold,
            req.reset_s if req.reset_s is not None else ctx.settings.reflex_reset_s,
        )
        if req.times is not None:
            events = simulate_reflex(fm, times=req.times, fingers=fingers, config=cfg)
        else:
            events = simulate_reflex(fm, fps=req.fps or 30.0, fingers=fingers, config=cfg)
    except ReflexInputError as exc:
        raise HTTPException(422, str(exc)) from None
    return ReflexResponse(
        events=[e.to_dict() for e in events], fingers=list(fingers), frames=int(fm.shape[0]),
        threshold=cfg.threshold, reset_s=cfg.reset_s, finger_max=curve,
    )  # fmt: skip
