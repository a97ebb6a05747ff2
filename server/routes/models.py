"""The loaded models, with their hand and recorded metrics."""

from __future__ import annotations

from fastapi import APIRouter, HTTPException

from server.deps import Context, Ctx
from server.schemas import HandInfo, ModelInfo, ModelList

router = APIRouter(prefix="/models", tags=["models"])


def model_info(ctx: Context) -> ModelInfo:
    p, h = ctx.predictor, ctx.predictor.hand
    return ModelInfo(
        name="mtnet", checkpoint=ctx.checkpoint, saved=p.info.get("saved"), k=p.k, image_height=p.height, image_width=p.width,
        hand=HandInfo(
            name=h.name, identity=h.identity(), n_taxels=h.n_taxels, n_sensors=h.n_sensors, n_fingers=h.n_fingers,
            fingers=h.fingers, sensors=h.sensor_names, sensor_finger=[s.finger for s in h.sensors],
        ),
        metrics=p.info.get("metrics"),
        fast_inference=p.fast,
    )  # fmt: skip


def _get(ctx: Context, name: str) -> ModelInfo:
    if name != "mtnet":
        raise HTTPException(404, f"no model {name!r}; this server has: mtnet")
    return model_info(ctx)


@router.get("", response_model=ModelList, summary="The loaded models")
def list_models(ctx: Ctx) -> ModelList:
    return ModelList(models=[model_info(ctx)])


@router.get("/{name}", response_model=ModelInfo, summary="One model", responses={404: {"description": "No such model"}})
def get_model(name: str, ctx: Ctx) -> ModelInfo:
    return _get(ctx, name)


@router.get("/{name}/hand", summary="The model's whole hand description (taxel positions, normals, links)",
            responses={404: {"description": "No such model"}})  # fmt: skip
def get_hand(name: str, ctx: Ctx) -> dict:
    _get(ctx, name)
    return ctx.predictor.hand.to_dict()
