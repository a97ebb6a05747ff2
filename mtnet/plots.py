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
