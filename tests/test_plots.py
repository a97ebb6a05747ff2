"""mtnet.plots.plot_losses (Fig. S4) and the ablation plot's y-limits."""

from __future__ import annotations

import csv

import numpy as np
import pytest

pytest.importorskip("matplotlib")

from mtnet.losses import AUX_LOSSES, LOSS_NAMES
from mtnet.plots import (
    loss_figure,
    plot_losses,
    smooth_centred,
    smoothing_window,
    y_scale,
)

PANELS = (*LOSS_NAMES, *AUX_LOSSES, "total")


def write_losses(path, steps: int, seed: int = 0, off=("kl_momentum_prior", "kl_momentum_posterior", "peak", "proximity"), override=None):
    """A losses.csv in train's format (step, lr, seconds, total, the eleven
    losses, the auxiliary ones; "" for a loss off in the run) with demo-like
    curves: decays over decades, heavy-tailed spikes, plateaus."""
    rng = np.random.default_rng(seed)
    t = np.arange(1, steps + 1) / max(steps, 1)
    spikes = lambda mean: mean * rng.lognormal(0.0, 0.8, steps)
    curves = {
        "wmse_visual": spikes(2.0),
        "wmae_visual": spikes(0.25),
        "wmse_tactile": spikes(1.8) * (1 - 0.3 * t),
        "wmae_tactile": spikes(0.25) * (1 - 0.2 * t),
        "bce_contact": (0.05 + 0.65 * np.exp(-t * 40) + 0.15 * (t < 0.3)) * rng.lognormal(0, 0.25, steps),
        "kl_visual": (0.1 + 12 * np.exp(-t * 150) + 0.5 * (t > 0.35)) * rng.lognormal(0, 0.6, steps),
        "kl_tactile": (64 * np.exp(-t * 60) + 10 + 20 * t) * rng.lognormal(0, 0.2, steps),
        "kl_momentum_prior": np.full(steps, 1.0),
        "kl_momentum_posterior": np.full(steps, 1.0),
        "infonce": np.where(t < 0.12, 3.88, 2.8 + 1.0 * np.exp(-(t - 0.12) * 12)) + 0.15 * rng.standard_normal(steps) * (t >= 0.12),
        "relational": spikes(0.3),
        "touch_map": (0.18 + 1.7 * np.exp(-t * 8)) * rng.lognormal(0, 0.2, steps),
        "peak": np.full(steps, 1.0),
        "proximity": np.full(steps, 1.0),
    }
    curves.update(override or {})
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["step", "lr", "seconds", "total", *LOSS_NAMES, *AUX_LOSSES])
        for i in range(steps):
            row = {n: ("" if n in off else float(curves[n][i])) for n in (*LOSS_NAMES, *AUX_LOSSES)}
            total = sum(v for v in row.values() if v != "")
            w.writerow([i + 1, 1e-3, round(0.1 * i, 2), total, *row.values()])
    return path


def _axes(fig):
    return dict(zip(PANELS, fig.axes))


@pytest.mark.parametrize("steps", [5, 300])
def test_png_written(tmp_path, steps):
    png = plot_losses(write_losses(tmp_path / "losses.csv", steps), tmp_path / "loss_curves.png", title="t")
    assert png == tmp_path / "loss_curves.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert png.stat().st_size > 10_000


def test_panels_titled_labelled_and_one_legend(tmp_path):
    import matplotlib.pyplot as plt

    fig = loss_figure(write_losses(tmp_path / "losses.csv", 300))
    try:
        axes = _axes(fig)
        for i, name in enumerate(LOSS_NAMES):
            assert axes[name].get_title() == f"{i + 1}. {name}"
        assert all(ax.get_ylabel() for ax in axes.values())
        assert len(fig.legends) == 1
        labels = [t.get_text() for t in fig.legends[0].get_texts()]
        assert any("per step" in s for s in labels) and any("smoothed" in s and "7 steps" in s for s in labels)
    finally:
        plt.close(fig)


def test_log_axis_for_decades_linear_for_negative(tmp_path):
    import matplotlib.pyplot as plt

    n = 300
    decaying = np.geomspace(12.0, 0.05, n)
    negative = np.linspace(1.0, -0.5, n)
    fig = loss_figure(write_losses(tmp_path / "losses.csv", n, override={"kl_visual": decaying, "relational": negative, "infonce": np.linspace(3.9, 2.8, n)}))
    try:
        axes = _axes(fig)
        assert axes["kl_visual"].get_yscale() == "log"
        assert "log" in axes["kl_visual"].get_ylabel()
        assert axes["relational"].get_yscale() == "linear"
        assert axes["relational"].get_ylim()[0] < -0.5  # the negative part is in view
        assert axes["infonce"].get_yscale() == "linear"  # under 1.5 decades
    finally:
        plt.close(fig)
    assert y_scale([0.0, 1e-3, 10.0]) == "linear"  # a zero: no log axis
    assert y_scale([1e-3, 10.0, np.nan]) == "log"


def test_spikes_do_not_set_the_range(tmp_path):
    import matplotlib.pyplot as plt

    n = 300
    flat = np.full(n, 2.0) + 0.1 * np.sin(np.arange(n))
    flat[[100, 200]] = 25.0  # two rare spikes (values span < 1.5 decades: linear)
    fig = loss_figure(write_losses(tmp_path / "losses.csv", n, override={"wmse_visual": flat}))
    try:
        ax = _axes(fig)["wmse_visual"]
        assert ax.get_yscale() == "linear"
        top = ax.get_ylim()[1]
        assert top < 10.0  # the spikes are out of view; the smoothed bumps (about 5) stay in it
        assert np.nanmax(ax.lines[1].get_ydata()) < top
        assert any("above view" in t.get_text() for t in ax.texts)
    finally:
        plt.close(fig)


@pytest.mark.parametrize("n", [1, 5, 30, 300, 4000])
def test_smoothing_keeps_the_length_and_is_centred(n):
    w = smoothing_window(n)
    assert w >= 1 and w % 2 == 1
    x = np.linspace(0.0, 1.0, n)
    s = smooth_centred(x, w)
    assert s.shape == x.shape and np.isfinite(s).all()
    # a centred mean of a straight line does not lag it (away from the ends)
    inner = slice(w // 2, n - w // 2)
    np.testing.assert_allclose(s[inner], x[inner], atol=1e-12)


def test_smoothing_window_adapts_and_skips_nan():
    assert smoothing_window(5) == 1
    assert smoothing_window(30) == 3
    assert smoothing_window(4000) == 81
    s = smooth_centred([1.0, np.nan, 3.0], 3)
    np.testing.assert_allclose(s, [1.0, 2.0, 3.0])


def test_ablation_ylim_includes_negative():
    from mtnet.ablate import VARIANTS
    from mtnet.plots import _ablation_ylim

    metrics = ("s_cossim", "t_iou", "w_f1", "s_ccc")
    cell = lambda v: {"mean": v, "sd": 0.02, "values": [v - 0.02, v + 0.02]}
    summary = {"none": {"runs": 2, **{m: cell(0.5) for m in metrics}}}
    assert _ablation_ylim(summary, ["none"], metrics) == (0.0, 1.0)
    summary["none"]["s_ccc"] = cell(-0.3)
    low, high = _ablation_ylim(summary, ["none"], metrics)
    assert low < -0.32 and high == 1.0
    assert "none" in VARIANTS


def test_ablation_png_with_negative_ccc(tmp_path):
    from mtnet.plots import plot_ablation

    metrics = ("nrmse", "s_cossim", "t_iou", "w_f1", "s_ccc")
    cell = lambda v: {"mean": v, "sd": 0.01, "values": [v]}
    summary = {"none": {"runs": 1, **{m: cell(0.4) for m in metrics}}}
    summary["none"]["s_ccc"] = cell(-0.2)
    png = plot_ablation(summary, tmp_path / "ablation.png")
    assert png.stat().st_size > 10_000
