"""What a demo training step costs, and what the loaded-taxel PointNet saves.

Measured in one run, on the same batches and cores:

* the tactile pathway alone: the online PointNet's forward and backward plus
  the momentum PointNet's forward (what every step runs), with the MLP on the
  loaded taxels only (``TactileEncoder.forward``, what training uses) and on
  every taxel (``TactileEncoder.forward_every_taxel``, the plain formulation
  it equals);
* the whole training step of ``mtnet train --preset demo --ablate
  no_distribution`` (the shipped model's command: runs of windows, touch maps,
  the active losses, backward, clipping, AdamW, the EMA update) with either
  PointNet, called step by step in turn so the machine's changing speed hits
  both alike;
* from the step, the preset's 4,000 steps in minutes, and the ratio.

Without ``--data`` the benchmark first generates a small dataset (not timed).
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import torch

from benchmarks import Result, bench_dataset, cores, load, machine, median, now, spread


def shipped_config():
    """The training configuration of the shipped model's command (``mtnet
    train --preset demo --ablate no_distribution``)."""
    from mtnet.train import preset

    cfg = preset("demo")
    cfg.loss.ablate = "no_distribution"
    return cfg


def shipped_dataset(root):
    """``root``'s train split loaded as the shipped model's command loads it
    (with the touch maps its active losses need)."""
    from mtnet.data.windows import WindowDataset

    cfg = shipped_config()
    return WindowDataset(root, split="train", k=cfg.model.k, touch_maps="touch_map" in cfg.loss.active())


def shipped_step(data):
    """The training step of the shipped model's command (``mtnet train --preset
    demo --ablate no_distribution``) on ``data``, a dataset directory (its
    train split is loaded with touch maps) or such a ``WindowDataset`` already
    loaded: every frame of a run encoded once, touch maps, the active losses,
    backward, gradient clipping, AdamW, the EMA update
    (``mtnet.train.optimiser_step``, what the training loop runs).

    Returns ``(step, model, sampler, cfg, ds)``; ``step(batch)`` runs one step
    on a batch drawn by ``sampler.draw(cfg.runs_per_batch)``."""
    from mtnet.data.windows import WindowDataset
    from mtnet.models.mtnet import MTNet
    from mtnet.train import LossPass, RunSampler, optimiser_step

    cfg = shipped_config()
    ds = data if isinstance(data, WindowDataset) else shipped_dataset(data)
    torch.manual_seed(cfg.seed)
    model = MTNet(ds.hand, cfg.model)
    model.train()
    optimiser = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=cfg.lr, weight_decay=cfg.weight_decay)
    sampler = RunSampler(ds, cfg.run_length, cfg.contact_run_fraction, cfg.seed)
    step_pass = LossPass(model, cfg.loss)

    def step(batch):
        optimiser_step(step_pass, model, optimiser, batch, cfg.grad_clip)

    return step, model, sampler, cfg, ds


def _use(model, every_taxel: bool) -> None:
    """Point both PointNets (online and momentum) at one formulation."""
    for enc in (model.tactile_encoder, model.momentum_encoder):
        enc.__dict__.pop("forward", None)
        if every_taxel:
            enc.forward = enc.forward_every_taxel


def run(data: str | None = None, episodes: int = 100, repeats: int = 15, seed: int = 0) -> Result:
    torch.set_num_threads(cores())
    with tempfile.TemporaryDirectory(prefix="mtnet-bench-train-") as tmp:
        root, generated = bench_dataset(data, episodes, Path(tmp), "train", seed)
        return _measure(root, repeats, generated)


def _measure(root: Path, repeats: int, generated: float | None) -> Result:
    from mtnet.models.mtnet import CONTACT_THRESHOLD

    info = machine()
    date = now()
    step, model, sampler, cfg, ds = shipped_step(root)
    batches = [sampler.draw(cfg.runs_per_batch) for _ in range(6)]
    forces = [b["forces"].flatten(0, 1) / CONTACT_THRESHOLD for b in batches]
    loaded = [float((f.norm(dim=-1) > 0).float().mean()) for f in forces]
    per_step = cfg.runs_per_batch * cfg.run_length
    variants = {"loaded taxels": False, "every taxel": True}

    # 1. the tactile pathway alone, as a step runs it
    coords = model.taxel_coords
    tactile: dict[str, list[float]] = {name: [] for name in variants}
    for r in range(repeats + 3):
        for name, every in variants.items():
            _use(model, every)
            f = forces[r % len(forces)]
            t0 = time.perf_counter()
            model.tactile_encoder(coords, f).sum().backward()
            with torch.no_grad():
                model.momentum_encoder(coords, f)
            if r >= 3:
                tactile[name].append(time.perf_counter() - t0)
    model.zero_grad(set_to_none=True)
    print(f"[train] tactile pathway: {median(tactile['loaded taxels']) * 1e3:.1f} ms against {median(tactile['every taxel']) * 1e3:.1f} ms", file=sys.stderr, flush=True)

    # 2. the whole step, step by step in turn
    steps: dict[str, list[float]] = {name: [] for name in variants}
    for r in range(repeats + 2):
        for name, every in variants.items():
            _use(model, every)
            t0 = time.perf_counter()
            step(batches[r % len(batches)])
            if r >= 2:
                steps[name].append(time.perf_counter() - t0)
        if r >= 2:
            print(f"[train] step {r - 1}/{repeats}: {steps['loaded taxels'][-1]:.3f} s against {steps['every taxel'][-1]:.3f} s", file=sys.stderr, flush=True)
    _use(model, False)
    info["load_after"] = load()

    fast, plain = median(steps["loaded taxels"]), median(steps["every taxel"])
    pairs = sorted(p / f for f, p in zip(steps["loaded taxels"], steps["every taxel"]))
    saved = plain - fast
    tactile_saved = median(tactile["every taxel"]) - median(tactile["loaded taxels"])
    rows = [
        ["dataset", f"`{root}`: train split, {len(ds):,} windows of K={cfg.model.k} frames {ds.width}x{ds.height}" if generated is None else f"{len(ds):,} training windows of a dataset generated for the run"],
        ["batch", f"{cfg.runs_per_batch} runs of {cfg.run_length} windows ({per_step} windows, {per_step * ds.hand.n_taxels:,} taxel readings); loaded taxels {median(loaded):.1%} of them (median of {len(loaded)} batches, {min(loaded):.1%}-{max(loaded):.1%})"],
        ["tactile pathway (online forward + backward, momentum forward), loaded taxels / every taxel", f"{spread([t * 1e3 for t in tactile['loaded taxels']], '{:.1f}')} ms / {spread([t * 1e3 for t in tactile['every taxel']], '{:.1f}')} ms: {median(tactile['every taxel']) / median(tactile['loaded taxels']):.1f}x faster on the loaded taxels"],
        ["demo training step, loaded taxels (what `mtnet train` runs)", spread(steps["loaded taxels"], "{:.3f}") + " s"],
        ["demo training step, every taxel (the formulation before)", spread(steps["every taxel"], "{:.3f}") + " s"],
        ["ratio every taxel / loaded taxels", f"{plain / fast:.2f}x (step pairs {pairs[0]:.2f}x-{pairs[-1]:.2f}x); {saved * 1e3:.0f} ms a step saved, the tactile pathway alone {tactile_saved * 1e3:.0f} ms"],
        [f"the preset's {cfg.steps:,} steps at these medians", f"{cfg.steps * fast / 60:.1f} min against {cfg.steps * plain / 60:.1f} min (the steps alone: no checkpoints, logging or validation)"],
    ]
    notes = [
        "The step is `mtnet train --preset demo --ablate no_distribution`'s (the shipped model's command; `mtnet/train.py`): every frame of a run encoded once, touch maps, the active losses, backward, gradient clipping, AdamW, the EMA update. Both PointNets (online and momentum) use the variant being timed.",
        f"{repeats} timed steps of each variant after 2 warm-up pairs, called in turn on the same {len(batches)} batches and one model; the tactile pathway: {repeats} timed pairs after 3 warm-up ones. torch threads = {info['torch_threads']} ({info['cores']} cores).",
        "The two PointNets give the same outputs and gradients up to float rounding (tests/test_model.py); only the time differs.",
    ]
    if generated is not None:
        notes.append(f"The dataset was generated first in {generated:.0f} s (not part of these figures).")
    return Result("train", "Demo training step (`benchmarks/bench_train.py`)", ["measure", "value"], rows, notes, info, date)
