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
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
import torch

from mtnet.averaging import WeightAverage
from mtnet.checkpoint import save_checkpoint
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
        d = dict(d)
        model = MTNetConfig.from_dict(d.pop("model", {}))
        loss = LossConfig(**d.pop("loss", {}))
        augment = AugmentConfig(**d.pop("augment", {}))
        return cls(model=model, loss=loss, augment=augment, **d)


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
            raise ValueError(f"no episode in the split is long enough for a run of {run_length} windows")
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


@dataclass
class Distributed:
    """Where this process stands in a ``torchrun`` job (world 1 without one)."""

    rank: int = 0
    world: int = 1

    @property
    def main(self) -> bool:
        return self.rank == 0

    @classmethod
    def from_env(cls) -> "Distributed":
        world = int(os.environ.get("WORLD_SIZE", "1"))
        if world <= 1:
            return cls()
        import torch.distributed as dist

        if not dist.is_initialized():
            dist.init_process_group("gloo")  # CPU machines; NCCL is for GPUs
        return cls(dist.get_rank(), dist.get_world_size())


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


def clear_run_directory(out: Path) -> None:
    """Delete what a training run wrote into ``out`` (:data:`RUN_FILES`,
    :data:`RUN_DIRS`), nothing else that may be there."""
    for name in RUN_FILES:
        (out / name).unlink(missing_ok=True)
    for name in RUN_DIRS:
        if (out / name).is_dir():
            shutil.rmtree(out / name)


def train(data: str | Path, out: str | Path, cfg: TrainConfig, resume: bool = False, progress: bool = True,
          force: bool = False) -> Path:  # fmt: skip
    """Train on ``data``'s train split into run directory ``out``; return it.

    A directory that already holds a run is refused unless ``resume`` (go
    on from its last checkpoint) or ``force`` (delete it and start over).

    Under ``torchrun`` (``WORLD_SIZE`` > 1) every process draws its own
    batches (sampler seeded by seed + rank), gradients are averaged by
    DistributedDataParallel over gloo, and rank 0 alone logs, validates and
    writes checkpoints; the global batch is ``runs_per_batch`` x processes."""
    from tqdm import tqdm

    from mtnet.checkpoint import load_training_state, save_training_state
    from mtnet.data.windows import WindowDataset

    active = cfg.loss.active()
    if "proximity" in active and not cfg.model.proximity_head:
        raise ValueError('the proximity loss needs the model\'s proximity head: add "model": {"proximity_head": true} to the config')
    dist = Distributed.from_env()
    out = Path(out)
    if not force:  # with force every rank skips the check: rank 0 may be deleting the old run
        check_run_directory(out, resume)
    elif dist.main and not resume:
        clear_run_directory(out)
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(cfg.threads or max(1, (os.cpu_count() or 1) // dist.world))
    seed_everything(cfg.seed)  # the same initial weights on every rank
    closeness = "proximity" in active or cfg.loss.hard_negative_weight > 0
    train_set = WindowDataset(data, split="train", k=cfg.model.k, touch_maps="touch_map" in active, proximity=closeness,
                              touch_cell=cfg.model.touch_map_stride)
    hand = train_set.hand
    if (train_set.height, train_set.width) != (cfg.model.image_height, cfg.model.image_width):
        cfg.model.image_height, cfg.model.image_width = train_set.height, train_set.width
    model = MTNet(hand, cfg.model)
    optimiser = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=cfg.lr, weight_decay=cfg.weight_decay)
    sampler = RunSampler(train_set, cfg.run_length, cfg.contact_run_fraction, cfg.seed + dist.rank, cfg.augment)
    # rank 0 alone writes checkpoints, so it alone keeps the average
    average = WeightAverage(model, cfg.weight_average) if cfg.weight_average and dist.main else None
    start = 0
    if resume and (out / "state.pt").exists():
        start = load_training_state(out, model, optimiser, sampler, average, averaged=bool(cfg.weight_average))
        if not dist.main:  # the saved sampler state is rank 0's
            sampler.rng = np.random.default_rng([cfg.seed, dist.rank, start])
    loss_pass = LossPass(model, cfg.loss, cfg.hard_negative_from)
    step_pass = loss_pass
    if dist.world > 1:
        from torch.nn.parallel import DistributedDataParallel

        # ablations and the unaligned variant leave some heads unused
        step_pass = DistributedDataParallel(loss_pass, find_unused_parameters=True)
    has_val = any(e["split"] == "val" for e in train_set.manifest["episodes"])
    log_path = out / "losses.csv"
    writer = None
    seconds_before = 0.0
    if dist.main:
        (out / "train_config.json").write_text(json.dumps(cfg.to_dict(), indent=1))
        if start == 0 or not log_path.exists():
            with open(log_path, "w", newline="") as fh:
                csv.writer(fh).writerow(["step", "lr", "seconds", "total", *LOSS_NAMES, *AUX_LOSSES])
        else:
            seconds_before = truncate_log(log_path, start)
            if (out / "val.csv").exists():
                truncate_log(out / "val.csv", start)
        writer = _tensorboard(out, purge_step=start + 1 if start else None)
    model.train()
    bar = tqdm(total=cfg.steps, initial=start, desc=f"train {cfg.preset}", unit="step", disable=not (progress and dist.main))
    t0 = time.perf_counter() - seconds_before  # a resumed run's clock goes on from its checkpoint's
    running: dict[str, float] = {}
    log_rows = []
    for step in range(start, cfg.steps):
        for group in optimiser.param_groups:
            group["lr"] = lr_at(step, cfg)
        loss_pass.step = step
        terms = optimiser_step(step_pass, model, optimiser, sampler.draw(cfg.runs_per_batch), cfg.grad_clip, average)
        if not dist.main:
            continue
        values = {k: float(v.detach()) for k, v in terms.items()}
        for k, v in values.items():
            running[k] = 0.9 * running.get(k, v) + 0.1 * v
        log_rows.append([step + 1, optimiser.param_groups[0]["lr"], round(time.perf_counter() - t0, 2), values["total"], *[values.get(n, "") for n in (*LOSS_NAMES, *AUX_LOSSES)]])
        if writer is not None:
            for k, v in values.items():
                writer.add_scalar(f"loss/{k}", v, step + 1)
        if (step + 1) % cfg.log_every == 0 or step + 1 == cfg.steps:
            with open(log_path, "a", newline="") as fh:
                csv.writer(fh).writerows(log_rows)
            log_rows = []
            bar.set_postfix({k: f"{running[k]:.3g}" for k in ("total", "wmse_visual", "bce_contact", "kl_visual", "touch_map", "proximity") if k in running})
        bar.update(1)
        validate = cfg.val_every > 0 and ((step + 1) % cfg.val_every == 0 or step + 1 == cfg.steps)
        if validate or (step + 1) % cfg.checkpoint_every == 0 or step + 1 == cfg.steps:
            extra = {"step": step + 1, "train_seconds": round(time.perf_counter() - t0, 1), "processes": dist.world}
            if average is None:
                save_checkpoint(out, model, hand, cfg.to_dict(), extra=extra)
            else:  # the run's checkpoint is the average; raw/ keeps the last step's weights
                save_checkpoint(out, average.model, hand, cfg.to_dict(), extra={**extra, "weights": f"average (decay {cfg.weight_average})"})
                save_checkpoint(out / "raw", model, hand, cfg.to_dict(), extra={**extra, "weights": "the last step's, not averaged"})
            save_training_state(out, model, optimiser, sampler, step + 1, average)
        if validate and has_val:
            metrics = _validate(out, data, step + 1, writer)
            bar.write(f"step {step + 1} val: " + "  ".join(f"{k} {v:.3f}" for k, v in metrics.items() if v is not None))
            model.train()
    bar.close()
    if dist.world > 1:
        _check_replicas(model, out, dist)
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
        h.update(tensor.detach().contiguous().numpy().tobytes())
    return h.hexdigest()


def _check_replicas(model: MTNet, out: Path, dist: Distributed) -> None:
    """After a distributed run every rank must hold the same weights; rank 0
    records the digests in ``replicas.json`` and a mismatch is an error."""
    import torch.distributed as tdist

    # DDP broadcasts rank 0's buffers (BatchNorm statistics) before each
    # forward; after the last step each rank still holds its own
    for buffer in model.buffers():
        tdist.broadcast(buffer, src=0)
    digests: list = [None] * dist.world
    tdist.all_gather_object(digests, parameter_digest(model))
    if dist.main:
        (out / "replicas.json").write_text(json.dumps({"processes": dist.world, "digests": digests}, indent=1))
    tdist.barrier()
    tdist.destroy_process_group()
    if len(set(digests)) != 1:
        raise RuntimeError(f"distributed training ended with different weights on the {dist.world} processes: {digests}")


VAL_COLUMNS = ("nrmse", "s_cossim", "s_ccc", "t_iou", "w_f1", "t_iou_head", "w_f1_head")


def _validate(out: Path, data, step: int, writer) -> dict:
    """The five metrics on the val split from the checkpoint just written,
    appended to ``val.csv`` (and TensorBoard): a run shows how its inference
    path (the visual prior) is doing while it trains, not only its losses."""
    from mtnet.evaluate import evaluate

    result = evaluate(out, data, split="val", progress=False)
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
