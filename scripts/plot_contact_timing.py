"""When a model's contact begins and ends around the true touches, and how far the object is then.

`mtnet eval` reports the contact timing as lags (`contact_timing`: a median
onset and offset, predicted minus true). This draws what lies behind them,
for the episodes of one split: every true touch (a run of contact frames of
one sensor) lined up on its first frame and, separately, on its last, and at
each frame from there the share of those touches' sensor-frames that

- the model calls touched (its contact states, as `mtnet eval` takes them from
  the predicted forces),
- the touch evidence of that frame alone calls touched (the touch maps'
  maximum logit above 1: the single frame, before the window's fusion),
- are touched in truth,
- have the object on the pad (a gap of 0: what a perfect eye for geometry
  would call a touch; `scripts/geometric_oracle.py` scores it),

with the median gap between that sensor and the nearest object
(:mod:`mtnet.data.proximity`, in mm) on a second axis. So the figure says how
many frames early or late the contact is called and at what gap.

    python scripts/plot_contact_timing.py --data data/vt2k --split val --episodes 200 \\
        --out docs/images/errors/contact_timing.png --json docs/experiments/run37/contact_timing_val200.json
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

EVIDENCE_LOGIT = 1.0  # the touch evidence's threshold: the best single-frame contact states (mtnet diagnose)


def touch_aligned(episodes, window: int) -> dict:
    """``episodes``: (pred, evidence, true, clearance_mm) per episode, each (T, S).
    Returns, for ``onset`` and ``offset``, per frame offset d in -window..window,
    the share of touches called touched by each signal and the median gap."""
    names = ("pred", "evidence", "true", "gap")
    rows = {end: {name: [[] for _ in range(2 * window + 1)] for name in names} for end in ("onset", "offset")}
    touches = 0
    for pred, evidence, true, gap in episodes:
        t_len = true.shape[0]
        for s in range(true.shape[1]):
            edges = np.diff(np.r_[0, true[:, s].astype(np.int8), 0])
            for first, stop in zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)):
                touches += 1
                for end, anchor in (("onset", first), ("offset", stop - 1)):
                    for i, d in enumerate(range(-window, window + 1)):
                        t = anchor + d
                        if 0 <= t < t_len:
                            for name, signal in zip(names, (pred, evidence, true, gap)):
                                rows[end][name][i].append(float(signal[t, s]))
    out = {"touches": touches, "frames": list(range(-window, window + 1))}
    for end, signals in rows.items():
        out[end] = {
            "pred": [float(np.mean(v)) if v else None for v in signals["pred"]],
            "evidence": [float(np.mean(v)) if v else None for v in signals["evidence"]],
            "true": [float(np.mean(v)) if v else None for v in signals["true"]],
            "on_the_pad": [float(np.mean(np.asarray(v) <= 1e-6)) if v else None for v in signals["gap"]],
            "gap_mm_median": [float(np.median(v)) if v else None for v in signals["gap"]],
            "touches_at_frame": [len(v) for v in signals["true"]],
        }
    return out


def collect(checkpoint, data: Path, split: str, n_episodes: int | None) -> tuple[list, dict]:
    from tqdm import tqdm

    from mtnet.data import format as fmt
    from mtnet.data.proximity import episode_clearance
    from mtnet.hand.kinematics import Kinematics
    from mtnet.metrics import DEFAULT_THRESHOLD, sensor_contact
    from mtnet.predict import Predictor, preprocess

    manifest, hand = fmt.read_manifest(data), fmt.load_hand(data)
    kin = Kinematics(hand)
    chosen = [e for e in manifest["episodes"] if e["split"] == split][:n_episodes]
    if not chosen:
        raise SystemExit(f"error: {data}: no episodes in split {split!r}")
    predictor = Predictor(checkpoint, hand=hand)
    k = predictor.k
    episodes = []
    for e in tqdm(chosen, desc=f"timing {split}", unit="ep"):
        ep = fmt.read_episode(data / e["file"], fmt.hand_sizes(hand))
        if ep.n_frames < k:
            continue
        if "object_pose" in ep.meta.get("missing", ()):
            raise SystemExit(f"error: {data / e['file']}: no object poses (an imported recording), so no gap to draw; use a synthetic dataset")
        with torch.no_grad():
            feats = predictor.features(preprocess(ep.frames, predictor.height, predictor.width))
            pred = predictor.from_features(feats)
            evidence = predictor.model.touch_evidence(feats[k - 1 :]).numpy()
        n = hand.n_sensors
        episodes.append((
            sensor_contact(np.asarray(pred.forces), hand.taxel_sensor, DEFAULT_THRESHOLD, n),
            evidence > EVIDENCE_LOGIT,
            sensor_contact(ep.forces[k - 1 :], hand.taxel_sensor, DEFAULT_THRESHOLD, n),
            episode_clearance(kin, ep.joints, ep.hand_pose, ep.object_pose, ep.meta["objects"])[k - 1 :] * 1000.0,
        ))
    return episodes, {"data": str(data), "split": split, "episodes": len(episodes), "checkpoint": str(checkpoint) if checkpoint else "shipped demo model"}


def draw(result: dict, out: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    frames = result["frames"]
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), sharey=True)
    for ax, end, label in ((axes[0], "onset", "frames from the touch's first frame"), (axes[1], "offset", "frames from the touch's last frame")):
        r = result[end]
        ax.step(frames, r["true"], where="mid", color="black", lw=1.5, label="touched in truth")
        ax.plot(frames, r["pred"], "o-", color="tab:blue", ms=3, label="the model calls touched")
        ax.plot(frames, r["evidence"], "s--", color="tab:orange", ms=3, label=f"that frame's touch evidence > {EVIDENCE_LOGIT:g}")
        ax.step(frames, r["on_the_pad"], where="mid", color="tab:purple", lw=1, ls=":", label="object on the pad (gap 0)")
        ax.axvspan(-3.5 if end == "onset" else -0.5, -0.5 if end == "onset" else 3.5, color="0.9", zorder=0)
        ax.set_xlabel(label)
        ax.set_ylim(-0.02, 1.02)
        ax.grid(alpha=0.3)
        gap = ax.twinx()
        gap.plot(frames, [np.nan if g is None else g for g in r["gap_mm_median"]], color="tab:green", lw=1, alpha=0.8)
        gap.set_ylim(0, 30)
        gap.set_ylabel("median gap to the nearest object (mm)", color="tab:green")
        gap.tick_params(axis="y", colors="tab:green")
    axes[0].set_ylabel("share of touches")
    axes[0].legend(loc="center left", fontsize=8)
    fig.suptitle(f"{title}: {result['touches']} touches of {result['episodes']} {result['split']} episodes "
                 "(grey: the 3 frames W-F1 forgives before an onset, and after a touch ends)", fontsize=9)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", required=True, type=Path)
    ap.add_argument("--checkpoint", default=None, help="a run directory (default: the shipped demo model)")
    ap.add_argument("--split", default="val")
    ap.add_argument("--episodes", type=int, default=200, help="the first N episodes of the split")
    ap.add_argument("--window", type=int, default=10, help="frames drawn each side of a touch's first and last frame")
    ap.add_argument("--title", default=None)
    ap.add_argument("--out", required=True, type=Path, help="the PNG to write")
    ap.add_argument("--json", type=Path, default=None, help="also write the curves as JSON")
    args = ap.parse_args(sys.argv[1:] if argv is None else argv)
    if args.window < 1 or args.episodes < 1:
        ap.error("--window and --episodes must be at least 1")
    torch.set_num_threads(2)
    from mtnet.data.format import DatasetFormatError

    try:
        episodes, meta = collect(args.checkpoint, args.data, args.split, args.episodes)
    except DatasetFormatError as e:
        raise SystemExit(f"error: {e}") from None
    result = {**meta, **touch_aligned(episodes, args.window)}
    if not result["touches"]:
        raise SystemExit(f"error: no true touch in the {meta['episodes']} episodes of {args.split!r}: nothing to line up")
    draw(result, args.out, args.title or meta["checkpoint"])
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=1))
    on, off = result["onset"], result["offset"]
    i0, late = result["frames"].index(0), min(4, args.window)
    print(f"{result['touches']} touches: called touched at frame -1 / 0 of the onset {on['pred'][i0 - 1]:.2f} / {on['pred'][i0]:.2f}, "
          f"at frame 0 / +1 / +{late} of the offset {off['pred'][i0]:.2f} / {off['pred'][i0 + 1]:.2f} / {off['pred'][i0 + late]:.2f}; wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
