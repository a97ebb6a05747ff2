"""Figures a person would rather look at than read (matplotlib, Agg)."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def plot_losses(csv_path: str | Path, png_path: str | Path, title: str = "MTNet training losses", smooth: int = 25) -> Path:
    """The paper's Fig. S4: one panel per loss, raw (faint) and smoothed;
    then the auxiliary losses (not the paper's) and the weighted total."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from mtnet.losses import AUX_LOSSES, GROUPS, LOSS_NAMES

    import csv

    with open(csv_path) as fh:
        rows = list(csv.DictReader(fh))
    steps = np.array([int(r["step"]) for r in rows])
    group_of = {n: g for g, names in GROUPS.items() for n in names}
    colours = {"reconstruction": "tab:blue", "distribution": "tab:purple", "representational": "tab:green", "relational": "tab:orange"}
    panels = (*LOSS_NAMES, *AUX_LOSSES, "total")
    cols = 5
    fig, axes = plt.subplots(-(-len(panels) // cols), cols, figsize=(19, 9.5))
    for ax in axes.flat[len(panels) :]:
        ax.set_visible(False)
    for ax, name in zip(axes.flat, panels):
        values = np.array([float(r[name]) if r.get(name) not in (None, "") else np.nan for r in rows])
        if name in LOSS_NAMES:
            ax.set_title(f"{LOSS_NAMES.index(name) + 1}. {name}", fontsize=10)
        else:
            ax.set_title("weighted total" if name == "total" else f"auxiliary: {name}", fontsize=10)
        if np.isfinite(values).any():
            colour = colours.get(group_of.get(name, ""), "black")
            ax.plot(steps, values, color=colour, alpha=0.25, lw=0.8)
            if len(values) >= smooth:
                kernel = np.ones(smooth) / smooth
                ax.plot(steps[smooth - 1 :], np.convolve(values, kernel, mode="valid"), color=colour, lw=1.6)
        else:
            ax.text(0.5, 0.5, "off in this run", ha="center", va="center", transform=ax.transAxes, color="grey")
        ax.set_xlabel("step", fontsize=8)
        ax.tick_params(labelsize=8)
        ax.grid(alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(png_path, dpi=110)
    plt.close(fig)
    return Path(png_path)


def plot_ablation(summary: dict, png_path: str | Path) -> Path:
    """Table S1 as bars: mean over seeds with the SD as an error bar, every
    seed as a dot, and the paper's value as a black tick on each bar."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from mtnet.ablate import PAPER_TABLE, VARIANTS
    from mtnet.evaluate import LABELS

    variants = [v for v in VARIANTS if v in summary]
    panels = (("s_cossim", "t_iou", "w_f1", "s_ccc"), ("nrmse",))
    fig, axes = plt.subplots(1, 2, figsize=(12, 5.4), gridspec_kw={"width_ratios": [4, 1.3]})
    width = 0.8 / max(1, len(variants))
    colours = plt.get_cmap("tab10").colors
    for ax, metrics in zip(axes, panels):
        for i, variant in enumerate(variants):
            xs = np.arange(len(metrics)) + (i - (len(variants) - 1) / 2) * width
            means = [summary[variant][m]["mean"] or 0.0 for m in metrics]
            sds = [summary[variant][m]["sd"] or 0.0 for m in metrics]
            ax.bar(xs, means, width * 0.92, yerr=sds, capsize=3, color=colours[i], label=f"{VARIANTS[variant]} (n={summary[variant]['runs']})")
            for x, m in zip(xs, metrics):
                seeds = summary[variant][m].get("values", [])
                ax.plot([x] * len(seeds), seeds, "o", ms=3, color="black", alpha=0.6)
                ax.plot([x - width * 0.45, x + width * 0.45], [PAPER_TABLE[variant][m][0]] * 2, color="black", lw=2)
        ax.set_xticks(np.arange(len(metrics)), [LABELS[m] for m in metrics])
        ax.grid(axis="y", alpha=0.3)
    axes[0].set_ylim(0, 1)
    axes[0].set_ylabel("metric (higher is better)")
    axes[0].plot([], [], color="black", lw=2, label="the paper's value (Table S1)")
    axes[0].legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.62, -0.08), ncol=3)  # below: the bars reach the top
    axes[1].set_ylabel("lower is better")
    fig.suptitle("Ablation on the test split: bars ours (mean, SD over seeds, dots = seeds); black ticks = the paper's Table S1 (its real data)", fontsize=10)
    fig.tight_layout()
    fig.savefig(png_path, dpi=110)
    plt.close(fig)
    return Path(png_path)
