"""Figures a person would rather look at than read (matplotlib, Agg)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

# the y label of each loss panel: what its number is (forces are in units of
# LossConfig.force_scale, the contact threshold)
LOSS_UNITS = {
    "wmse_visual": "MSE ((force/scale)²)",
    "wmae_visual": "MAE (force/scale)",
    "wmse_tactile": "MSE ((force/scale)²)",
    "wmae_tactile": "MAE (force/scale)",
    "bce_contact": "BCE (nats)",
    "kl_visual": "KL (nats)",
    "kl_tactile": "KL (nats)",
    "kl_momentum_prior": "KL (nats)",
    "kl_momentum_posterior": "KL (nats)",
    "infonce": "cross-entropy (nats)",
    "relational": "mean squared distance gap",
    "touch_map": "loss",
    "peak": "hinge (force/scale)",
    "proximity": "BCE (nats)",
    "total": "weighted sum",
}
LOG_DECADES = 1.5  # a curve whose values span more than this many decades gets a log y-axis
CLIP_PERCENTILE = 99.0  # the y-range stops at this percentile of the raw values, so rare spikes do not flatten the curve


def smoothing_window(n_steps: int) -> int:
    """The centred smoothing window for a run of ``n_steps`` logged steps:
    about 2 % of the run, at least 3 steps once there are 10, odd, >= 1."""
    w = max(1, round(0.02 * n_steps))
    if n_steps >= 10:
        w = max(w, 3)
    return w if w % 2 else w + 1


def smooth_centred(values, window: int) -> np.ndarray:
    """Centred moving mean over ``window`` steps, the same length as
    ``values``: near the ends the window shrinks to the steps there are, and
    missing (NaN) steps are skipped rather than spread."""
    v = np.asarray(values, dtype=float)
    if len(v) == 0:
        return v.copy()
    window = max(1, int(window))
    ok = np.isfinite(v)
    csum = np.concatenate([[0.0], np.cumsum(np.where(ok, v, 0.0))])
    ccount = np.concatenate([[0], np.cumsum(ok)])
    i = np.arange(len(v))
    lo = np.clip(i - window // 2, 0, len(v))
    hi = np.clip(i - window // 2 + window, 0, len(v))
    count = ccount[hi] - ccount[lo]
    with np.errstate(invalid="ignore", divide="ignore"):
        out = (csum[hi] - csum[lo]) / count
    out[count == 0] = np.nan
    return out


def y_scale(values) -> str:
    """The y-axis scale: "log" when every value is > 0 and they span more than LOG_DECADES
    decades; "linear" otherwise (always for a loss that reaches <= 0)."""
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    if len(v) == 0 or (v <= 0).any():
        return "linear"
    return "log" if np.log10(v.max() / v.min()) > LOG_DECADES else "linear"


def y_range(values, smoothed, scale: str) -> tuple[float, float, int]:
    """(bottom, top, how many raw values lie above top). Where rare spikes
    would flatten the curve (the largest value is far above the
    CLIP_PERCENTILE: over 1.5x its distance from the bottom on a linear axis,
    over 3x it on a log one) the view stops at that percentile (or the
    smoothed line's top, if higher); otherwise it shows every value."""
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    s = np.asarray(smoothed, dtype=float)
    s = s[np.isfinite(s)]
    low = min(float(v.min()), float(s.min()) if len(s) else np.inf)
    high = float(v.max())
    top = max(float(np.percentile(v, CLIP_PERCENTILE)), float(s.max()) if len(s) else -np.inf)
    far = high > top * 3 if scale == "log" else high - low > 1.5 * (top - low)
    if not far:
        top = high
    clipped = int((v > top).sum())
    if scale == "log":
        return low / 1.25, top * 1.25, clipped
    pad = 0.06 * (top - low) or 0.06 * abs(top) or 0.5
    return low - pad, top + pad, clipped


def _read_losses(csv_path: str | Path) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    import csv

    with open(csv_path) as fh:
        rows = list(csv.DictReader(fh))
    steps = np.array([int(r["step"]) for r in rows])
    names = set().union(*rows) - {"step"} if rows else set()
    columns = {n: np.array([float(r[n]) if r.get(n) not in (None, "") else np.nan for r in rows]) for n in names}
    return steps, columns


def loss_figure(csv_path: str | Path, title: str = "MTNet training losses", smooth: int | None = None):
    """The figure of ``plot_losses`` (returned open, for tests to inspect)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D
    from matplotlib.ticker import FuncFormatter, LogLocator, MaxNLocator, NullFormatter

    from mtnet.losses import AUX_LOSSES, GROUPS, LOSS_NAMES

    steps, columns = _read_losses(csv_path)
    window = smoothing_window(len(steps)) if smooth is None else max(1, int(smooth))
    group_of = {n: g for g, names in GROUPS.items() for n in names}
    colours = {"reconstruction": "tab:blue", "distribution": "tab:purple", "representational": "tab:green", "relational": "tab:orange"}
    panels = (*LOSS_NAMES, *AUX_LOSSES, "total")
    cols = 5
    fig, axes = plt.subplots(-(-len(panels) // cols), cols, figsize=(19, 10.5))
    for ax in axes.flat[len(panels) :]:
        ax.set_visible(False)
    for ax, name in zip(axes.flat, panels):
        values = columns.get(name, np.full(len(steps), np.nan))
        if name in LOSS_NAMES:
            ax.set_title(f"{LOSS_NAMES.index(name) + 1}. {name}", fontsize=10)
        else:
            ax.set_title("weighted total" if name == "total" else f"auxiliary: {name}", fontsize=10)
        unit = LOSS_UNITS.get(name, "loss")
        if np.isfinite(values).any():
            colour = colours.get(group_of.get(name, ""), "black")
            smoothed = smooth_centred(values, window)
            ax.plot(steps, values, color=colour, alpha=0.3, lw=0.8)
            ax.plot(steps, smoothed, color=colour, lw=1.6)
            scale = y_scale(values)
            ax.set_yscale(scale)
            if scale == "log":  # plain numbers at 1, 2, 5 x 10^k: a reader need not count decades
                ax.yaxis.set_major_locator(LogLocator(base=10, subs=(1.0, 2.0, 5.0)))
                ax.yaxis.set_major_formatter(FuncFormatter(lambda y, _: f"{y:g}"))
                ax.yaxis.set_minor_formatter(NullFormatter())
            bottom, top, clipped = y_range(values, smoothed, scale)
            ax.set_ylim(bottom, top)
            if clipped:
                peak = np.nanmax(values)
                ax.text(0.99, 0.98, f"{clipped} spike{'s' if clipped > 1 else ''} above view (max {peak:.3g})", ha="right", va="top",
                        transform=ax.transAxes, fontsize=7, color="dimgrey", bbox={"facecolor": "white", "edgecolor": "none", "alpha": 0.7, "pad": 1})
            ax.set_ylabel(unit + (", log scale" if scale == "log" else ""), fontsize=8)
        else:
            ax.text(0.5, 0.5, "off in this run", ha="center", va="center", transform=ax.transAxes, color="grey")
            ax.set_yticks([])
            ax.set_ylabel(unit, fontsize=8)
        if len(steps):
            ax.set_xlim(steps.min(), max(steps.max(), steps.min() + 1))
        ax.set_xlabel("step", fontsize=8)
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))  # a 20-step run has no step 2.5
        ax.tick_params(labelsize=8)
        ax.grid(alpha=0.3)
    handles = [
        Line2D([], [], color="grey", alpha=0.35, lw=0.8, label="faint: per step (raw)"),
        Line2D([], [], color="grey", lw=1.6, label=f"bold: smoothed (centred mean over {window} step{'s' if window > 1 else ''})"),
    ]
    fig.legend(handles=handles, loc="upper right", ncol=2, fontsize=9, frameon=False, bbox_to_anchor=(0.995, 0.995))
    fig.suptitle(title, x=0.35)
    fig.text(0.005, 0.005, f"where rare spikes would flatten a curve its y-range stops at the {CLIP_PERCENTILE:g}th percentile of its steps (the panel counts the spikes above); "
             f"log y-axis where a curve's values are all > 0 and span more than {LOG_DECADES:g} decades", fontsize=8, color="dimgrey")
    fig.tight_layout(rect=(0, 0.02, 1, 0.96))
    return fig


def plot_losses(csv_path: str | Path, png_path: str | Path, title: str = "MTNet training losses", smooth: int | None = None) -> Path:
    """The paper's Fig. S4: one panel per loss, raw (faint) and smoothed
    (bold, a centred mean over ``smooth`` steps: by default about 2 % of the
    run); then the auxiliary losses (not the paper's) and the weighted total.
    Each panel has its unit, a log y-axis where the curve spans decades, and a
    y-range that rare spikes do not flatten."""
    import matplotlib.pyplot as plt

    fig = loss_figure(csv_path, title, smooth)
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
    bottom, top = _ablation_ylim(summary, variants, panels[0])
    axes[0].set_ylim(bottom, top)
    if bottom < 0:  # a negative metric (an S-CCC can be): mark where zero is
        axes[0].axhline(0.0, color="black", lw=0.8)
    axes[0].set_ylabel("metric (higher is better)")
    axes[0].plot([], [], color="black", lw=2, label="the paper's value (Table S1)")
    axes[0].legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.62, -0.08), ncol=3)  # below: the bars reach the top
    axes[1].set_ylabel("lower is better")
    fig.suptitle("Ablation on the test split: bars ours (mean, SD over seeds, dots = seeds); black ticks = the paper's Table S1 (its real data)", fontsize=10)
    fig.tight_layout()
    fig.savefig(png_path, dpi=110)
    plt.close(fig)
    return Path(png_path)


def _ablation_ylim(summary: dict, variants, metrics) -> tuple[float, float]:
    """The higher-is-better panel's y-limits: 0 to 1, widened to show every
    bar, error bar, seed and paper tick (an S-CCC can be negative)."""
    from mtnet.ablate import PAPER_TABLE

    shown = [0.0, 1.0]
    for variant in variants:
        for m in metrics:
            mean, sd = summary[variant][m]["mean"] or 0.0, summary[variant][m]["sd"] or 0.0
            shown += [mean - sd, mean + sd, *summary[variant][m].get("values", [])]
            if m in PAPER_TABLE.get(variant, {}):
                shown.append(PAPER_TABLE[variant][m][0])
    low, high = min(shown), max(shown)
    pad = 0.03 * (high - low)
    return (low - pad if low < 0 else 0.0), (high + pad if high > 1 else 1.0)
