"""The experiment log at a glance: every run scored on the 800 unseen episodes, as a figure.

docs/model.md's log compares runs on the same 800 episodes no model here trained
on (every split of the datasets of seeds 777 and 4242), each set weighted by its
episodes as `scripts/pool_evals.py` pools them. This draws one row per run that
has all six sets committed under docs/experiments/ (runs 14, 15 and 17 were
scored on fewer and are left out), T-IoU, W-F1 and S-CCC side by side, with
the shipped model's value as a line and, around it, the band a training seed
alone moves that metric by (the largest difference between the log's pairs of
runs that differ only in their seed). A run outside the band moved the metric;
a run inside it did not show that it did.

    python scripts/plot_experiment_log.py --out docs/images/experiments/experiment_log.png
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO / "scripts"))
from pool_evals import load, pool, set_name  # a sibling script

from mtnet.evaluate import PAPER_ALIGNED

X = REPO / "docs" / "experiments"
SHIPPED = 37
# pairs of runs that differ only in the training seed (docs/model.md, runs 28, 29, 42)
SEED_PAIRS = [(13, 28), (25, 29), (41, 42), (37, 29)]
# runs that changed the preset: the three blocks at stride 8 (25, 29, 30) and the shipped model
PRESET_RUNS = {25, 29, 30, 37}
SETS = {f"{d} {s}" for d in ("vt_s777", "vt_s4242") for s in ("train", "val", "test")}
METRICS = [("t_iou", "T-IoU"), ("w_f1", "W-F1"), ("s_ccc", "S-CCC")]

# a few words per run; the log's own row says the rest
LABELS = {
    13: "no losses 8-9 (demo preset then)", 16: "8,000 steps", 18: "twice the scenes",
    19: "twice the scenes, 8,000 steps", 20: "encoder 1.5x as wide", 21: "last two stages wider",
    22: "80 x 60 frames", 23: "240 x 180 frames", 24: "2 blocks at stride 8", 25: "3 blocks at stride 8",
    26: "top-down path", 27: "3 blocks, 3,300 steps", 28: "run 13, seed 1", 29: "run 25, seed 1",
    30: "3 blocks in the preset", 31: "4 blocks at stride 8", 32: "decode latent means",
    33: "peak loss", 34: "peak loss, tactile only", 35: "shadows", 36: "proximity loss",
    37: "PointNet on loaded taxels (shipped)", 38: "proximity loss 0.2", 39: "no contact oversampling",
    40: "weight averaging", 41: "80 % contact runs", 42: "80 % contact runs, seed 1",
    43: "12 x 4 batches", 44: "hard negatives", 45: "hard negatives from 1,500",
    46: "3,000 steps at lr 2e-3", 47: "lr 5e-4", 48: "touch maps of 4-pixel cells", 49: "contact BCE weight 3", 50: "prior_decode 0.75", 51: "anti-aliased renders",
}


def run_files(n: int) -> list[Path]:
    if n == 13:  # scored after the fact, beside runs 18 and 10 (scripts/pool_evals.py's docstring)
        return sorted(X.glob("run18/run13_vt_s*.json")) + sorted(X.glob("seed4242/run13_*.json"))
    return sorted(p for p in X.glob(f"run{n}/run{n}_*.json") if re.search(r"_vt_s(777|4242)", p.name))


def pooled_runs() -> dict[int, dict]:
    """Run number -> its pooled figures, for every run with all six sets committed."""
    numbers = sorted({13} | {int(n) for d in X.glob("run*") for n in re.findall(r"run(\d+)", d.name)})
    out = {}
    for n in numbers:
        results = [load(p) for p in run_files(n)]
        if len(results) == len(SETS) and {set_name(r) for r in results} == SETS:
            out[n] = pool(results)
    return out


def draw(runs: dict[int, dict], out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    order = list(runs)
    fig, axes = plt.subplots(1, len(METRICS), figsize=(13, 0.28 * len(order) + 1.6), sharey=True)
    ys = range(len(order))
    for ax, (key, label) in zip(axes, METRICS):
        values = [runs[n][key] for n in order]
        spread = max(abs(runs[a][key] - runs[b][key]) for a, b in SEED_PAIRS if a in runs and b in runs)
        ref = runs[SHIPPED][key]
        ax.axvspan(ref - spread, ref + spread, color="0.88", zorder=0, label=f"run {SHIPPED} ± {spread:.3f} (a seed's largest move)")
        ax.axvline(ref, color="0.45", lw=1, zorder=1)
        colours = ["tab:green" if n in PRESET_RUNS else ("tab:red" if v < ref - spread else "tab:blue") for n, v in zip(order, values)]
        ax.scatter(values, ys, c=colours, s=22, zorder=2)
        ax.set_title(f"{label}, 800 unseen episodes")
        ax.text(0.98, 0.995, f"the paper's aligned MTNet: {PAPER_ALIGNED[key]:.2f}, off the axis \u2192", transform=ax.transAxes,
                ha="right", va="top", fontsize=7, color="0.3")
        ax.grid(axis="x", color="0.92")
        ax.legend(loc="lower right", fontsize=7, framealpha=0.9)
    axes[0].set_yticks(list(ys), [f"run {n}: {LABELS.get(n, '')}" for n in order], fontsize=8)
    axes[0].invert_yaxis()
    fig.suptitle("The experiment log (docs/model.md): green, the runs the preset took; red, below the shipped model by more than a seed's move",
                 fontsize=9)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, default=REPO / "docs" / "images" / "experiments" / "experiment_log.png")
    args = parser.parse_args(argv)
    runs = pooled_runs()
    if SHIPPED not in runs:
        raise SystemExit(f"error: run {SHIPPED}'s six evaluation sets are not under {X}")
    draw(runs, args.out)
    for n, p in runs.items():
        print(f"run {n}: T-IoU {p['t_iou']:.3f}  W-F1 {p['w_f1']:.3f}  S-CCC {p['s_ccc']:.3f}")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
