"""How long ``generate()`` takes for the default VT + Hand datasets (goal: <= 5 minutes).

Full mode generates the default datasets (2,000 VT episodes + 100 Hand
sequences, the ``GenerateConfig`` defaults) with one worker per core into a
temporary directory, ``repeats`` times. ``--quick`` generates a tenth
(200 + 10) and reports the full-size time as a clearly labelled linear
extrapolation (time per file x 2,100 files; start-up is scaled too, so the
extrapolation errs slightly high).
"""

from __future__ import annotations

import shutil
import sys
import tempfile
import time
from pathlib import Path

from benchmarks import Result, cores, dir_size, human_bytes, load, machine, median, now, seconds, spread

GOAL_S = 300.0
QUICK_SCALE = 10  # --quick generates 1/10 of the default counts


def _one_run(root: Path, episodes: int, sequences: int, workers: int, seed: int) -> dict:
    from mtnet.data.generate import GenerateConfig, generate

    if root.exists():
        shutil.rmtree(root)
    t0 = time.perf_counter()
    manifest = generate(root, GenerateConfig(episodes=episodes, hand_sequences=sequences, seed=seed), workers=workers, progress=sys.stderr.isatty())
    wall = time.perf_counter() - t0
    tot = manifest["totals"]
    return {
        "wall": wall,
        "vt_frames": tot["frames"],
        "hand_frames": tot["hand_frames"],
        "frames": tot["frames"] + tot["hand_frames"],
        "bytes": dir_size(root),
    }


def run(quick: bool = False, repeats: int | None = None, workers: int | None = None, keep: str | None = None, seed: int = 0) -> Result:
    from mtnet.data.generate import DEFAULT_EPISODES, DEFAULT_HAND_SEQUENCES

    info = machine()
    date = now()
    workers = workers or cores()
    full_files = DEFAULT_EPISODES + DEFAULT_HAND_SEQUENCES
    if quick:
        episodes, sequences = DEFAULT_EPISODES // QUICK_SCALE, DEFAULT_HAND_SEQUENCES // QUICK_SCALE
        repeats = repeats or 3
    else:
        episodes, sequences = DEFAULT_EPISODES, DEFAULT_HAND_SEQUENCES
        repeats = repeats or 1
    runs = []
    with tempfile.TemporaryDirectory(prefix="mtnet-bench-gen-") as tmp:
        root = Path(tmp) / "dataset"
        for r in range(repeats):
            print(f"[generate] run {r + 1}/{repeats}: {episodes} VT episodes + {sequences} Hand sequences, {workers} workers ...", file=sys.stderr, flush=True)
            runs.append(_one_run(root, episodes, sequences, workers, seed))
            print(f"[generate]   {runs[-1]['wall']:.1f} s", file=sys.stderr, flush=True)
        if keep:
            dest = Path(keep)
            if dest.exists():
                shutil.rmtree(dest)
            shutil.move(str(root), dest)
    info["load_after"] = load()

    walls = [r["wall"] for r in runs]
    last = runs[-1]
    fps = [r["frames"] / r["wall"] for r in runs]
    size = f"{episodes} VT episodes + {sequences} Hand sequences"
    rows = [
        ["dataset", size + (" (--quick: 1/10 of the default)" if quick else " (the defaults)")],
        ["workers", f"{workers} (of {info['cores']} cores)"],
        ["frames rendered", f"{last['frames']:,} ({last['vt_frames']:,} VT + {last['hand_frames']:,} Hand)"],
        ["wall time", spread(walls, "{:.1f}") + " s"],
        ["frames per second", spread(fps, "{:.0f}")],
        ["disk size", f"{human_bytes(last['bytes'])} ({last['bytes'] / max(1, last['frames']) / 1024:.1f} KiB per frame)"],
    ]
    notes = []
    if quick:
        est = median(walls) * full_files / (episodes + sequences)
        verdict = "meets" if est <= GOAL_S else "MISSES"
        rows.append(["EXTRAPOLATED full-size time (not measured)", f"{seconds(est)}: {verdict} the goal of <= {GOAL_S / 60:.0f} min"])
        rows.append(["EXTRAPOLATED full-size disk size (not measured)", human_bytes(last["bytes"] * full_files / (episodes + sequences))])
        notes.append(f"--quick: the full-size figures are a linear extrapolation (median wall time x {full_files}/{episodes + sequences} files), not a measurement; start-up is scaled too, so it errs high. Run without --quick for the real figure.")
    else:
        verdict = "meets" if median(walls) <= GOAL_S else "MISSES"
        rows.append(["goal", f"<= {GOAL_S / 60:.0f} min for the default datasets: {verdict} it (measured)"])
    notes.append("Wall time covers the whole `generate()` call: process-pool start-up, simulation, rendering (MuJoCo, software GL), compression and writing to a temporary directory.")
    title = "Dataset generation (`benchmarks/bench_generate.py`" + (", --quick)" if quick else ")")
    return Result("generate-quick" if quick else "generate", title, ["measure", "value"], rows, notes, info, date)
