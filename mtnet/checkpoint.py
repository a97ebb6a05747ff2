"""Checkpoints: weights as safetensors, everything else as JSON.

A run directory holds ``model.safetensors`` (the weights; never a pickle),
``checkpoint.json`` (format, model and training configuration, the whole
hand description and its identity, step, metrics) and, for resuming only,
``state.pt`` (optimiser moments, read with ``weights_only=True``) and
``state.json`` (the step and the batch sampler's random state).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import torch

from mtnet.io import atomic_path, atomic_write_text, read_json

FORMAT_NAME = "mtnet-checkpoint"
FORMAT_VERSION = 1
WEIGHTS = "model.safetensors"
INFO = "checkpoint.json"


class CheckpointError(ValueError):
    """A checkpoint is missing, corrupt or made for something else; the message says what."""


def save_checkpoint(out: str | Path, model, hand, train_config: dict, extra: dict | None = None) -> Path:
    from safetensors.torch import save_file

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    tensors = {k: v.detach().contiguous().cpu() for k, v in model.state_dict().items()}
    with atomic_path(out / WEIGHTS) as tmp:
        save_file(tensors, str(tmp), metadata={"format": FORMAT_NAME, "hand_identity": hand.identity()})
    info = {
        "format": FORMAT_NAME,
        "version": FORMAT_VERSION,
        "model": "mtnet",
        "model_config": model.config.to_dict(),
        "train_config": train_config,
        "hand_identity": hand.identity(),
        "hand": hand.to_dict(),
        "saved": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        **(extra or {}),
    }
    old = read_info(out) if (out / INFO).exists() else {}
    if "metrics" in old and "metrics" not in info:
        info["metrics"] = old["metrics"]
    atomic_write_text(out / INFO, json.dumps(info, indent=1))
    return out


def read_info(path: str | Path) -> dict:
    path = Path(path)
    info_path = path / INFO if path.is_dir() else path.with_name(INFO)
    try:
        info = read_json(info_path, CheckpointError)
    except FileNotFoundError:
        raise CheckpointError(f"{info_path}: not found; a checkpoint is a run directory with {WEIGHTS} and {INFO}") from None
    if not isinstance(info, dict) or info.get("format") != FORMAT_NAME:
        raise CheckpointError(f"{info_path}: not a Mirror Touch checkpoint")
    if info.get("version") != FORMAT_VERSION:
        raise CheckpointError(f"{info_path}: checkpoint version {info.get('version')!r}, this mtnet reads {FORMAT_VERSION}")
    return info


def load_checkpoint(path: str | Path, hand=None, map_location: str = "cpu"):
    """Load a run directory (or its ``model.safetensors``) -> (model in eval mode, info).

    With ``hand`` given, a checkpoint made for another hand is refused.
    """
    from safetensors import SafetensorError
    from safetensors.torch import load_file

    from mtnet.hand.description import HandDescription
    from mtnet.models.mtnet import MTNet, MTNetConfig

    path = Path(path)
    if not path.exists():
        raise CheckpointError(f"{path}: not found; a checkpoint is a run directory with {WEIGHTS} and {INFO}")
    if path.is_file() and path.name not in (WEIGHTS, INFO):
        raise CheckpointError(f"{path}: a checkpoint is a run directory holding {WEIGHTS} and {INFO}; "
                              f"give the directory (or its {WEIGHTS}), not another file")
    run = path if path.is_dir() else path.parent
    info = read_info(run)
    try:
        ckpt_hand = HandDescription.from_dict(info["hand"], source=str(run / INFO))
        config = MTNetConfig.from_dict(info["model_config"])
        info["hand_identity"]
    except (KeyError, TypeError, ValueError) as exc:
        raise CheckpointError(f"{run / INFO}: malformed checkpoint description ({type(exc).__name__}: {exc})") from None
    if hand is not None and hand.identity() != info["hand_identity"]:
        raise CheckpointError(
            f"{run}: this checkpoint was trained for hand {info['hand']['name']!r} "
            f"({ckpt_hand.n_taxels} taxels, identity {info['hand_identity']}), not for hand {hand.name!r} "
            f"({hand.n_taxels} taxels, identity {hand.identity()}); train one for this hand"
        )
    weights = run / WEIGHTS
    try:
        state = load_file(str(weights), device=map_location)
    except FileNotFoundError:
        raise CheckpointError(f"{weights}: not found") from None
    except (SafetensorError, OSError, ValueError, RuntimeError) as exc:
        raise CheckpointError(f"{weights}: not a readable safetensors file (truncated or another format: {exc})") from None
    model = MTNet(ckpt_hand, config)
    try:
        model.load_state_dict(state, strict=True)
    except RuntimeError as exc:
        raise CheckpointError(f"{weights}: weights do not fit the model its {INFO} describes ({str(exc)[:300]})") from None
    model.eval()
    return model, info


def save_training_state(out: Path, model, optimiser, sampler, step: int, average=None) -> None:
    state = {"optimiser": optimiser.state_dict(), "model": model.state_dict()}
    if average is not None:
        state["average"] = average.state_dict()
    with atomic_path(out / "state.pt") as tmp:
        torch.save(state, tmp)
    atomic_write_text(out / "state.json", json.dumps({"step": step, "sampler_rng": sampler.rng.bit_generator.state, "torch_rng": torch.get_rng_state().tolist()}))


def load_training_state(out: Path, model, optimiser, sampler, average=None, averaged: bool | None = None) -> int:
    """Restore a run's training state; returns the step it was saved at.
    ``averaged``: whether the resuming config keeps a weight average (every
    rank says so, though rank 0 alone holds ``average``); by default, whether
    ``average`` is given. A run saved with an average and resumed without one,
    or the other way round, is refused: it would carry on with a checkpoint
    and a ``raw/`` that no longer say what they hold."""
    averaged = average is not None if averaged is None else averaged
    state = torch.load(out / "state.pt", map_location="cpu", weights_only=True)
    if averaged and "average" not in state:
        raise CheckpointError(f"{out / 'state.pt'}: saved without a weight average, but this run's config asks for one (weight_average); resume with the config it was started with")
    if not averaged and "average" in state:
        raise CheckpointError(f"{out / 'state.pt'}: saved with a weight average, but this run's config has none (weight_average 0); resume with the config it was started with")
    model.load_state_dict(state["model"])
    optimiser.load_state_dict(state["optimiser"])
    if average is not None:
        average.load_state_dict(state["average"])
    meta = json.loads((out / "state.json").read_text())
    sampler.rng.bit_generator.state = meta["sampler_rng"]
    torch.set_rng_state(torch.tensor(meta["torch_rng"], dtype=torch.uint8))
    return int(meta["step"])
