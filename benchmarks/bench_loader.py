"""Is the data loader fast enough? ``WindowDataset`` windows/s against what training consumes.

Measured in one run, on the same cores:

* loader, warm: windows per second of ``WindowDataset(split="train", k=5,
  touch_maps=True)`` (as the shipped model's command loads it)
  through ``DataLoader(batch_size=32, shuffle=True, num_workers=0)`` once the
  dataset is in memory (full epochs);
* loader, first epoch: the time from constructing the dataset (reading and
  decompressing every file) to the end of the first epoch;
* the run sampler: windows per second of the batches ``mtnet train``
  actually draws (runs of consecutive windows, ``mtnet/train.py``);
* training: windows per second of the shipped model's training step
  (``bench_train.shipped_step``) on those batches;
* the ratios loader / training and run sampler / training (goal: >= 10x, so
  loading never limits training).

Without ``--data`` the benchmark first generates a moderate dataset
(``--episodes``, default 100) into a temporary directory (not timed).
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import torch

from benchmarks import Result, bench_dataset, cores, human_bytes, load, machine, median, now, spread

BATCH = 32
K = 5
GOAL_RATIO = 10.0


# ------------------------------------------------------------------ what training consumes
def training_rate(ds, repeats: int, steps: int, warmup: int = 2) -> tuple[list[float], list[float], int]:
    """The shipped model's training step (``bench_train.shipped_step``: runs of
    windows, touch maps, the active losses, backward, clipping, AdamW, EMA
    update) on the dataset's own batches.

    Returns windows per second of training and of the run sampler that feeds
    it, one figure per repeat, and the windows per step."""
    from benchmarks.bench_train import shipped_step

    step, _, sampler, cfg, _ = shipped_step(ds)
    per_step = cfg.runs_per_batch * cfg.run_length
    batches = [sampler.draw(cfg.runs_per_batch) for _ in range(4)]
    for i in range(warmup):
        step(batches[i % len(batches)])
    rates, sampling = [], []
    for r in range(repeats):
        t0 = time.perf_counter()
        for i in range(steps):
            step(batches[(r * steps + i) % len(batches)])
        rates.append(steps * per_step / (time.perf_counter() - t0))
        t0 = time.perf_counter()
        for _ in range(50):
            sampler.draw(cfg.runs_per_batch)
        sampling.append(50 * per_step / (time.perf_counter() - t0))
    return rates, sampling, per_step


# ------------------------------------------------------------------ the loader
def _loader(ds, seed: int):
    from torch.utils.data import DataLoader

    return DataLoader(ds, batch_size=BATCH, shuffle=True, num_workers=0, generator=torch.Generator().manual_seed(seed))


def _epoch(ds, seed: int) -> tuple[float, int]:
    n = 0
    t0 = time.perf_counter()
    for batch in _loader(ds, seed):
        n += batch["frames"].shape[0]
    return time.perf_counter() - t0, n


def run(data: str | None = None, episodes: int = 100, repeats: int = 5, train_steps: int = 3, seed: int = 0) -> Result:
    torch.set_num_threads(cores())
    with tempfile.TemporaryDirectory(prefix="mtnet-bench-loader-") as tmp:
        root, generated = bench_dataset(data, episodes, Path(tmp), "loader", seed)
        return _measure(root, repeats, train_steps, generated, data is None)


def _measure(root: Path, repeats: int, train_steps: int, generated: float | None, temp: bool) -> Result:
    from mtnet.data import format as fmt
    from benchmarks.bench_train import shipped_dataset

    info = machine()
    date = now()
    manifest = fmt.read_manifest(root)

    # 1. first epoch, including loading (a fresh dataset each repeat)
    first, loads = [], []
    ds = None
    for r in range(max(3, repeats // 2 + 1)):
        del ds
        t0 = time.perf_counter()
        ds = shipped_dataset(root)
        loads.append(time.perf_counter() - t0)
        _epoch(ds, seed=r)
        first.append(time.perf_counter() - t0)
        print(f"[loader] first epoch incl. loading: {first[-1]:.2f} s (loading {loads[-1]:.2f} s)", file=sys.stderr, flush=True)

    # 2. warm epochs
    warm = []
    for r in range(repeats):
        dt, n = _epoch(ds, seed=100 + r)
        warm.append(n / dt)
    print(f"[loader] warm: {median(warm):.0f} windows/s", file=sys.stderr, flush=True)

    # 2b. indexing alone (no DataLoader, no collate)
    idx = torch.randperm(len(ds), generator=torch.Generator().manual_seed(1)).tolist()[: min(len(ds), 2000)]
    index_rates = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for i in idx:
            ds[i]
        index_rates.append(len(idx) / (time.perf_counter() - t0))

    # 3. the demo training step, and the run sampler that feeds it
    print("[loader] timing the shipped model's training step ...", file=sys.stderr, flush=True)
    train, sampling, per_step = training_rate(ds, repeats, train_steps)
    print(f"[loader] training: {median(train):.1f} windows/s", file=sys.stderr, flush=True)
    info["load_after"] = load()

    ratio = median(warm) / median(train)
    lo, hi = min(warm) / max(train), max(warm) / min(train)
    verdict = "meets" if ratio >= GOAL_RATIO else "MISSES"
    n_eps = len(manifest["episodes"])
    n_train = sum(e["split"] == "train" for e in manifest["episodes"])
    where = f"{n_eps}-episode dataset generated for the run" if temp else f"`{root}` ({n_eps} episodes)"
    rows = [
        ["dataset", f"{where}: train split, {n_train} episodes, {len(ds):,} windows of K={K} frames {ds.width}x{ds.height}, {human_bytes(ds.nbytes)} in memory"],
        ["loading (construct `WindowDataset`)", spread(loads) + " s"],
        ["first epoch incl. loading", spread(first) + " s"],
        ["loader, warm (DataLoader batch 32, shuffle, num_workers=0)", spread(warm, "{:.0f}") + " windows/s"],
        ["indexing only (`ds[i]`, random order, no collate)", spread(index_rates, "{:.0f}") + " windows/s"],
        ["run sampler (what `mtnet train` draws its batches with)", spread(sampling, "{:.0f}") + " windows/s"],
        [f"the shipped model's training step ({per_step} windows per step)", spread(train, "{:.1f}") + f" windows/s ({per_step / median(train):.2f} s per step)"],
        ["ratio loader / training", f"{ratio:.0f}x (worst/best pairing of runs {lo:.0f}x-{hi:.0f}x): {verdict} the goal of >= {GOAL_RATIO:.0f}x"],
        ["ratio run sampler / training", f"{median(sampling) / median(train):.0f}x"],
    ]
    notes = [
        f"Training is the step of `mtnet train --preset demo --ablate no_distribution`, the shipped model's command (`benchmarks/bench_train.py`'s `shipped_step`): {per_step} windows a step in runs of consecutive windows, every frame encoded once, touch maps, the active losses, backward, gradient clipping, AdamW, EMA update. The dataset is loaded with its touch maps, as that command loads it.",
        f"Same process, torch threads = {info['torch_threads']} ({info['cores']} cores); the first-epoch runs after the first read the files from the page cache.",
        f"Training: {repeats} repeats of {train_steps} steps after 2 warm-up steps; loader: {repeats} full warm epochs.",
    ]
    if generated is not None:
        notes.append(f"The dataset was generated first in {generated:.0f} s (not part of these figures).")
    return Result("loader", "Data loader vs. training (`benchmarks/bench_loader.py`)", ["measure", "value"], rows, notes, info, date)
