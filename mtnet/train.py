"""Training MTNet: presets, the loop, logging, checkpoints, resume.

Batches are *runs* of consecutive windows: a run of R windows of K frames
covers R + K - 1 frames, and every frame is encoded once per run, not K
times; the per-frame encoder is the costly part, so this trains several
times faster on a CPU than independent windows would, and the loss is the
same. A share of the runs is drawn around contacts (touch is sparse).
"""

from __future__ import annotations

import csv
import json
import math
import os
import random
import shutil
import time
import warnings
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
import torch

from mtnet.averaging import WeightAverage
from mtnet.checkpoint import save_checkpoint
from mtnet.data import format as fmt
from mtnet.data.augment import AugmentConfig, augment_run
from mtnet.io import atomic_path
from mtnet.losses import AUX_LOSSES, LOSS_NAMES, LossConfig, mtnet_losses
from mtnet.models.mtnet import MTNet, MTNetConfig


@dataclass
class TrainConfig:
    preset: str = "demo"
    steps: int = 4000  # docs/model.md: better than 3,000 (run 12; run 46 at twice the lr too), 8,000 only fits the training scenes (run 16); ~40-50 min on 2 cores
    runs_per_batch: int = 8  # runs of consecutive windows per batch (more runs: more scenes per batch)
    run_length: int = 6  # windows per run
    contact_run_fraction: float = 0.6  # share of runs drawn around a contact; 0 (their natural 45 %) cost 0.03 T-IoU on unseen scenes (docs/model.md, run 39); 0.8 was level over two seeds (runs 41-42)
    lr: float = 1e-3  # 2e-3 level at 4,000 steps (run 15), 5e-4 worse (run 47)
    weight_decay: float = 1e-4
    warmup_steps: int = 100
    grad_clip: float = 5.0
    # the step from which loss.hard_negative_weight applies (before it, off):
    # weighted from the start, run 44's touch maps left their early plateau later;
    # from step 1,500 (run 45) it still cost T-IoU
    hard_negative_from: int = 0
    weight_average: float = 0.0  # decay of an EMA of all weights that the checkpoint holds (mtnet/averaging.py; raw weights in RUN/raw/); 0: off. 0.998 was level on unseen scenes (docs/model.md, run 40)
    seed: int = 0
    val_every: int = 2000  # a validation of the default dataset's 200 val episodes takes ~1-3 min on 2 cores
    checkpoint_every: int = 500
    log_every: int = 10
    threads: int | None = None
    model: MTNetConfig = field(default_factory=MTNetConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    augment: AugmentConfig = field(default_factory=AugmentConfig)  # of training runs (mtnet/data/augment.py)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["model"] = self.model.to_dict()
        d["loss"] = self.loss.to_dict()
        d["augment"] = self.augment.to_dict()
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "TrainConfig":
        """A config from its :meth:`to_dict` form (or a config file's), checked
        by :meth:`validate`; an unknown key or a wrong type is a
        :class:`ConfigError` naming it, not a ``TypeError`` from the dataclass."""
        d = dict(d)
        parts = {}
        for name, kind, make in (("model", MTNetConfig, MTNetConfig.from_dict), ("loss", LossConfig, None), ("augment", AugmentConfig, None)):
            sub = d.pop(name, {})
            if not isinstance(sub, dict):
                raise ConfigError(f"{name} must be an object of {kind.__name__} settings, not {sub!r}")
            _refuse_unknown(sub, kind, f"{name}.")
            _check_fields(sub, _RULES[name], f"{name}.")  # before the dataclass's own checks, which compare values
            parts[name] = make(sub) if make else kind(**sub)
        _refuse_unknown(d, cls)
        _check_fields(d, _RULES["train"])
        cfg = cls(**parts, **d)
        cfg.validate()
        return cfg

    def validate(self) -> "TrainConfig":
        """Check the type and range of every setting, the nested model, loss
        and augment settings included, before a run writes anything: a
        wrong one would otherwise fail steps later (or never: steps 0) with a
        traceback, leaving a half-made run directory. Raises :class:`ConfigError`."""
        _check_fields(asdict(self), _RULES["train"])
        for name in ("loss", "augment"):
            _check_fields(asdict(getattr(self, name)), _RULES[name], f"{name}.")
        check_model_config(self.model)
        unknown = set(self.loss.weights) - set(LOSS_NAMES) - set(AUX_LOSSES)
        if unknown:
            raise ConfigError(f"unknown loss weights: {', '.join(sorted(unknown))}")
        if not self.loss.active():  # else the first step's backward fails on a loss of plain 0
            off = f" or switched off by --ablate {self.loss.ablate}" if self.loss.ablate != "none" else ""
            raise ConfigError(f"every loss has weight 0{off}: nothing to train; give at least one of loss.weights "
                              f"({', '.join(LOSS_NAMES)}) a weight above 0")
        return self


def check_model_config(model: MTNetConfig) -> MTNetConfig:
    """Check the type and range of every model setting (a training config's,
    or a checkpoint's as it loads); raises :class:`ConfigError`."""
    _check_fields(asdict(model), _RULES["model"], "model.")
    if model.touch_map_stride == 4 and len(model.channels) < 3:
        raise ConfigError(f"model.touch_map_stride 4 needs at least 3 stages in model.channels, not {list(model.channels)}")
    if not isinstance(model.blocks_per_stage, int) and len(model.blocks_per_stage) != len(model.channels):
        # e.g. a config that changes the demo preset's channels, whose blocks are counted per stage
        raise ConfigError(f"model.blocks_per_stage {list(model.blocks_per_stage)} has {len(model.blocks_per_stage)} counts but "
                          f"model.channels {list(model.channels)} has {len(model.channels)} stages; set model.blocks_per_stage "
                          "too (one count per stage, or one count for every stage)")
    return model


def model_config_from_dict(d) -> MTNetConfig:
    """A model config from its JSON form, every key known and every value checked."""
    if not isinstance(d, dict):
        raise ConfigError(f"the model settings must be an object, not {type(d).__name__}")
    _refuse_unknown(d, MTNetConfig, "model.")
    return check_model_config(MTNetConfig.from_dict(d))


class ConfigError(ValueError, TypeError):
    """A training setting of the wrong type or range, or an unknown one. A
    ValueError (the CLI prints it in one line); a TypeError too, so that
    callers that wrap a config file's ``TypeError`` with its name still do."""


def _refuse_unknown(d: dict, kind, prefix: str = "") -> None:
    from dataclasses import fields

    known = {f.name for f in fields(kind)}
    unknown = [k for k in d if k not in known]
    if unknown:
        raise ConfigError(f"unknown training setting {prefix + str(unknown[0])!r}" + (f" (and {len(unknown) - 1} more)" if len(unknown) > 1 else "")
                          + f"; the {kind.__name__} settings are {', '.join(sorted(known))}")


def _is_int(v) -> bool:
    return isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_))


def _is_number(v) -> bool:
    return (_is_int(v) or isinstance(v, (float, np.floating))) and math.isfinite(v)


#: what each kind of setting accepts, and how a message names it
_KINDS = {
    "int": (_is_int, "an integer"),
    "number": (_is_number, "a number"),
    "bool": (lambda v: isinstance(v, bool), "true or false"),
    "str": (lambda v: isinstance(v, str), "a string"),
    "ints": (lambda v: isinstance(v, (list, tuple)) and len(v) > 0 and all(_is_int(x) for x in v), "a non-empty list of integers"),
    "int_or_ints": (lambda v: _is_int(v) or (isinstance(v, (list, tuple)) and len(v) > 0 and all(_is_int(x) for x in v)), "an integer or a non-empty list of integers"),
    "opt_int": (lambda v: v is None or _is_int(v), "null or an integer"),
    "weights": (lambda v: isinstance(v, dict) and all(isinstance(k, str) and _is_number(x) for k, x in v.items()), "an object of loss names to numbers"),
}


def _at_least(low):
    return (lambda v: all(x >= low for x in (v if isinstance(v, (list, tuple)) else v.values() if isinstance(v, dict) else [v]) if x is not None), f">= {low}")


def _above(low):
    return (lambda v: v > low, f"> {low}")


def _between(low, high, high_open=False):
    return (lambda v: low <= v < high if high_open else low <= v <= high, f"in [{low}, {high}{')' if high_open else ']'}")


#: every setting's kind and range (None: any of its kind); a field missing here fails the test that checks them all
_RULES = {
    "train": {
        "preset": ("str", (lambda v: v in ("demo", "paper"), "'demo' or 'paper'")), "steps": ("int", _at_least(1)), "runs_per_batch": ("int", _at_least(1)), "run_length": ("int", _at_least(1)),
        "contact_run_fraction": ("number", _between(0, 1)), "lr": ("number", _above(0)), "weight_decay": ("number", _at_least(0)),
        "warmup_steps": ("int", _at_least(0)), "grad_clip": ("number", _above(0)), "hard_negative_from": ("int", _at_least(0)),
        "weight_average": ("number", _between(0, 1, high_open=True)), "seed": ("int", _at_least(0)), "val_every": ("int", _at_least(0)),
        "checkpoint_every": ("int", _at_least(1)), "log_every": ("int", _at_least(1)), "threads": ("opt_int", _at_least(1)),
    },
    "model": {
        "k": ("int", _at_least(1)), "image_height": ("int", _at_least(8)), "image_width": ("int", _at_least(8)), "channels": ("ints", _at_least(1)),
        "blocks_per_stage": ("int_or_ints", _at_least(1)), "spatial_channels": ("int", _at_least(0)), "touch_map_top_down": ("bool", None),
        "touch_map_stride": ("int", (lambda v: v in (4, 8), "4 or 8")), "proximity_head": ("bool", None), "feature_dim": ("int", _at_least(1)),
        "latent_dim": ("int", _at_least(1)), "tactile_hidden": ("ints", _at_least(1)), "decoder_hidden": ("int", _at_least(1)),
        "decoder_rank": ("int", _at_least(1)), "taxel_frequencies": ("int", _at_least(0)), "contrast_dim": ("int", _at_least(1)),
        "force_scale": ("number", _above(0)), "ema_momentum": ("number", _between(0, 1)), "decode_samples": ("bool", None),
    },
    "loss": {
        "weights": ("weights", _at_least(0)), "contact_weight": ("number", _above(0)), "force_scale": ("number", _above(0)),
        "temperature": ("number", _above(0)), "force_temperature": ("number", _above(0)), "prior_decode": ("number", _between(0, 1)),
        "peak_high": ("number", _above(1)), "peak_low": ("number", _between(0, 1, high_open=True)), "peak_visual": ("bool", None),
        "hard_negative_weight": ("number", _at_least(0)), "ablate": ("str", None),
    },
    "augment": {
        "on": ("bool", None), "brightness": ("number", _at_least(0)), "contrast": ("number", _between(0, 1, high_open=True)),
        "channel_gain": ("number", _between(0, 1, high_open=True)), "shift_cells": ("int", _at_least(0)), "shift_probability": ("number", _between(0, 1)),
    },
}


def _check_fields(d: dict, rules: dict, prefix: str = "") -> None:
    for name, value in d.items():
        if name not in rules:
            continue  # unknown keys are refused by _refuse_unknown; a dataclass field without a rule by the tests
        kind, limit = rules[name]
        ok, what = _KINDS[kind]
        if ok(value) and (limit is None or limit[0](value)):
            continue
        each = " each" if kind in ("ints", "int_or_ints", "weights") and limit else ""
        raise ConfigError(f"{prefix}{name} must be {what}{each}{' ' + limit[1] if limit else ''}, not {value!r}")


def preset(name: str) -> TrainConfig:
    """``demo``: small enough to train on 2 CPU cores in well under an hour;
    ``paper``: the full-size model, for a GPU."""
    if name == "demo":
        # three blocks at stride 8: +0.022 T-IoU, +0.018 W-F1 on unseen scenes over two seeds each (docs/model.md, runs 25 and 29)
        return TrainConfig(preset="demo", model=MTNetConfig(blocks_per_stage=(1, 1, 3, 1)))
    if name == "paper":
        return TrainConfig(
            preset="paper",
            steps=40000,
            runs_per_batch=8,
            run_length=16,
            lr=1e-3,
            val_every=2000,
            checkpoint_every=2000,
            model=MTNetConfig(channels=(32, 64, 128, 256), blocks_per_stage=2, feature_dim=256, latent_dim=64, tactile_hidden=(64, 128, 256), decoder_hidden=256, decoder_rank=128, contrast_dim=128),
        )
    raise ValueError(f"unknown preset {name!r}; choose demo or paper")


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


# ------------------------------------------------------------------ batches
class RunSampler:
    """Draws runs of consecutive windows from a :class:`WindowDataset`."""

    def __init__(self, dataset, run_length: int, contact_fraction: float, seed: int, augment: AugmentConfig | None = None):
        self.ds = dataset
        self.augment = augment if augment is not None and augment.enabled else None
        self.length = run_length
        self.starts = dataset.run_starts(run_length)
        if len(self.starts) == 0:
            if len(dataset) == 0:
                splits = "/".join(sorted(getattr(dataset, "splits", None) or ["chosen"]))
                raise ValueError(f"{getattr(dataset, 'root', 'the dataset')}: its {splits} split has no windows (no episodes "
                                 "there, or none of K frames); training needs episodes in the train split")
            k = getattr(dataset, "k", None)
            need = f" (an episode of {run_length + k - 1} frames or more at K = {k})" if k else ""
            raise ValueError(f"no episode in the split is long enough for a run of {run_length} windows{need}; "
                             "lower run_length (or the model's k) in the config")
        has = dataset.window_has_contact()
        # a run is "around a contact" when any of its windows targets a contact frame
        window_contact = np.array([has[s : s + run_length].any() for s in self.starts])
        self.contact_starts = self.starts[window_contact]
        self.contact_fraction = contact_fraction if len(self.contact_starts) else 0.0
        self.rng = np.random.default_rng(seed)

    def draw(self, n_runs: int) -> dict[str, torch.Tensor]:
        runs = []
        for _ in range(n_runs):
            pool = self.contact_starts if self.rng.random() < self.contact_fraction else self.starts
            run = self.ds.run(int(pool[self.rng.integers(len(pool))]), self.length)
            runs.append(augment_run(run, self.rng, self.augment, cell=getattr(self.ds, "touch_cell", 8)) if self.augment else run)
        return {k: torch.stack([r[k] for r in runs]) for k in runs[0]}

    def peek(self, n_runs: int) -> dict[str, torch.Tensor]:
        """The batch the next :meth:`draw` will give, without moving the sampler on."""
        state = self.rng.bit_generator.state
        try:
            return self.draw(n_runs)
        finally:
            self.rng.bit_generator.state = state


def run_windows(model: MTNet, frames: torch.Tensor, touch: bool = False):
    """(R, L + K - 1, 3, H, W) runs -> Z_v of every window (R * L, D), each
    frame encoded once; with ``touch`` also every frame's touch-map logits
    and features (R * (L + K - 1), ...)."""
    r, n = frames.shape[:2]
    k = model.config.k
    encoded = model.encode_frames(frames.flatten(0, 1), touch=touch)
    feats, maps = encoded if touch else (encoded, None)
    windows = feats.view(r, n, -1).unfold(1, k, 1).permute(0, 1, 3, 2)  # (R, L, K, C)
    z_v = model.fuse(windows.flatten(0, 1))
    return (z_v, maps, feats) if touch else z_v


def forward_runs(model: MTNet, batch: dict, unaligned: bool):
    """A training pass over a batch of runs (see :meth:`MTNet.forward`);
    the touch maps (and closeness) come along when the batch has them."""
    touch = "touch" in batch or "proximity" in batch
    z_v = run_windows(model, batch["frames"], touch=touch)
    if touch:
        z_v, maps, feats = z_v
    forces = batch["forces"].flatten(0, 1)
    out = model.forward_features(z_v, forces, unaligned=unaligned)
    if "touch" in batch:
        out.extra.update(touch_logits=maps, touch_target=batch["touch"].flatten(0, 1))
    if "proximity" in batch:  # every frame's closeness, and each window's last frame's
        k = model.config.k
        out.extra.update(closeness=batch["proximity"].flatten(0, 1), window_closeness=batch["proximity"][:, k - 1 :].flatten(0, 1))
        if model.proximity_head is not None:
            out.extra.update(proximity_logits=model.proximity(feats), proximity_target=out.extra["closeness"])
    return out, forces, batch["contact"].flatten(0, 1)


# ------------------------------------------------------------------ the loop
def lr_at(step: int, cfg: TrainConfig) -> float:
    if step < cfg.warmup_steps:
        return cfg.lr * (step + 1) / cfg.warmup_steps
    progress = (step - cfg.warmup_steps) / max(1, cfg.steps - cfg.warmup_steps)
    return cfg.lr * (0.05 + 0.95 * 0.5 * (1 + math.cos(math.pi * min(1.0, progress))))


class LossPass(torch.nn.Module):
    """One training pass, frames to loss terms, as a module: what
    DistributedDataParallel wraps (it synchronises gradients of whatever its
    ``forward`` touched, and the run pass uses several of MTNet's methods)."""

    def __init__(self, model: MTNet, loss: LossConfig, hard_negative_from: int = 0):
        super().__init__()
        self.model, self.hard_negative_from = model, hard_negative_from
        self._losses = (replace(loss, hard_negative_weight=0.0), loss)  # before and from hard_negative_from
        self.step = 0  # the training loop sets it before each pass

    @property
    def loss(self) -> LossConfig:
        return self._losses[self.step >= self.hard_negative_from]

    def forward(self, batch: dict) -> dict[str, torch.Tensor]:
        output, forces, contact = forward_runs(self.model, batch, self.loss.ablate == "unaligned")
        return mtnet_losses(output, forces, contact, self.model.taxel_sensor, self.loss)

    def unused_parameters(self, batch: dict | None = None) -> list[str]:
        """The model's parameters no pass of this loss configuration gives a
        gradient (the config decides it, not the batch): DDP must be told there
        are some (``find_unused_parameters``), or it fails at the second step,
        and only then, or it warns and walks the autograd graph every step.
        The projections feed the InfoNCE alone; the unaligned variant decodes
        the visual path from the prior, never from the visual posterior.
        tests/test_train_eval.py checks this against a real pass per ablation.

        With ``batch``, also those that a real pass over it leaves without a
        gradient: weights the rule above does not know of (a contact BCE of
        weight 0 leaves the contact head unused) are found too. The pass leaves
        the run as it was: torch's random state is put back, the gradients dropped."""
        heads = set()
        if "infonce" not in self.loss.active():
            heads |= {"proj_visual", "proj_tactile"}
        if self.loss.ablate == "unaligned":
            heads.add("visual_posterior_head")
        trained = [(n, p) for n, p in self.model.named_parameters() if p.requires_grad]
        unused = {n for n, _ in trained if n.split(".")[0] in heads}
        if batch is not None:
            with torch.random.fork_rng(devices=sorted({p.device.index for _, p in trained if p.is_cuda})):
                self.model.zero_grad(set_to_none=True)
                self(batch)["total"].backward()
                unused |= {n for n, p in trained if p.grad is None}
                self.model.zero_grad(set_to_none=True)
        return [n for n, _ in trained if n in unused]


@dataclass
class Distributed:
    """Where this process stands in a ``torchrun`` job (world 1 without one)."""

    rank: int = 0
    world: int = 1

    @property
    def main(self) -> bool:
        return self.rank == 0

    @classmethod
    def from_env(cls, backend: str = "gloo") -> "Distributed":
        """``backend``: gloo on CPUs, nccl for CUDA devices."""
        world = int(os.environ.get("WORLD_SIZE", "1"))
        if world <= 1:
            return cls()
        import torch.distributed as dist
        import torch.distributed.nn  # noqa: F401  before the group exists: see close

        if not dist.is_initialized():
            dist.init_process_group(backend)
        return cls(dist.get_rank(), dist.get_world_size())

    def close(self) -> None:
        """Destroy the process group once every rank is done with it, and free
        it here, its gloo worker threads joined, while Python is still whole.

        Why: a gloo worker drops its hold on a finished collective (and so its
        tensors, which takes the GIL) only after waking the caller. With the
        group still alive at exit, a worker descheduled at that moment asks
        for the GIL as the interpreter finalizes; Python ends such a thread
        with ``pthread_exit``, whose unwinding through the work's destructor
        is a C++ ``std::terminate`` ("terminate called without an active
        exception": about one 2-process run in 30 on 2 busy cores).
        ``destroy_process_group`` only forgets the group; it is freed when the
        last reference goes: the DDP wrapper's reducer holds one (the caller
        drops the wrapper; ``gc`` breaks its reference cycles), and
        ``torch.distributed.nn``, which DDP imports, binds ``group.WORLD`` as
        a default argument when first imported (so :meth:`from_env` imports it
        before the group exists: it binds None). The collection runs before the
        destroy so that the group's last reference is the Python one, whose
        release lets go of the GIL while the workers are joined."""
        if self.world <= 1:
            return
        import gc

        import torch.distributed as dist

        gc.collect()
        dist.barrier()
        dist.destroy_process_group()


def training_device(name: str | None = None) -> torch.device:
    """The device to train on: ``"cpu"``, ``"cuda"`` (or ``"cuda:N"``), or
    None / ``"auto"``: CUDA where this torch has it, else the CPU. CUDA asked
    for where there is none is a :class:`ValueError` saying so, before a
    file is written (torch would fail at the first step, or never say)."""
    if name in (None, "auto"):
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return cpu_or_cuda(name, f"device {name!r}", "cpu, cuda, cuda:N or auto", "train with --device cpu")


def cpu_or_cuda(name, what: str, choices: str, remedy: str) -> torch.device:
    """``name`` as a CPU or CUDA device, or a :class:`ValueError` that begins
    with ``what`` and names the ``choices`` (anything else), or says CUDA is
    not available here and what to do instead (``remedy``)."""
    try:
        device = torch.device(name)
    except (RuntimeError, TypeError):
        device = None
    if device is None or device.type not in ("cpu", "cuda"):
        raise ValueError(f"{what}: give {choices}")
    if device.type == "cuda" and not torch.cuda.is_available():
        build = "a CPU build" if torch.version.cuda is None else f"built for CUDA {torch.version.cuda}, but it finds no GPU"
        raise ValueError(f"{what}: CUDA is not available (torch {torch.__version__} is {build}); {remedy}")
    return device


def logged_terms(terms: dict[str, torch.Tensor], world: int = 1) -> dict[str, float]:
    """A step's loss terms as the logs show them (progress bar, ``losses.csv``,
    TensorBoard). Under ``torchrun`` (``world`` > 1) their mean over the
    ranks, one all-reduce of the detached terms a step: each rank's are of its
    own share of the global batch, whose mean the averaged gradients follow;
    rank 0's alone would be a sample as noisy as a single process's batch.
    Every rank must call it, with the same terms (the config decides them)."""
    names = sorted(terms)
    stacked = torch.stack([terms[n].detach().float() for n in names])
    if world > 1:
        import torch.distributed as tdist

        tdist.all_reduce(stacked)
        stacked = stacked / world
    return dict(zip(names, stacked.tolist()))


def _any_rank(flag: bool, device: torch.device) -> bool:
    """Whether ``flag`` holds on any rank: DDP's settings must be the same on all of them."""
    import torch.distributed as tdist

    t = torch.tensor([float(flag)], device=device)
    tdist.all_reduce(t, op=tdist.ReduceOp.MAX)
    return bool(t.item())


def optimiser_step(step_pass, model: MTNet, optimiser, batch: dict, grad_clip: float, average: WeightAverage | None = None) -> dict[str, torch.Tensor]:
    """One training step on ``batch``: the loss pass (``step_pass``, a
    :class:`LossPass`, DDP-wrapped or not), backward, gradient clipping, the
    optimiser step, the momentum pathway's EMA update and, when given, the
    weight average's; returns the terms."""
    terms = step_pass(batch)
    optimiser.zero_grad(set_to_none=True)
    terms["total"].backward()
    torch.nn.utils.clip_grad_norm_(model.parameters(), grad_clip)
    optimiser.step()
    model.update_momentum()
    if average is not None:
        average.update(model)
    return terms


#: What a training run writes into its directory: a run started over
#: (``force``) removes these, and only these.
RUN_FILES = ("checkpoint.json", "model.safetensors", "state.pt", "state.json", "losses.csv", "val.csv",
             "train_config.json", "loss_curves.png", "replicas.json")
RUN_DIRS = ("tensorboard", "raw")


def check_run_directory(out: Path, resume: bool) -> None:
    """Refuse to start a new run over one already in ``out`` (its checkpoint,
    log and training state would be overwritten) unless ``resume`` continues it."""
    if resume or not out.is_dir():
        return
    found = [n for n in ("model.safetensors", "state.pt", "losses.csv") if (out / n).exists()]
    if found:
        step = ""
        try:
            step = f" at step {json.loads((out / 'state.json').read_text())['step']:,}"
        except (OSError, ValueError, KeyError, TypeError):
            pass
        raise ValueError(f"{out} already holds a training run{step} ({', '.join(found)}); pass --resume to continue it, "
                         "--force to delete it and start over, or choose another --out")


def saved_train_config(out: Path) -> dict | None:
    """The training config a run in ``out`` was started with (its checkpoint's,
    else its ``train_config.json``, written before the first step); None when
    there is neither."""
    from mtnet.checkpoint import INFO, CheckpointError, read_info
    from mtnet.io import read_json

    if (out / INFO).exists() and isinstance(read_info(out).get("train_config"), dict):
        return read_info(out)["train_config"]
    if (out / "train_config.json").exists():
        saved = read_json(out / "train_config.json", CheckpointError)
        if not isinstance(saved, dict):
            raise CheckpointError(f"{out / 'train_config.json'}: not a training config; restore it, or pass --force to start over")
        return saved
    return None


def _flatten(d: dict, prefix: str = "") -> dict:
    flat = {}
    for k, v in d.items():
        if isinstance(v, dict) and k != "weights":
            flat.update(_flatten(v, f"{prefix}{k}."))
        else:
            flat[prefix + k] = v
    return flat


def flat_config(cfg: dict | None) -> dict:
    """A training config (its JSON form) as ``section.key -> value``, with the
    defaults of settings added since an older run saved it; {} for None."""
    if cfg is None:
        return {}
    try:  # an older run's config lacks settings added since: they take their defaults
        cfg = TrainConfig.from_dict(cfg).to_dict()
    except ValueError:
        pass
    return _flatten(json.loads(json.dumps(cfg)))


def setting_differences(a: dict, b: dict, labels: tuple[str, str], keys=None) -> list[str]:
    """``key: <labels[0]> value, <labels[1]> value`` for each key (of ``keys``,
    by default all of both) whose value differs between the flat dicts ``a`` and ``b``."""
    missing = object()
    keys = sorted(set(a) | set(b)) if keys is None else keys
    show = lambda d, k: repr(d[k]) if k in d else "(none)"  # noqa: E731
    return [f"{k}: {labels[0]} {show(a, k)}, {labels[1]} {show(b, k)}" for k in keys if a.get(k, missing) != b.get(k, missing)]


def check_resume(out: Path, cfg: TrainConfig, hand) -> None:
    """Refuse to resume the run in ``out`` with settings (``cfg``, after the
    dataset's image size is laid over it) other than those it was started
    with, or on a dataset of another hand: it would carry on toward another
    step count, switch losses mid-run, or relabel the checkpoint, and its
    checkpoint and ``train_config.json`` would no longer say how it was made.
    The caller always gives a whole config (the CLI builds one from the
    preset, --config and the options), so a plain resume matches a run made
    with the preset alone; any difference is refused, naming the keys."""
    from mtnet.checkpoint import INFO, read_info

    if (out / INFO).exists():
        info = read_info(out)
        step = info.get("step")
        if isinstance(step, int) and step > 0 and not (out / "state.pt").exists():
            # without it the resume would start over from step 0 and write over these weights
            raise ValueError(f"{out} holds a checkpoint at step {step:,} but not its training state, state.pt (the optimiser's "
                             "moments, the sampler's place and the random states a resume goes on from: a copy of a run may "
                             "have left it out, or the run stopped before writing its first); copy state.pt back to resume, "
                             "or train it anew from step 0 with --force (or another --out)")
        if "hand_identity" in info and info["hand_identity"] != hand.identity():
            saved_name = (info.get("hand") or {}).get("name", "?")
            raise ValueError(f"{out}: this run was trained for hand {saved_name!r} (identity {info['hand_identity']}), but the dataset "
                             f"is of hand {hand.name!r} (identity {hand.identity()}); resume it on a dataset of its own hand, "
                             "or start a new run with --force or another --out")
    saved = saved_train_config(out)
    if saved is None:
        return
    differ = setting_differences(flat_config(saved), flat_config(cfg.to_dict()), ("saved", "given"))
    if differ:
        listed = "; ".join(differ)
        raise ValueError(f"{out}: a resumed run keeps the settings it was started with, and these differ ({listed}); resume with the "
                         "same --preset, --ablate, --seed and --steps (a run started with a --config file needs the same --config "
                         "again, or one with these keys), or start a new run with --force or another --out to change them")


def clear_run_directory(out: Path) -> None:
    """Delete what a training run wrote into ``out`` (:data:`RUN_FILES`,
    :data:`RUN_DIRS`), nothing else that may be there."""
    for name in RUN_FILES:
        (out / name).unlink(missing_ok=True)
    for name in RUN_DIRS:
        if (out / name).is_dir():
            shutil.rmtree(out / name)


def train(data: str | Path, out: str | Path, cfg: TrainConfig, resume: bool = False, progress: bool = True,
          force: bool = False, device: str | None = None) -> Path:  # fmt: skip
    """Train on ``data``'s train split into run directory ``out``; return it.

    A directory that already holds a run is refused unless ``resume`` (go
    on from its last checkpoint) or ``force`` (delete it and start over).

    Under ``torchrun`` (``WORLD_SIZE`` > 1) every process draws its own
    batches (sampler seeded by seed + rank), gradients are averaged by
    DistributedDataParallel over gloo, and rank 0 alone logs (the mean of
    every rank's losses), writes checkpoints and scores the validation, whose
    episodes every rank predicts a share of (:func:`_validate`); the global
    batch is ``runs_per_batch`` x processes.

    ``device``: see :func:`training_device` (by default CUDA where there is
    one); under ``torchrun`` on CUDA each process takes the GPU of its
    ``LOCAL_RANK`` and gradients go over NCCL. Checkpoints and the resume
    state hold CPU tensors, and the validation runs on the CPU from the
    checkpoint file, as ``mtnet eval`` would."""
    from tqdm import tqdm

    from mtnet.checkpoint import load_training_state, rng_states, save_training_state
    from mtnet.data.windows import WindowDataset

    cfg.validate()  # before anything is written: a wrong setting must not leave a half-made run directory
    active = cfg.loss.active()
    if "proximity" in active and not cfg.model.proximity_head:
        raise ValueError('the proximity loss needs the model\'s proximity head: add "model": {"proximity_head": true} to the config')
    device = training_device(device)
    dist = Distributed.from_env("nccl" if device.type == "cuda" else "gloo")
    if device.type == "cuda" and dist.world > 1:
        device = torch.device("cuda", int(os.environ.get("LOCAL_RANK", "0")))
    if device.type == "cuda":
        torch.cuda.set_device(device)
    out = Path(out)
    if (out / fmt.MANIFEST).is_file():  # --data and --out swapped, most likely: the run's files would land among the episodes
        raise ValueError(f"{out} is a dataset (it holds {fmt.MANIFEST}); give --out a directory of the run's own, such as runs/NAME")
    closeness = "proximity" in active or cfg.loss.hard_negative_weight > 0
    train_set = WindowDataset(data, split="train", k=cfg.model.k, touch_maps="touch_map" in active, proximity=closeness,
                              touch_cell=cfg.model.touch_map_stride)
    hand = train_set.hand
    if cfg.val_every > 0:  # first read at the first validation: a file missing there failed the run after its steps
        fmt.check_split_files(data, "val", hand)
    if (train_set.height, train_set.width) != (cfg.model.image_height, cfg.model.image_width):
        if dist.main:  # the model is built for the frames it is given, and says so (it was silent)
            warnings.warn(f"the model takes the dataset's {train_set.width} x {train_set.height} frames, not the "
                          f"{cfg.model.image_width} x {cfg.model.image_height} of its settings; to train at another size, resize "
                          "the dataset (docs/data-format.md: the intrinsics must follow)", stacklevel=2)
        cfg.model.image_height, cfg.model.image_width = train_set.height, train_set.width
    # before the run directory is made: a split too short for the runs is refused with nothing written
    sampler = RunSampler(train_set, cfg.run_length, cfg.contact_run_fraction, cfg.seed + dist.rank, cfg.augment)
    if resume:  # a resumed run keeps its settings and its hand: refused here, before a file is touched
        check_resume(out, cfg, hand)
    if not force:  # with force every rank skips the check: rank 0 may be deleting the old run
        check_run_directory(out, resume)
    elif dist.main and not resume:
        clear_run_directory(out)
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(cfg.threads or max(1, (os.cpu_count() or 1) // dist.world))
    seed_everything(cfg.seed)  # the same initial weights on every rank
    model = MTNet(hand, cfg.model).to(device)  # initialised on the CPU: the same weights on any device
    optimiser = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=cfg.lr, weight_decay=cfg.weight_decay)
    # rank 0 alone writes checkpoints, so it alone keeps the average
    average = WeightAverage(model, cfg.weight_average) if cfg.weight_average and dist.main else None
    start = 0
    if resume and (out / "state.pt").exists():
        # every rank restores its own sampler state (saved by rank 0 for all of them)
        start = load_training_state(out, model, optimiser, sampler, average, averaged=bool(cfg.weight_average),
                                    rank=dist.rank, world=dist.world, seed=cfg.seed)
    loss_pass = LossPass(model, cfg.loss, cfg.hard_negative_from)
    step_pass = loss_pass
    if dist.world > 1:
        from torch.nn.parallel import DistributedDataParallel

        # unaligned and no_representational leave some heads unused, and so may loss weights of 0
        # (a real pass over the first batch tells); the default and the other ablations none
        first = {k: v.to(device) for k, v in sampler.peek(cfg.runs_per_batch).items()}
        step_pass = DistributedDataParallel(loss_pass, find_unused_parameters=_any_rank(bool(loss_pass.unused_parameters(first)), device),
                                            device_ids=[device.index] if device.type == "cuda" else None)
        del first
    has_val = any(e["split"] == "val" for e in train_set.manifest["episodes"])
    if cfg.val_every > 0 and not has_val and dist.main and not resume:  # val.csv and its curve were left out without a word
        warnings.warn(f"{data} has no val split: the run is not validated (val_every {cfg.val_every} asks for it); "
                      "give some episodes the split val (`mtnet data import --split val`)", stacklevel=2)
    log_path = out / "losses.csv"
    writer = None
    seconds_before = 0.0
    if dist.main:
        if not resume or not (out / "train_config.json").exists():  # a resumed run's is its own (check_resume saw it is this one)
            (out / "train_config.json").write_text(json.dumps(cfg.to_dict(), indent=1))
        if start == 0 or not log_path.exists():
            with open(log_path, "w", newline="") as fh:
                csv.writer(fh).writerow(["step", "lr", "seconds", "total", *LOSS_NAMES, *AUX_LOSSES])
        else:
            seconds_before = truncate_log(log_path, start)
            if (out / "val.csv").exists():
                truncate_log(out / "val.csv", start)
        # a resume hides the events logged past its state's step, from step 1 when it
        # starts over from none (a run killed before its first checkpoint)
        writer = _tensorboard(out, purge_step=start + 1 if resume else None)
    # the full-size encoder's widths, whatever the run's name says (a --config may shrink the paper preset)
    if dist.main and tuple(cfg.model.channels) == tuple(preset("paper").model.channels) and device.type == "cpu":
        minutes = (cfg.steps - start) * 30 / 60  # tens of seconds a step: said for the steps this run has left, at 30 s
        took = "days" if minutes > 48 * 60 else f"about {minutes / 60:.0f} h" if minutes >= 90 else f"about {max(minutes, 1):.0f} min"
        left = f"its {cfg.steps - start:,} steps would take {took}"
        warnings.warn("the paper preset's model is the full-size one, meant for a GPU: on a CPU a step takes tens of seconds "
                      f"({left}); train on a GPU (--device cuda), or use --preset demo", stacklevel=2)
    model.train()
    bar = tqdm(total=cfg.steps, initial=start, desc=f"train {cfg.preset}", unit="step", disable=not (progress and dist.main))
    t0 = time.perf_counter() - seconds_before  # a resumed run's clock goes on from its checkpoint's
    running: dict[str, float] = {}
    log_rows = []
    for step in range(start, cfg.steps):
        for group in optimiser.param_groups:
            group["lr"] = lr_at(step, cfg)
        loss_pass.step = step
        batch = {k: v.to(device, non_blocking=True) for k, v in sampler.draw(cfg.runs_per_batch).items()}  # on the CPU, the same tensors
        terms = optimiser_step(step_pass, model, optimiser, batch, cfg.grad_clip, average)
        values = logged_terms(terms, dist.world)  # every rank takes part: the mean over them
        validate = cfg.val_every > 0 and ((step + 1) % cfg.val_every == 0 or step + 1 == cfg.steps)
        checkpoint = validate or (step + 1) % cfg.checkpoint_every == 0 or step + 1 == cfg.steps
        if dist.main:
            for k, v in values.items():
                running[k] = 0.9 * running.get(k, v) + 0.1 * v
            log_rows.append([step + 1, optimiser.param_groups[0]["lr"], round(time.perf_counter() - t0, 2), values["total"], *[values.get(n, "") for n in (*LOSS_NAMES, *AUX_LOSSES)]])
            if writer is not None:
                writer.add_scalar("lr", optimiser.param_groups[0]["lr"], step + 1)
                for k, v in values.items():
                    writer.add_scalar(f"loss/{k}", v, step + 1)
            if (step + 1) % cfg.log_every == 0 or step + 1 == cfg.steps or checkpoint:  # a resume keeps the rows up to its checkpoint
                with open(log_path, "a", newline="") as fh:
                    csv.writer(fh).writerows(log_rows)
                log_rows = []
                bar.set_postfix({k: f"{running[k]:.3g}" for k in ("total", "wmse_visual", "bce_contact", "kl_visual", "touch_map", "proximity") if k in running})
            bar.update(1)
            if checkpoint:
                extra = {"step": step + 1, "train_seconds": round(time.perf_counter() - t0, 1), "processes": dist.world}
                if average is None:
                    save_checkpoint(out, model, hand, cfg.to_dict(), extra=extra)
                else:  # the run's checkpoint is the average; raw/ keeps the last step's weights
                    save_checkpoint(out, average.model, hand, cfg.to_dict(), extra={**extra, "weights": f"average (decay {cfg.weight_average})"})
                    save_checkpoint(out / "raw", model, hand, cfg.to_dict(), extra={**extra, "weights": "the last step's, not averaged"})
        if validate and has_val:  # every rank takes part (see _validate)
            metrics = _validate(out, data, step + 1, writer, dist)
            if dist.main:
                bar.write(f"step {step + 1} val: " + "  ".join(f"{k} {v:.3f}" for k, v in metrics.items() if v is not None))
            model.train()
        if checkpoint:
            # after the validation, which draws from torch's generator on every rank (loading
            # the checkpoint builds a model): the states saved are those the next step starts
            # from, so a resume from here is the run never interrupted
            ranks = None
            if dist.world > 1:  # every rank's random states, for rank 0 to save: a resume restores each rank's own
                import torch.distributed as tdist

                ranks = [None] * dist.world
                tdist.all_gather_object(ranks, rng_states(sampler))
            if dist.main:
                save_training_state(out, model, optimiser, sampler, step + 1, average, ranks=ranks)
    bar.close()
    if dist.world > 1:
        del step_pass  # DDP's reducer holds the process group, which dist.close frees
        digests = _check_replicas(model, out, dist)
        dist.close()
        if len(set(digests)) != 1:
            raise RuntimeError(f"distributed training ended with different weights on the {dist.world} processes: {digests}")
    if not dist.main:
        return out
    if writer is not None:
        writer.close()
    from mtnet.plots import plot_losses

    plot_losses(log_path, out / "loss_curves.png", title=f"MTNet training losses ({cfg.preset}, ablate={cfg.loss.ablate})")
    return out


def parameter_digest(model: torch.nn.Module) -> str:
    import hashlib

    h = hashlib.sha256()
    for name, tensor in sorted(model.state_dict().items()):
        h.update(name.encode())
        h.update(tensor.detach().cpu().contiguous().numpy().tobytes())  # a CUDA tensor has no numpy view
    return h.hexdigest()


def _check_replicas(model: MTNet, out: Path, dist: Distributed) -> list[str]:
    """After a distributed run every rank must hold the same weights; rank 0
    records the digests in ``replicas.json``; returns them (on every rank),
    for the caller to refuse a mismatch once the process group is closed."""
    import torch.distributed as tdist

    # DDP broadcasts rank 0's buffers (BatchNorm statistics) before each
    # forward; after the last step each rank still holds its own
    for buffer in model.buffers():
        tdist.broadcast(buffer, src=0)
    digests: list = [None] * dist.world
    tdist.all_gather_object(digests, parameter_digest(model))
    if dist.main:
        (out / "replicas.json").write_text(json.dumps({"processes": dist.world, "digests": digests}, indent=1))
    return digests


VAL_COLUMNS = ("nrmse", "s_cossim", "s_ccc", "t_iou", "w_f1", "t_iou_head", "w_f1_head")


def _validate(out: Path, data, step: int, writer, dist: Distributed | None = None) -> dict | None:
    """The five metrics on the val split from the checkpoint just written,
    appended to ``val.csv`` (and TensorBoard): a run shows how its inference
    path (the visual prior) is doing while it trains, not only its losses.

    Under ``torchrun`` every rank calls it: each predicts its share of the val
    episodes from the checkpoint file (rank r every world-th from the r-th),
    rank 0 gathers the predictions and scores the split from them as one
    process would (the same figures; it holds the whole split's predicted
    forces meanwhile). So no rank waits at the next collective while rank 0
    validates alone, which with a large model on a CPU could pass the process
    group's timeout (gloo's default is 30 minutes); each waits at most for the
    slowest share and rank 0's scoring. Returns the row on rank 0, None on the others."""
    from mtnet.evaluate import evaluate, predict_split

    predictions = None
    if dist is not None and dist.world > 1:
        import torch.distributed as tdist

        tdist.barrier()  # rank 0 has written the checkpoint the others read
        shares = [None] * dist.world if dist.main else None
        tdist.gather_object(predict_split(out, data, "val", share=(dist.rank, dist.world)), shares, dst=0)
        if not dist.main:
            return None
        predictions = {k: v for share in shares for k, v in share.items()}
    result = evaluate(out, data, split="val", progress=False, predictions=predictions)
    flat = {**result, **result.get("contact_head", {})}
    row = {k: flat.get(k, float("nan")) for k in VAL_COLUMNS}
    path = out / "val.csv"
    new = not path.exists()
    with open(path, "a", newline="") as fh:
        w = csv.writer(fh)
        if new:
            w.writerow(["step", *VAL_COLUMNS])
        w.writerow([step, *["" if row[k] is None else f"{row[k]:.5f}" for k in VAL_COLUMNS]])
    if writer is not None:
        for k, v in row.items():
            if v is not None:
                writer.add_scalar(f"val/{k}", v, step)
    return row


def truncate_log(path: Path, step: int) -> float:
    """Drop the rows of a step-indexed CSV log (``losses.csv``, ``val.csv``)
    past ``step``. A run killed between checkpoints has logged steps its
    checkpoint does not hold, and the resumed run logs them again; without this
    the log and the loss-curve PNG would hold those steps twice. Returns the
    ``seconds`` of the last row kept (0 when the log has no such column)."""
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    if not rows:
        return 0.0
    header, kept = rows[0], [r for r in rows[1:] if r and int(r[0]) <= step]
    with atomic_path(path) as tmp, open(tmp, "w", newline="") as fh:
        csv.writer(fh).writerows([header, *kept])
    if "seconds" not in header or not kept:
        return 0.0
    return float(kept[-1][header.index("seconds")])


def _tensorboard(out: Path, purge_step: int | None = None):
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:  # tensorboard is optional: the CSV log always exists
        return None
    # purge_step: on resume, hide the events a killed run wrote past its checkpoint
    return SummaryWriter(str(out / "tensorboard"), purge_step=purge_step)
