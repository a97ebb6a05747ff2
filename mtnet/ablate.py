"""The ablation of Table S1: five variants over N seeds, mean ± SD.

Each (variant, seed) trains into ``OUT/<variant>/seed_<s>`` and is evaluated
on the test split (``eval_test.json`` beside the checkpoint); a finished one
is kept when the command runs again, so an interrupted ablation resumes.
Runs are independent, so several processes may each train some of them
(``--variant V --seed S``); ``report`` then tabulates every finished run.
``OUT/ablation.json`` (mean, SD and every seed's value, also for the seen-
and unseen-object episodes), ``OUT/ablation.md`` (the tables beside the
paper's) and ``OUT/ablation.png`` (the same as bars) summarise them.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from mtnet.evaluate import LABELS, METRICS

VARIANTS = {
    "unaligned": "Unaligned MTNet",
    "no_distribution": "MTNet w/o distribution alignment",
    "no_representational": "MTNet w/o representational alignment",
    "no_relational": "MTNet w/o relational alignment",
    "none": "Aligned MTNet",
}
# Table S1 of the paper (its real VT dataset, five runs): mean, SD
PAPER_TABLE = {
    "unaligned": {"nrmse": (0.0576, 0.0023), "s_cossim": (0.1682, 0.0059), "t_iou": (0.0090, 0.0067), "w_f1": (0.0816, 0.0003), "s_ccc": (0.1397, 0.0001)},
    "no_distribution": {"nrmse": (0.0640, 0.0), "s_cossim": (0.2217, 0.0020), "t_iou": (0.0404, 0.0006), "w_f1": (0.0818, 0.0), "s_ccc": (0.1397, 0.0)},
    "no_representational": {"nrmse": (0.0101, 0.0), "s_cossim": (0.5921, 0.0010), "t_iou": (0.8669, 0.0007), "w_f1": (0.7364, 0.0021), "s_ccc": (0.9524, 0.0009)},
    "no_relational": {"nrmse": (0.0098, 0.0), "s_cossim": (0.6078, 0.0015), "t_iou": (0.8710, 0.0005), "w_f1": (0.7573, 0.0017), "s_ccc": (0.9553, 0.0004)},
    "none": {"nrmse": (0.0102, 0.0), "s_cossim": (0.6097, 0.0010), "t_iou": (0.8814, 0.0005), "w_f1": (0.7920, 0.0019), "s_ccc": (0.9664, 0.0007)},
}


def run_ablation(data, out, base, seeds=(0, 1, 2), variants=None, progress: bool = True) -> dict:
    """Train ``base`` (a TrainConfig) as every variant and seed, evaluate, tabulate."""
    import copy

    from mtnet.evaluate import evaluate, write_outputs
    from mtnet.train import train

    out = Path(out)
    results: dict[str, dict[int, dict]] = {}
    for variant in variants or VARIANTS:
        if variant not in VARIANTS:
            raise ValueError(f"unknown variant {variant!r}; choose from {', '.join(VARIANTS)}")
        for seed in seeds:
            run = out / variant / f"seed_{seed}"
            done = run / "eval_test.json"
            if not done.exists():
                cfg = copy.deepcopy(base)
                cfg.seed = seed
                cfg.loss.ablate = variant
                train(data, run, cfg, resume=True, progress=progress)
                write_outputs(evaluate(run, data, split="test", progress=progress), done, None)
            results.setdefault(variant, {})[seed] = json.loads(done.read_text())
    return write_summary(out, results)


def finished_runs(out) -> dict[str, dict[int, dict]]:
    """Every evaluated run under ``out``: variant -> seed -> its test metrics."""
    out = Path(out)
    results: dict[str, dict[int, dict]] = {}
    for variant in VARIANTS:
        for done in (out / variant).glob("seed_*/eval_test.json"):
            seed = done.parent.name.removeprefix("seed_")
            if seed.isdigit():
                results.setdefault(variant, {})[int(seed)] = json.loads(done.read_text())
    if not results:
        raise FileNotFoundError(f"{out}: no finished ablation run (OUT/<variant>/seed_<s>/eval_test.json); train some with `mtnet ablate` first")
    return {v: dict(sorted(runs.items())) for v, runs in results.items()}


def write_summary(out, results: dict[str, dict[int, dict]]) -> dict:
    """``ablation.json``, ``ablation.md`` and ``ablation.png`` in ``out`` from variant -> seed -> metrics."""
    from mtnet.io import atomic_write_text
    from mtnet.plots import plot_ablation

    out = Path(out)
    summary = summarise({v: list(runs.values()) for v, runs in results.items()})
    for variant, runs in results.items():
        summary[variant]["seeds"] = list(runs)
    atomic_write_text(out / "ablation.json", json.dumps(summary, indent=1))
    atomic_write_text(out / "ablation.md", ablation_table(summary))
    plot_ablation(summary, out / "ablation.png")
    return summary


GROUPS = {"unseen_objects": "unseen objects", "seen_objects": "seen objects"}  # sub-tables besides the whole split


def _mean_sd(runs: list[dict], metric: str) -> dict:
    values = np.array([r[metric] for r in runs if r.get(metric) is not None], dtype=float)
    return {
        "mean": float(values.mean()) if len(values) else None,
        "sd": float(values.std(ddof=1)) if len(values) > 1 else None,
        "values": [float(v) for v in values],  # one per seed, so a reader can see the spread
    }


def summarise(results: dict[str, list[dict]]) -> dict:
    """Mean, sample SD and the per-seed values of every metric, for the whole
    split and for its seen- and unseen-object episodes."""
    summary = {}
    for variant, runs in results.items():
        row = {"runs": len(runs), **{m: _mean_sd(runs, m) for m in METRICS}}
        for group in GROUPS:
            parts = [r[group] for r in runs if r.get(group)]
            row[group] = {"episodes": parts[0].get("episodes") if parts else 0, **{m: _mean_sd(parts, m) for m in METRICS}}
        summary[variant] = row
    return summary


def ablation_table(summary: dict) -> str:
    def cell(v):
        if v["mean"] is None:
            return "n/a"
        return f"{v['mean']:.4f} ± {v['sd']:.4f}" if v["sd"] is not None else f"{v['mean']:.4f}"

    order = ("nrmse", "s_cossim", "t_iou", "w_f1", "s_ccc")  # the paper's column order
    lines = [
        "| variant | runs | " + " | ".join(LABELS[m] for m in order) + " |",
        "|---|---|" + "---|" * len(order),
    ]
    for variant, name in VARIANTS.items():
        if variant in summary:
            row = summary[variant]
            seeds = row.get("seeds")
            runs = f"{row['runs']} (seed{'s' if len(seeds) > 1 else ''} {', '.join(map(str, seeds))})" if seeds else row["runs"]
            lines.append(f"| {name} (ours) | {runs} | " + " | ".join(cell(row[m]) for m in order) + " |")
    for group, title in GROUPS.items():
        rows = {v: summary[v][group] for v in VARIANTS if v in summary and group in summary[v]}
        if not any(r["episodes"] for r in rows.values()):
            continue
        lines += ["", f"The same runs on the test split's {title} only:", ""]
        lines.append("| variant | episodes | " + " | ".join(LABELS[m] for m in order) + " |")
        lines.append("|---|---|" + "---|" * len(order))
        for variant, row in rows.items():
            lines.append(f"| {VARIANTS[variant]} (ours) | {row['episodes']} | " + " | ".join(cell(row[m]) for m in order) + " |")
    lines.append("")
    lines.append("The paper's Table S1 (its real data, five runs), for reference:")
    lines.append("")
    lines.append("| variant | " + " | ".join(LABELS[m] for m in order) + " |")
    lines.append("|---|" + "---|" * len(order))
    for variant, name in VARIANTS.items():
        p = PAPER_TABLE[variant]
        lines.append(f"| {name} | " + " | ".join(f"{p[m][0]:.4f} ± {p[m][1]:.4f}" for m in order) + " |")
    return "\n".join(lines) + "\n"
