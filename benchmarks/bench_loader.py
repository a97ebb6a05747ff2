"""Is the data loader fast enough? ``WindowDataset`` windows/s against what training consumes.

Measured in one run, on the same cores:

* loader, warm: windows per second of ``WindowDataset(split="train", k=5)``
  through ``DataLoader(batch_size=32, shuffle=True, num_workers=0)`` once the
  dataset is in memory (full epochs);
* loader, first epoch: the time from constructing the dataset (reading and
  decompressing every file) to the end of the first epoch;
* training: windows per second of a reference training step, a small
  per-frame ResNet encoder (below) forward + backward + Adam at batch 32 on
  real batches;
* the ratio warm-loader / training (goal: >= 10x, so loading never limits
  training).

Without ``--data`` the benchmark first generates a moderate dataset
(``--episodes``, default 100) into a temporary directory (not timed).
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import torch
from torch import nn

from benchmarks import Result, cores, human_bytes, load, machine, median, now, spread

BATCH = 32
K = 5
GOAL_RATIO = 10.0


# ------------------------------------------------------------------ the reference model
class BasicBlock(nn.Module):
    def __init__(self, cin: int, cout: int, stride: int = 1):
        super().__init__()
        self.conv1 = nn.Conv2d(cin, cout, 3, stride, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(cout)
        self.conv2 = nn.Conv2d(cout, cout, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(cout)
        self.skip = nn.Identity() if stride == 1 and cin == cout else nn.Sequential(nn.Conv2d(cin, cout, 1, stride, bias=False), nn.BatchNorm2d(cout))

    def forward(self, x):
        y = torch.relu(self.bn1(self.conv1(x)))
        return torch.relu(self.bn2(self.conv2(y)) + self.skip(x))


class ReferenceNet(nn.Module):
    """Per-frame ResNet (stem 3x3/2 to 16 ch, BasicBlocks 16-32-64-128 with strides 1-2-2-2,
    global average pool) -> mean over the K frames -> linear head to N*3 forces."""

    def __init__(self, n_taxels: int):
        super().__init__()
        self.n_taxels = n_taxels
        self.stem = nn.Sequential(nn.Conv2d(3, 16, 3, 2, 1, bias=False), nn.BatchNorm2d(16), nn.ReLU())
        self.blocks = nn.Sequential(BasicBlock(16, 16), BasicBlock(16, 32, 2), BasicBlock(32, 64, 2), BasicBlock(64, 128, 2))
        self.head = nn.Linear(128, n_taxels * 3)

    def forward(self, frames: torch.Tensor) -> torch.Tensor:  # (B, K, 3, H, W) uint8
        b, k = frames.shape[:2]
        x = frames.flatten(0, 1).float().div_(255.0)
        feats = self.blocks(self.stem(x)).mean((2, 3)).view(b, k, -1).mean(1)
        return self.head(feats).view(b, self.n_taxels, 3)


def training_rate(batches: list[dict], n_taxels: int, repeats: int, steps: int, warmup: int = 2) -> list[float]:
    """Windows per second of forward + backward + Adam, one figure per repeat."""
    torch.manual_seed(0)
    model = ReferenceNet(n_taxels)
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    model.train()

    def step(batch):
        opt.zero_grad(set_to_none=True)
        loss = nn.functional.mse_loss(model(batch["frames"]), batch["forces"])
        loss.backward()
        opt.step()

    for i in range(warmup):
        step(batches[i % len(batches)])
    rates = []
    for r in range(repeats):
        t0 = time.perf_counter()
        for i in range(steps):
            step(batches[(r * steps + i) % len(batches)])
        rates.append(steps * BATCH / (time.perf_counter() - t0))
    return rates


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
        generated = None
        if data is None:
            from mtnet.data.generate import GenerateConfig, generate

            root = Path(tmp) / "dataset"
            print(f"[loader] generating {episodes} VT episodes into {root} (not timed) ...", file=sys.stderr, flush=True)
            t0 = time.perf_counter()
            generate(root, GenerateConfig(episodes=episodes, hand_sequences=0, seed=seed), workers=cores(), progress=sys.stderr.isatty())
            generated = time.perf_counter() - t0
        else:
            root = Path(data)
        return _measure(root, repeats, train_steps, generated, data is None)


def _measure(root: Path, repeats: int, train_steps: int, generated: float | None, temp: bool) -> Result:
    from mtnet.data import format as fmt
    from mtnet.data.windows import WindowDataset

    info = machine()
    date = now()
    manifest = fmt.read_manifest(root)

    # 1. first epoch, including loading (a fresh dataset each repeat)
    first, loads = [], []
    ds = None
    for r in range(max(3, repeats // 2 + 1)):
        del ds
        t0 = time.perf_counter()
        ds = WindowDataset(root, split="train", k=K)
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

    # 3. the reference training step, on real batches
    batches = []
    for batch in _loader(ds, seed=7):
        batches.append(batch)
        if len(batches) == 4:
            break
    batches = [b for b in batches if b["frames"].shape[0] == BATCH] or batches
    print("[loader] timing the reference training step ...", file=sys.stderr, flush=True)
    train = training_rate(batches, ds.n_taxels, repeats, train_steps)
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
        ["reference training step (forward+backward+Adam, batch 32)", spread(train, "{:.1f}") + f" windows/s ({BATCH / median(train):.2f} s per step)"],
        ["ratio loader / training", f"{ratio:.0f}x (worst/best pairing of runs {lo:.0f}x-{hi:.0f}x): {verdict} the goal of >= {GOAL_RATIO:.0f}x"],
    ]
    notes = [
        "Reference model (`benchmarks/bench_loader.py:ReferenceNet`): per frame, conv 3x3/2 to 16 channels + BatchNorm + ReLU, BasicBlocks 16-32-64-128 (strides 1-2-2-2), global average pool; mean over the 5 frames; linear head to N*3 forces; MSE loss; Adam; uint8 to float conversion inside the model.",
        f"Same process, torch threads = {info['torch_threads']} ({info['cores']} cores); the first-epoch runs after the first read the files from the page cache.",
        f"Training: {repeats} repeats of {train_steps} steps after 2 warm-up steps; loader: {repeats} full warm epochs.",
    ]
    if generated is not None:
        notes.append(f"The dataset was generated first in {generated:.0f} s (not part of these figures).")
    return Result("loader", "Data loader vs. training (`benchmarks/bench_loader.py`)", ["measure", "value"], rows, notes, info, date)
