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
import warnings
from pathlib import Path

import numpy as np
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

    With ``hand`` given (a :class:`~mtnet.hand.description.HandDescription`, or
    the path of a hand file), a checkpoint made for another hand is refused.
    ``map_location``: where the weights are read to (``cpu``, ``cuda`` or
    ``cuda:N``), and the model is returned there; CUDA asked for where there
    is none is a ``ValueError`` saying so, before any file is read.
    """
    from safetensors import SafetensorError, safe_open

    from mtnet.hand.description import HandDescription
    from mtnet.models.mtnet import MTNet
    from mtnet.train import ConfigError, model_config_from_dict

    _check_map_location(map_location)
    if isinstance(hand, (str, Path)):
        hand = HandDescription.load(hand)
    elif hand is not None and not isinstance(hand, HandDescription):
        raise TypeError(f"hand must be a HandDescription or the path of a hand file, not {type(hand).__name__}"
                        + (" (HandDescription.from_dict makes one of a dict)" if isinstance(hand, dict) else ""))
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
        config = model_config_from_dict(info["model_config"])
        stored = info["hand_identity"]
    except ConfigError as exc:
        raise CheckpointError(f"{run / INFO}: malformed model settings ({exc})") from None
    except (KeyError, TypeError, ValueError) as exc:
        raise CheckpointError(f"{run / INFO}: malformed checkpoint description ({type(exc).__name__}: {exc})") from None
    if ckpt_hand.identity() != stored:  # the hand was edited after training, or the identity
        raise CheckpointError(f"{run / INFO}: its hand description has identity {ckpt_hand.identity()}, but the checkpoint says it was "
                              f"trained for {stored}: the file was edited; restore it from the run that trained the weights")
    if hand is not None and hand.identity() != stored:
        differ = ", ".join(hand.differences(ckpt_hand))
        same_name = f" (another hand of the same name: its {differ} differ)" if hand.name == ckpt_hand.name else ""
        raise CheckpointError(
            f"{run}: this checkpoint was trained for hand {ckpt_hand.name!r} "
            f"({ckpt_hand.n_taxels} taxels, identity {stored}), not for hand {hand.name!r} "
            f"({hand.n_taxels} taxels, identity {hand.identity()}){same_name}; train one for this hand"
        )
    weights = run / WEIGHTS
    try:
        with safe_open(str(weights), framework="pt", device=map_location) as fh:  # one read: the metadata and the tensors
            weights_hand = (fh.metadata() or {}).get("hand_identity")
            state = {name: fh.get_tensor(name) for name in fh.keys()}
    except FileNotFoundError:
        raise CheckpointError(f"{weights}: not found") from None
    except (SafetensorError, OSError, ValueError, RuntimeError) as exc:
        raise CheckpointError(f"{weights}: not a readable safetensors file (truncated or another format: {exc})") from None
    if weights_hand is not None and weights_hand != stored:  # weights copied in from another run
        raise CheckpointError(f"{weights}: these weights were saved for hand identity {weights_hand}, but {INFO} beside them describes "
                              f"{stored}: the two files come from different runs; keep a run directory's files together")
    broken = [name for name, t in state.items() if t.is_floating_point() and not torch.isfinite(t).all()]
    if broken:
        raise CheckpointError(f"{weights}: {len(broken)} weight tensor(s) hold NaN or infinite values ({broken[0]}"
                              f"{', ...' if len(broken) > 1 else ''}): the run diverged or the file is damaged; use an earlier checkpoint")
    try:
        # built where the weights were read to: load_state_dict copies into the model's own tensors,
        # so a model built on the CPU would take CUDA weights back to the CPU
        model = MTNet(ckpt_hand, config).to(torch.device(map_location))
    except (TypeError, ValueError, IndexError, RuntimeError) as exc:
        raise CheckpointError(f"{run / INFO}: its model settings do not make a model ({type(exc).__name__}: {exc})") from None
    try:
        model.load_state_dict(state, strict=True)
    except RuntimeError as exc:
        raise CheckpointError(f"{weights}: weights do not fit the model its {INFO} describes ({str(exc)[:300]})") from None
    model.eval()
    return model, info


def _check_map_location(where) -> None:
    """Refuse a device the weights cannot be read to, naming it: safetensors
    would fail inside the read (a CPU build of torch has no pinned memory for
    ``cuda``), which the reader reports as a damaged weights file."""
    from mtnet.train import cpu_or_cuda

    cpu_or_cuda(where, f"map_location {where!r}", "cpu, cuda or cuda:N", "load with map_location='cpu'")


def checkpoint_identity(path: str | Path, info: dict) -> dict:
    """What names the weights an evaluation or prediction came from: the run's
    place, a digest of its weights file (the same weights anywhere give the
    same digest), its step and save time, and the mtnet version that read it.

    The digest reads the file's JSON header with its keys sorted: safetensors
    writes the metadata's keys in an order that changes from save to save, so
    the bytes of two saves of the same weights could differ."""
    import hashlib
    from importlib.metadata import PackageNotFoundError, version

    path = Path(path).resolve()
    weights = path / WEIGHTS if path.is_dir() else path.with_name(WEIGHTS)
    digest = hashlib.sha256()
    with open(weights, "rb") as fh:  # read whole by load_checkpoint before: the header is sound
        header = json.loads(fh.read(int.from_bytes(fh.read(8), "little")))
        digest.update(json.dumps(header, sort_keys=True).encode())
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    try:
        mtnet_version = version("mirror-touch")
    except PackageNotFoundError:  # run from a source tree that was never installed
        mtnet_version = None
    return {"path": str(weights.parent), "weights_sha256": digest.hexdigest()[:16], "step": info.get("step"),
            "saved": info.get("saved"), "mtnet_version": mtnet_version}


def save_training_state(out: Path, model, optimiser, sampler, step: int, average=None, ranks: list | None = None) -> None:
    """Write the resume state. ``state.pt`` is the unit of truth: it holds the
    step and every rank's sampler and torch random states beside the weights
    and optimiser moments, in one atomic write, so a kill can never leave
    weights of one step with random states of another. ``state.json``
    repeats the step (and rank 0's states) for people and tools to read; it
    is written after and only trusted where it agrees.

    ``ranks``: each rank's :func:`rng_states` under ``torchrun`` (gathered
    to rank 0); by default this process's alone."""
    ranks = ranks if ranks is not None else [rng_states(sampler)]
    state = {"optimiser": optimiser.state_dict(), "model": model.state_dict(), "step": int(step), "ranks": ranks}
    if average is not None:
        state["average"] = average.state_dict()
    with atomic_path(out / "state.pt") as tmp:
        torch.save(state, tmp)
    atomic_write_text(out / "state.json", json.dumps({"step": step, "processes": len(ranks), **ranks[0]}))


def rng_states(sampler) -> dict:
    """This process's random states a resume must restore: the batch sampler's and torch's
    (and this GPU's, where CUDA is in use: the model's sampling on a GPU draws from it)."""
    states = {"sampler_rng": sampler.rng.bit_generator.state, "torch_rng": torch.get_rng_state().tolist()}
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        states["cuda_rng"] = torch.cuda.get_rng_state().tolist()
    return states


def _set_rng_states(states: dict) -> None:
    torch.set_rng_state(torch.tensor(states["torch_rng"], dtype=torch.uint8))
    if "cuda_rng" in states and torch.cuda.is_available():  # a state saved on a GPU, resumed on a CPU: nothing to restore
        torch.cuda.set_rng_state(torch.tensor(states["cuda_rng"], dtype=torch.uint8))


def _restart_hint(path: Path) -> str:
    return f"restore {path.name} from a backup, or pass --force to delete the run and start over"


def load_training_state(out: Path, model, optimiser, sampler, average=None, averaged: bool | None = None,
                        rank: int = 0, world: int = 1, seed: int = 0) -> int:  # fmt: skip
    """Restore a run's training state; returns the step it was saved at.
    ``averaged``: whether the resuming config keeps a weight average (every
    rank says so, though rank 0 alone holds ``average``); by default, whether
    ``average`` is given. A run saved with an average and resumed without one,
    or the other way round, is refused: it would carry on with a checkpoint
    and a ``raw/`` that no longer say what they hold.

    ``rank`` of ``world`` processes restores its own sampler state; a state
    saved without the other ranks' (before mtnet saved them all, or by a run
    of another size) re-seeds them from (``seed``, rank, step), as mtnet
    once did for every rank but 0, with a warning."""
    averaged = average is not None if averaged is None else averaged
    path = out / "state.pt"
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise
    except Exception as exc:  # noqa: BLE001 (truncated, or not a torch file: PytorchStreamReader, UnpicklingError, EOFError ...)
        raise CheckpointError(f"{path}: unreadable resume state ({type(exc).__name__}: {str(exc)[:200]}); {_restart_hint(path)}") from None
    if not isinstance(state, dict) or "model" not in state or "optimiser" not in state:
        raise CheckpointError(f"{path}: not a Mirror Touch resume state; {_restart_hint(path)}")
    if averaged and "average" not in state:
        raise CheckpointError(f"{path}: saved without a weight average, but this run's config asks for one (weight_average); resume with the config it was started with")
    if not averaged and "average" in state:
        raise CheckpointError(f"{path}: saved with a weight average, but this run's config has none (weight_average 0); resume with the config it was started with")
    meta_path = out / "state.json"
    if "step" in state:  # state.pt holds everything; state.json is only a copy
        step, ranks = int(state["step"]), state["ranks"]
    else:  # written before state.pt held its step: state.json alone says it, and only the checkpoint can confirm it
        try:
            meta = read_json(meta_path, CheckpointError)
        except CheckpointError as exc:
            raise CheckpointError(f"{exc}; {_restart_hint(meta_path)}") from None
        except FileNotFoundError:
            raise CheckpointError(f"{meta_path}: not found, and {path.name} (an older format) does not hold the step; {_restart_hint(meta_path)}") from None
        if not isinstance(meta, dict) or not {"step", "sampler_rng", "torch_rng"} <= set(meta):
            raise CheckpointError(f"{meta_path}: not a Mirror Touch resume state; {_restart_hint(meta_path)}")
        info_step = read_info(out).get("step") if (out / INFO).exists() else None
        if info_step is not None and info_step != meta["step"]:
            # the old order wrote state.pt, then state.json: a kill between them left weights of one step and a step of another
            raise CheckpointError(f"{meta_path}: says step {meta['step']} but {INFO} says step {info_step}: {path.name} and {meta_path.name} "
                                  f"may be of different steps (a run killed while saving); {_restart_hint(path)}")
        step, ranks = int(meta["step"]), [{"sampler_rng": meta["sampler_rng"], "torch_rng": meta["torch_rng"]}]
    model.load_state_dict(state["model"])
    optimiser.load_state_dict(state["optimiser"])
    if average is not None:
        average.load_state_dict(state["average"])
    if len(ranks) == world:
        mine = ranks[rank]
        sampler.rng.bit_generator.state = mine["sampler_rng"]
        _set_rng_states(mine)
    else:
        _set_rng_states(ranks[0])
        if rank == 0:
            sampler.rng.bit_generator.state = ranks[0]["sampler_rng"]
        else:
            sampler.rng = np.random.default_rng([seed, rank, step])
        if rank == 0 and world > len(ranks):
            warnings.warn(f"{path}: holds the sampler state of {len(ranks)} process(es), not of all {world}: the other ranks' samplers "
                          "are re-seeded, so this resumed run draws other batches than an uninterrupted one would", stacklevel=2)
        elif rank == 0:  # fewer processes than the run was started with: its global batch shrinks with them
            warnings.warn(f"{path}: the run was trained by {len(ranks)} processes and goes on with {world}: its global batch is now "
                          f"{world}/{len(ranks)} of what it was, and the batches drawn differ from an uninterrupted run's; "
                          f"resume it with torchrun --nproc_per_node {len(ranks)} to go on as it was", stacklevel=2)
    return step

