"""What training compute bought: the experiment log's runs 13-29 on unseen seeds, as a figure.

Each point is one run of docs/model.md's log, scored on the same 800 episodes
no model here trained on (every split of the datasets of seeds 777 and 4242),
each set weighted by its episodes as `scripts/pool_evals.py` does. The x axis
is the run's training time alone on the 2-core development machine, estimated
as steps x seconds per step, with the seconds per step of each encoder width, depth or frame size
measured side by side (60 steps each, in turn), so that the
runs' own wall-clock times, which other jobs on the machine stretched, do not
blur the comparison. Runs 28 and 29 are runs 13 and 25 again with another training
seed: the band between each pair is what a seed alone moves, for reading every other run.

    python scripts/plot_compute_runs.py --out docs/images/experiments/compute_vs_quality.png
"""

from __future__ import annotations

import argparse
import importlib.util
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
X = REPO / "docs" / "experiments"

# seconds per demo-preset step on these 2 cores by encoder configuration: the
# base and the two widths measured side by side one day (60 steps each, the
# machine otherwise idle), every later variant scaled from pairs timed beside the base
BASE_SECONDS_PER_STEP = 0.628  # 16-128 at 160 x 120


def _scaled(*pairs: tuple[float, float]) -> float:
    """The base step scaled by the mean ratio of side-by-side (variant, 16-128) pairs
    timed on other days, so that a slower or faster day does not move the variant."""
    return BASE_SECONDS_PER_STEP * sum(a / b for a, b in pairs) / len(pairs)


SECONDS_PER_STEP = {"16-128": BASE_SECONDS_PER_STEP, "24-192": 1.065, "16-32-96-192": 0.824,
                    # 80 x 60 frames: 0.283 s beside 0.604 for 160 x 120 in a second pair the same day
                    "16-128 at 80x60": _scaled((0.283, 0.604)),
                    # 240 x 180 frames: two pairs against 160 x 120 (2026-12-17)
                    "16-128 at 240x180": _scaled((1.725, 0.741), (1.542, 0.891)),
                    # a deeper stride-8 stage (blocks per stage 1-1-2-1 and 1-1-3-1):
                    # two rounds against 1-1-1-1 on one later day
                    "16-128, 2 blocks at stride 8": _scaled((1.157, 1.068), (1.248, 1.071)),
                    "16-128, 3 blocks at stride 8": _scaled((1.276, 1.068), (1.355, 1.071)),
                    # the top-down path into the stride-8 map: two rounds, another day
                    "16-128, top-down path": _scaled((0.954, 0.911), (0.924, 0.968))}
SEED_SETS = ["vt_s777_train", "vt_s777_val", "vt_s777_test", "vt_s4242_train", "vt_s4242_val", "vt_s4242_test"]


def run13(s: str) -> Path:
    return X / "seed4242" / f"run13_{s.split('_')[-1]}.json" if s in ("vt_s4242_train", "vt_s4242_test") else X / "run18" / f"run13_{s}.json"


# run: (label, what it changed, steps, encoder, path of each seed set's JSON)
RUNS = [
    (13, "shipped", "baseline", 4000, "16-128", run13),
    (16, "8k steps", "steps", 8000, "16-128", lambda s: X / "run16" / f"run16_steps8000_{s}.json"),
    (18, "2x scenes", "scenes", 4000, "16-128", lambda s: X / "run18" / f"run18_scenes3000_{s}.json"),
    (19, "2x scenes, 8k steps", "steps and scenes", 8000, "16-128", lambda s: X / "run19" / f"run19_steps8000_scenes3000_{s}.json"),
    (20, "1.5x width", "width", 4000, "24-192", lambda s: X / "run20" / f"run20_channels24_{s}.json"),
    (21, "wider stages 3-4", "width", 4000, "16-32-96-192", lambda s: X / "run21" / f"run21_channels96_{s}.json"),
    (22, "80 x 60 frames", "pixels", 4000, "16-128 at 80x60", lambda s: X / "run22" / f"run22_80x60_{s}.json"),
    (23, "240 x 180 frames", "pixels", 4000, "16-128 at 240x180", lambda s: X / "run23" / f"run23_240x180_{s}.json"),
    (24, "2 blocks at stride 8", "depth", 4000, "16-128, 2 blocks at stride 8", lambda s: X / "run24" / f"run24_blocks3_{s}.json"),
    (25, "3 blocks at stride 8", "depth", 4000, "16-128, 3 blocks at stride 8", lambda s: X / "run25" / f"run25_blocks4_{s}.json"),
    (26, "top-down path", "context", 4000, "16-128, top-down path", lambda s: X / "run26" / f"run26_topdown_{s}.json"),
    (27, "3 blocks, 3.3k steps", "depth", 3300, "16-128, 3 blocks at stride 8", lambda s: X / "run27" / f"run27_blocks4_3300_{s}.json"),
    (28, "run 13, seed 1", "seed", 4000, "16-128", lambda s: X / "run28" / f"run28_seed1_{s}.json"),
    (29, "3 blocks, seed 1", "depth", 4000, "16-128, 3 blocks at stride 8", lambda s: X / "run29" / f"run29_blocks4_seed1_{s}.json"),
]
# one configuration trained with seeds 0 and 1: a band across each panel, in the colour given
SEED_PAIRS = {(13, 28): "grey", (25, 29): "tab:orange"}
# label offsets (points) where runs share an x position: runs 13, 18, 26, 27 and 28, 16 and 19, 25 and 29
LABEL_AT = {13: (5, -11, "left"), 16: (5, -11, "left"), 20: (-5, 3, "right"), 26: (-5, -3, "right"), 28: (-5, -12, "right"), 29: (5, -12, "left")}
COLOURS = {"baseline": "black", "steps": "tab:blue", "scenes": "tab:green", "steps and scenes": "tab:cyan", "width": "tab:red", "pixels": "tab:purple",
           "depth": "tab:orange", "context": "tab:olive", "seed": "tab:grey"}


def _pool_module():
    spec = importlib.util.spec_from_file_location("pool_evals", REPO / "scripts" / "pool_evals.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def points() -> list[dict]:
    pool = _pool_module()
    out = []
    for run, label, changed, steps, encoder, path in RUNS:
        files = [path(s) for s in SEED_SETS]
        if not all(f.exists() for f in files):
            print(f"run {run}: skipped, missing {', '.join(f.name for f in files if not f.exists())}")
            continue
        pooled = pool.pool([pool.load(f) for f in files])
        out.append({"run": run, "label": label, "changed": changed, "minutes": steps * SECONDS_PER_STEP[encoder] / 60, **pooled})
    return out


def plot(rows: list[dict], out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    fig, axes = plt.subplots(1, 3, figsize=(13, 4.6), sharex=True)
    by_run = {r["run"]: r for r in rows}
    pairs = {p: c for p, c in SEED_PAIRS.items() if all(run in by_run for run in p)}
    for ax, key, name in zip(axes, ("t_iou", "w_f1", "s_ccc"), ("T-IoU", "W-F1", "S-CCC")):
        for pair, colour in pairs.items():
            values = [by_run[run][key] for run in pair]
            ax.axhspan(min(values), max(values), color=colour, alpha=0.18, zorder=1, linewidth=0)
        for r in rows:
            ax.scatter(r["minutes"], r[key], s=46, color=COLOURS[r["changed"]], zorder=3)
            dx, dy, ha = LABEL_AT.get(r["run"], (5, 3, "left"))
            ax.annotate(str(r["run"]), (r["minutes"], r[key]), textcoords="offset points", xytext=(dx, dy), ha=ha, fontsize=9)
        ax.set_title(name)
        ax.set_xlabel("training time alone on 2 cores (min, estimated)")
        ax.grid(alpha=0.3)
        ax.axvline(60, color="grey", linestyle=":", linewidth=1)
        lo, hi = min(r[key] for r in rows), max(r[key] for r in rows)
        ax.set_ylim(lo - 0.01, hi + 0.015)
    axes[0].set_ylabel("over 800 unseen episodes (seeds 777, 4242)")
    handles = [plt.Line2D([], [], marker="o", linestyle="", color=c, label=k) for k, c in COLOURS.items()]
    for (a, b), colour in pairs.items():
        handles.append(Patch(color=colour, alpha=0.18, label=f"between runs {a} and {b} (two seeds)"))
    fig.legend(handles=handles, loc="lower center", ncol=(len(handles) + 1) // 2, frameon=False, title="what the run changed from run 13",
               bbox_to_anchor=(0.5, 0.07))
    names = [f"{r['run']} {r['label']}" for r in rows]
    half = (len(names) + 1) // 2  # two lines, so that a longer log still fits the width
    fig.text(0.5, 0.01, "runs: " + "; ".join(names[:half]) + ";\n" + "; ".join(names[half:]), ha="center", fontsize=9)
    fig.suptitle("What training compute bought (the paper: T-IoU 0.88, W-F1 0.79, S-CCC 0.97; the dotted line: an hour)")
    fig.tight_layout(rect=(0, 0.22, 1, 1))
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    print(f"wrote {out}")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, default=REPO / "docs" / "images" / "experiments" / "compute_vs_quality.png")
    args = parser.parse_args()
    rows = points()
    for r in rows:
        print(f"run {r['run']:>2} ({r['label']}): {r['minutes']:.0f} min, T-IoU {r['t_iou']:.3f}, W-F1 {r['w_f1']:.3f}, S-CCC {r['s_ccc']:.3f}")
    plot(rows, args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
