"""Where a trained MTNet loses the touch: the five metrics of each decode path.

The shared decoder is reached from four latents. Inference decodes the mean
of the visual prior ``p_v`` (what ``mtnet eval`` scores); training also
decodes the visual posterior ``q_v`` (it sees the true forces) and the
tactile posterior ``q_t`` (the forces alone, no image), the latter from a
sample. Scoring each on the same episodes tells the parts apart: a good
tactile path and a poor prior mean the decoder can express the touch and
the visual pathway does not find it; a sample far worse than the mean says
the posterior's noise, not the decoder, limits the training signal.

The per-frame touch maps are scored too: each window's last frame's
per-sensor touch evidence (the maps' maximum logit), as a detector of the
sensor's true contact (AUROC) and as contact states at a few logit
thresholds (T-IoU, W-F1). Evidence no better than the prior's decode says
the per-frame encoder, not the fusion or the prior, caps the contact states.

The harder half of that detection is told apart too: touched sensor-frames
against those *near* a touch (an object within 30 mm of the pad but not
touching it; :mod:`mtnet.data.proximity`), where most false alarms are. A
model with a proximity head has its closeness scored the same way, and
against the true closeness (mean absolute error, correlation).

Also reported: the posterior's standard deviation against the spread of its
means over frames (noise against signal, per latent dimension), and how far
the prior's mean lies from the tactile posterior's, in units of that spread.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from mtnet.checkpoint import checkpoint_identity
from mtnet.data import format as fmt
from mtnet.evaluate import LABELS, METRICS, json_safe
from mtnet.evaluate import lag as lag_text

EVIDENCE_LOGITS = (-1.0, 0.0, 1.0, 2.0)  # touch evidence counted as contact above these logits (0: p = 0.5)
PATHS = {
    "prior_mean": "inference: mean of p_v (frames only)",
    "visual_posterior_mean": "mean of q_v (frames and true forces)",
    "tactile_mean": "mean of q_t (true forces only)",
    "tactile_sample": "a sample of q_t (as in training)",
}


@torch.no_grad()
def diagnose_paths(checkpoint, data: str | Path, split: str = "val", episodes: int | None = 100, seed: int = 0, progress: bool = True) -> dict:
    from tqdm import tqdm

    from mtnet.data.proximity import episode_closeness
    from mtnet.hand.kinematics import Kinematics
    from mtnet.metrics import (
        DEFAULT_THRESHOLD,
        MetricAccumulator,
        auroc,
        contact_timing,
        sensor_contact,
        timing_summary,
    )
    from mtnet.predict import Predictor, preprocess

    data = Path(data)
    manifest = fmt.read_manifest(data)
    hand = fmt.load_hand(data)
    predictor = Predictor(checkpoint, hand=hand)
    model, k = predictor.model.eval(), predictor.k
    chosen = [e for e in manifest["episodes"] if e["split"] == split][:episodes]
    if not chosen:
        raise fmt.empty_split(data, manifest, split)
    generator = torch.Generator().manual_seed(seed)
    acc = {p: MetricAccumulator(hand.taxel_sensor, threshold=DEFAULT_THRESHOLD) for p in PATHS}
    evidence_acc = {t: MetricAccumulator(hand.taxel_sensor, threshold=DEFAULT_THRESHOLD) for t in EVIDENCE_LOGITS}
    # (onset lags, offset lags) of each path's and each evidence threshold's contact states
    lags = {key: ([], []) for key in (*PATHS, *EVIDENCE_LOGITS)}

    def add_lags(key, pred_contact, true_contact):
        on, off = contact_timing(pred_contact, true_contact)
        lags[key][0].append(on)
        lags[key][1].append(off)

    evidence, touched, near, predicted_closeness, true_closeness = [], [], [], [], []
    proximity_head = model.proximity_head is not None
    kin = Kinematics(hand)
    means = {"prior": [], "tactile": []}
    tactile_sd = []
    skipped = []  # shorter than one window: nothing of them can be decoded
    for e in tqdm(chosen, desc=f"paths {split}", unit="ep", disable=not progress):
        ep = fmt.read_episode(data / e["file"], fmt.hand_sizes(hand))
        if ep.n_frames < k:
            skipped.append(e["id"])
            continue
        feats = predictor.features(preprocess(ep.frames, predictor.height, predictor.width))
        z_v = predictor.window_latents(feats)
        true = ep.forces[k - 1 :]
        ev = model.touch_evidence(feats[k - 1 :]).numpy()  # each window's last frame
        out = model.forward_features(z_v, torch.as_tensor(true, dtype=torch.float32))  # eval mode: posterior means
        q_t = out.posterior_tactile
        noise = torch.randn(q_t.mean.shape, generator=generator) * torch.exp(0.5 * q_t.logvar)
        sampled, _ = model.decode(q_t.mean + noise)
        true_contact = sensor_contact(true, hand.taxel_sensor, DEFAULT_THRESHOLD, ev.shape[1])
        for path, forces in (("prior_mean", out.forces_prior), ("visual_posterior_mean", out.forces_visual), ("tactile_mean", out.forces_tactile), ("tactile_sample", sampled)):
            acc[path].add_episode(forces.numpy(), true)
            add_lags(path, sensor_contact(forces.numpy(), hand.taxel_sensor, DEFAULT_THRESHOLD, ev.shape[1]), true_contact)
        for t in EVIDENCE_LOGITS:  # the prior's forces, the evidence's contact states
            evidence_acc[t].add_episode(out.forces_prior.numpy(), true, pred_contact=ev > t)
            add_lags(t, ev > t, true_contact)
        evidence.append(ev.ravel())
        hit = true_contact.ravel()
        touched.append(hit)
        c = episode_closeness(kin, ep)[k - 1 :].ravel()  # NaN for an imported recording: never near
        near.append(~hit & (c > 0))
        true_closeness.append(c)
        if proximity_head:
            predicted_closeness.append(model.proximity(feats[k - 1 :]).numpy().ravel())
        means["prior"].append(out.prior.mean)
        means["tactile"].append(q_t.mean)
        tactile_sd.append(torch.exp(0.5 * q_t.logvar))
    if not tactile_sd:
        raise ValueError(f"{data}: no episode of split {split!r} has the {k} frames of one window")
    touched_all, near_all, truth = np.concatenate(touched), np.concatenate(near), np.concatenate(true_closeness)
    hard = touched_all | near_all  # touched, or within reach of an object without touching

    def hard_auroc(score):
        return auroc(score[hard], touched_all[hard]) if hard.any() else None

    evidence_all = np.concatenate(evidence)
    proximity = None
    if proximity_head:
        logit = np.concatenate(predicted_closeness)
        known = np.isfinite(truth)
        pred = 1.0 / (1.0 + np.exp(-logit))
        proximity = {
            "auroc": auroc(logit, touched_all),
            "auroc_touch_vs_near": hard_auroc(logit),
            "mae": float(np.abs(pred - truth)[known].mean()) if known.any() else None,
            "pearson": float(np.corrcoef(pred[known], truth[known])[0, 1]) if known.sum() > 1 and truth[known].std() > 0 else None,
        }

    def timing(key):
        on, off = lags[key]
        return timing_summary(np.concatenate(on), np.concatenate(off), fps=float(manifest.get("fps", 30.0)))

    prior, tactile, sd = torch.cat(means["prior"]), torch.cat(means["tactile"]), torch.cat(tactile_sd)
    spread = tactile.std(0)  # per latent dimension, over frames
    used = spread > max(0.1 * float(spread.max()), 1e-8)  # dimensions the tactile code varies in
    return json_safe({
        "checkpoint": str(checkpoint) if checkpoint else "shipped demo model",
        "model": checkpoint_identity(predictor.checkpoint, predictor.info),
        "data": str(data),
        "split": split,
        "episodes": len(chosen) - len(skipped),  # those scored
        "window_frames": k,
        "skipped_short_episodes": skipped,
        "paths": {p: {**acc[p].result(), "timing": timing(p)} for p in PATHS},
        "touch_evidence": {
            "auroc": auroc(evidence_all, touched_all),
            "auroc_touch_vs_near": hard_auroc(evidence_all),
            # None where no episode records its objects' poses (imported recordings): near is unknown, not absent
            "near_sensor_frames": int(near_all.sum()) if np.isfinite(truth).any() else None,
            "thresholds": [{"logit": t, **{m: evidence_acc[t].result()[m] for m in ("t_iou", "w_f1")}, "timing": timing(t)} for t in EVIDENCE_LOGITS],
        },
        "proximity": proximity,
        "latent": {
            "dims": int(len(spread)),
            "dims_used_by_q_t": int(used.sum()),
            "q_t_sd_over_spread_median": float((sd.median(0).values[used] / spread[used]).median()),
            "prior_to_q_t_distance_over_spread_median": float(((prior - tactile).abs()[:, used] / spread[used]).median()),
        },
    })


def timing_line(result: dict) -> str:
    """One sentence: the median onset and offset lags of each decode path and
    evidence threshold (predicted minus true, frames)."""
    def lag(t):
        if not t or not t.get("onset"):
            return "no touch found"
        return f"{lag_text(t['onset']['median_frames'])} / {lag_text(t['offset']['median_frames'])} over {t['touches']} touches"

    parts = [f"{path.replace('_', ' ')} {lag(r.get('timing'))}" for path, r in result["paths"].items()]
    parts += [f"touch evidence > {r['logit']:g} {lag(r.get('timing'))}" for r in result["touch_evidence"]["thresholds"]]
    return ("Contact timing of the touches each finds, median onset / offset lag (predicted minus true, frames; "
            "negative is early): " + "; ".join(parts) + ".")


def paths_table(result: dict) -> str:
    def cell(v):
        return "n/a" if v is None else f"{v:.4f}"

    lines = [
        f"Split `{result['split']}` of `{result['data']}` ({result['episodes']} episodes scored"
        + (f", {len(result['skipped_short_episodes'])} shorter than one window skipped" if result.get("skipped_short_episodes") else "")
        + f"), checkpoint `{result['checkpoint']}`.",
        "",
        "| decoded from | " + " | ".join(LABELS[m] for m in METRICS) + " |",
        "|---|" + "---|" * len(METRICS),
    ]
    for path, name in PATHS.items():
        r = result["paths"][path]
        lines.append(f"| {name} | " + " | ".join(cell(r.get(m)) for m in METRICS) + " |")
    ev = result["touch_evidence"]
    lines += [
        "",
        f"Touch evidence of the last frame (the touch maps' maximum), as a contact detector: AUROC {cell(ev['auroc'])} "
        + (f"(touched against near, an object within 30 mm of the pad: {cell(ev.get('auroc_touch_vs_near'))} over "
           f"{ev['near_sensor_frames']} near sensor-frames); " if ev.get("near_sensor_frames") is not None else
           "(touched against near not measured: no episode records its objects' poses, as imported recordings do not); ")
        + "as contact states, " + ", ".join(f"logit > {r['logit']:g}: T-IoU {cell(r['t_iou'])}, W-F1 {cell(r['w_f1'])}" for r in ev["thresholds"]) + ".",
    ]
    lines += ["", timing_line(result)]
    prox = result.get("proximity")
    if prox:
        lines += [
            "",
            f"Closeness of the last frame (the proximity head): as a contact detector AUROC {cell(prox['auroc'])}, "
            f"touched against near {cell(prox['auroc_touch_vs_near'])}; against the true closeness, mean absolute error "
            f"{cell(prox['mae'])}, correlation {cell(prox['pearson'])}.",
        ]
    lat = result["latent"]
    ratio, distance = (lat[key] for key in ("q_t_sd_over_spread_median", "prior_to_q_t_distance_over_spread_median"))
    if ratio is None or distance is None:  # q_t's means did not vary (too few frames, or a collapsed posterior)
        lines += ["", f"Latent: q_t's means do not vary over these frames in any of its {lat['dims']} dimensions."]
    else:
        lines += [
            "",
            f"Latent: q_t varies in {lat['dims_used_by_q_t']} of {lat['dims']} dimensions; there its standard deviation is "
            f"{ratio:.2f}x the spread of its means over frames (median), and the prior's mean lies "
            f"{distance:.2f} spreads from q_t's (median).",
        ]
    return "\n".join(lines) + "\n"
