"""Evaluation: the five metrics on a split, overall, per sensor, seen vs unseen objects.

Every episode of the split is predicted frame by frame (each frame encoded
once, windows of K frames); frames 0 .. K-2 have no full window and are left
out of both prediction and truth. Predicted contact states, for T-IoU and
W-F1, come from the predicted forces with the same threshold as the truth
(a sensor's largest taxel force above 0.05 N), as DESIGN.md section 7
defines them; the contact head's own states are reported beside them
(``*_head`` keys) for reference.

Beside the metrics, three diagnostics of the contact states: where the wrong
sensor-frames are (``contact_errors``: a boundary off, the wrong sensor, a
touch where there is none and, for synthetic episodes that record their
events, what the scene held then), the error budget (``error_budget``:
T-IoU and W-F1 with one kind of error corrected and the rest as predicted,
so how much each kind costs) and the shape of the predicted maps where there
is contact (``map_shape``: their largest taxel and their sum against the
truth's; the contact state is the largest taxel against the threshold, so a
map with the right sum spread too thin sits near it).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from mtnet.data import format as fmt

METRICS = ("nrmse", "s_cossim", "s_ccc", "t_iou", "w_f1")
PAPER_ALIGNED = {"nrmse": 0.0102, "s_cossim": 0.6097, "s_ccc": 0.9664, "t_iou": 0.8814, "w_f1": 0.7920}
LABELS = {"nrmse": "NRMSE (lower better)", "s_cossim": "S-CosSim", "s_ccc": "S-CCC", "t_iou": "T-IoU", "w_f1": "W-F1"}


def evaluate(checkpoint, data: str | Path, split: str = "test", figures: str | Path | None = None, n_figures: int = 3, progress: bool = True) -> dict:
    from tqdm import tqdm

    from mtnet.metrics import (DEFAULT_THRESHOLD, ERROR_CLASSES, FALSE_ALARM_CAUSES, MetricAccumulator, contact_error_masks,
                               contact_errors, contact_map_shape, contact_timing, episode_scene, map_shape_summary,
                               sensor_contact, timing_summary)
    from mtnet.predict import Predictor

    data = Path(data)
    manifest = fmt.read_manifest(data)
    hand = fmt.load_hand(data)
    predictor = Predictor(checkpoint, hand=hand)
    k = predictor.k
    episodes = [e for e in manifest["episodes"] if e["split"] == split]
    if not episodes:
        raise ValueError(f"{data}: no episodes in split {split!r}")
    threshold = DEFAULT_THRESHOLD
    acc = {name: MetricAccumulator(hand.taxel_sensor, threshold=threshold) for name in ("all", "seen", "unseen", "head")}
    # the error budget: T-IoU and W-F1 with one kind of contact error corrected
    budget = {name: MetricAccumulator(hand.taxel_sensor, threshold=threshold) for name in (*ERROR_CLASSES, *FALSE_ALARM_CAUSES)}
    scored = with_scene = 0
    errors: dict[str, int] = {}
    shapes = []
    onset_lags, offset_lags = [], []
    shown = []
    for e in tqdm(episodes, desc=f"eval {split}", unit="ep", disable=not progress):
        ep = fmt.read_episode(data / e["file"], fmt.hand_sizes(hand))
        if ep.n_frames < k:
            continue
        pred = predictor.predict_video(ep.frames)
        true = ep.forces[k - 1 :]
        acc["all"].add_episode(pred.forces, true)
        acc["unseen" if e.get("unseen_object") else "seen"].add_episode(pred.forces, true)
        acc["head"].add_episode(pred.forces, true, pred_contact=pred.contact_prob > 0.5)
        pred_contact, true_contact = (sensor_contact(f, hand.taxel_sensor, threshold, hand.n_sensors) for f in (pred.forces, true))
        scene = episode_scene(ep.meta, ep.arrays.get("object_pose"), first_frame=k - 1)
        scored += 1
        with_scene += scene is not None
        found = contact_errors(pred_contact, true_contact, scene=scene)
        errors = {key: errors.get(key, 0) + v for key, v in found.items()}
        masks = contact_error_masks(pred_contact, true_contact, scene)
        shapes.append(contact_map_shape(pred.forces, true, hand.taxel_sensor, threshold, hand.n_sensors))
        on, off = contact_timing(pred_contact, true_contact)
        onset_lags.append(on)
        offset_lags.append(off)
        for name, a in budget.items():
            a.add_episode(pred.forces, true, pred_contact=pred_contact ^ masks[name] if name in masks else pred_contact)
        if figures is not None and len(shown) < n_figures and ep.contact.any():
            shown.append((e, ep, pred))
    overall = acc["all"].result()
    error_budget = {"as_is": {m: overall[m] for m in ("t_iou", "w_f1")}}
    for name, a in budget.items():
        if name in ERROR_CLASSES or with_scene == scored:  # the fa_* split only when every episode records its events
            r = a.result()
            error_budget[f"without_{name}"] = {m: r[m] for m in ("t_iou", "w_f1")}
    result = {
        "split": split,
        "checkpoint": str(checkpoint) if checkpoint else "shipped demo model",
        "data": str(data),
        "episodes": len(episodes),
        **{m: overall[m] for m in METRICS},
        "overall": overall,
        "seen_objects": acc["seen"].result(),
        "unseen_objects": acc["unseen"].result(),
        "contact_errors": {**errors, "detection_rate": errors["segments_detected"] / errors["segments"] if errors.get("segments") else None},
        "contact_head": {f"{m}_head": acc["head"].result()[m] for m in ("t_iou", "w_f1")},
        "map_shape": map_shape_summary(np.concatenate(shapes) if shapes else np.zeros((0, 4))),
        "contact_timing": timing_summary(np.concatenate(onset_lags) if onset_lags else [], np.concatenate(offset_lags) if offset_lags else [],
                                         fps=float(manifest.get("fps", 30.0))),
        "error_budget": error_budget,
        "per_sensor": {hand.sensor_names[s]: v for s, v in acc["all"].per_sensor().items()},
        "paper_aligned_mtnet": PAPER_ALIGNED,
    }
    if figures is not None:
        result["figures"] = [str(p) for p in prediction_figures(shown, hand, Path(figures), k)]
    return json_safe(result)


def json_safe(value):
    """JSON-safe: numpy scalars to floats, NaN to None."""
    if isinstance(value, dict):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    if isinstance(value, (np.floating, float)):
        return None if not np.isfinite(value) else float(value)
    if isinstance(value, np.integer):
        return int(value)
    return value


def markdown_table(result: dict) -> str:
    def fmt_v(v):
        return "n/a" if v is None else f"{v:.4f}"

    rows = [
        "| set | episodes | " + " | ".join(LABELS[m] for m in METRICS) + " |",
        "|---|---|" + "---|" * len(METRICS),
    ]
    for name, key in (("all", "overall"), ("seen objects", "seen_objects"), ("unseen objects", "unseen_objects")):
        r = result[key]
        rows.append(f"| {name} | {r.get('episodes', '')} | " + " | ".join(fmt_v(r.get(m)) for m in METRICS) + " |")
    rows.append("| paper, aligned MTNet (its real data) | | " + " | ".join(fmt_v(PAPER_ALIGNED[m]) for m in METRICS) + " |")
    lines = [f"Split `{result['split']}` of `{result['data']}`, checkpoint `{result['checkpoint']}`.", "", *rows, ""]
    err = result.get("contact_errors")
    if err and err.get("segments"):
        lines += [
            f"Touches found: {err['segments_detected']} of {err['segments']} true contact segments "
            f"({100 * err['detection_rate']:.0f} %) overlap a predicted contact of the same sensor. "
            f"False-positive sensor-frames: {err['fp_timing']} timing (right sensor, within 3 frames), "
            f"{err['fp_wrong_sensor']} wrong sensor (during another sensor's touch), {err['fp_no_touch']} with no touch near; "
            f"{err['tp_frames']} sensor-frames right, {err['fn_frames']} missed.",
            "",
        ]
        if "fa_other" in err:
            lines += [
                f"What the scene held at the {err['fp_no_touch']} false alarms with no touch near: "
                f"{err['fa_near_miss']} during a near miss (an object stopping 1.5-5 mm short), "
                f"{err['fa_touch_approach']} while a touching object came or went, "
                f"{err['fa_distractor']} with a distractor in view, {err['fa_other']} none of these.",
                "",
            ]
    shape = result.get("map_shape")
    if shape and shape.get("sensor_frames"):
        lines += [
            f"Predicted maps where there is contact ({shape['sensor_frames']} sensor-frames, medians): the largest taxel "
            f"{shape['max_ratio']:.2f} of the truth's, the sensor's sum {shape['sum_ratio']:.2f} of it; "
            f"sum / largest taxel {'n/a' if shape['pred_spread'] is None else format(shape['pred_spread'], '.1f')} predicted, "
            f"{shape['true_spread']:.1f} true "
            "(a map spread thinner than the truth's puts its largest taxel near the contact threshold).",
            "",
        ]
    timing = result.get("contact_timing")
    if timing and timing.get("onset"):
        on, off = timing["onset"], timing["offset"]
        tol = timing["tolerance_frames"]
        lines += [
            f"Timing of the {timing['touches']} touches found (predicted minus true, frames; negative is early): "
            f"contact begins a median {on['median_frames']:+.0f} (quartiles {on['quartiles_frames'][0]:+.0f} to {on['quartiles_frames'][1]:+.0f}), "
            f"{100 * on['within_tolerance']:.0f} % within {tol} frames, {100 * on['early']:.0f} % earlier, {100 * on['late']:.0f} % later; "
            f"it ends a median {off['median_frames']:+.0f} (quartiles {off['quartiles_frames'][0]:+.0f} to {off['quartiles_frames'][1]:+.0f}), "
            f"{100 * off['within_tolerance']:.0f} % within {tol} frames, {100 * off['early']:.0f} % earlier, {100 * off['late']:.0f} % later.",
            "",
        ]
    budget = result.get("error_budget")
    if budget:
        names = {"fp_timing": "a boundary off (right sensor, within 3 frames)", "fp_wrong_sensor": "the wrong sensor during a touch",
                 "fp_no_touch": "a touch where there is none", "fa_near_miss": "... during a near miss",
                 "fa_touch_approach": "... while a touching object came or went", "fa_distractor": "... with a distractor in view",
                 "fa_other": "... none of these", "fn": "a missed touch"}
        lines += ["Error budget: T-IoU and W-F1 if one kind of contact error were corrected and the rest left as predicted.", "",
                  "| corrected | T-IoU | W-F1 |", "|---|---|---|", f"| nothing (as predicted) | {fmt_v(budget['as_is']['t_iou'])} | {fmt_v(budget['as_is']['w_f1'])} |"]
        for key, label in names.items():
            if f"without_{key}" in budget:
                r = budget[f"without_{key}"]
                lines.append(f"| {label} | {fmt_v(r['t_iou'])} | {fmt_v(r['w_f1'])} |")
        lines.append("")
    lines += ["Per sensor:", "", "| sensor | " + " | ".join(LABELS[m] for m in METRICS) + " |", "|---|" + "---|" * len(METRICS)]
    for name, r in result["per_sensor"].items():
        lines.append(f"| {name} | " + " | ".join(fmt_v(r.get(m)) for m in METRICS) + " |")
    return "\n".join(lines) + "\n"


def prediction_figures(shown, hand, out: Path, k: int) -> list[Path]:
    """The paper's Fig. 2b: frames with the true and predicted taxel maps."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from mtnet.viz import draw_tactile_map

    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for e, ep, pred in shown:
        contact_frames = np.flatnonzero(ep.contact[k - 1 :].any(1))
        idx = np.unique(np.linspace(max(contact_frames[0] - 3, 0), min(contact_frames[-1] + 3, len(pred.forces) - 1), 5).astype(int))
        fig, axes = plt.subplots(3, len(idx), figsize=(3.2 * len(idx), 8.6))
        axes = np.atleast_2d(axes).reshape(3, -1)
        peak = max(0.2, float(np.linalg.norm(ep.forces, axis=-1).max()))
        for col, i in enumerate(idx):
            t = i + k - 1
            axes[0, col].imshow(ep.frames[t])
            axes[0, col].set_title(f"frame {t}", fontsize=9)
            axes[0, col].axis("off")
            draw_tactile_map(axes[1, col], hand, ep.forces[t], ep.contact[t], max_force=peak)
            draw_tactile_map(axes[2, col], hand, pred.forces[i], None, max_force=peak)
        axes[1, 0].set_ylabel("true", fontsize=11)
        axes[2, 0].set_ylabel("predicted", fontsize=11)
        fig.suptitle(f"episode {e['id']} ({e['object']}{', unseen object' if e.get('unseen_object') else ''}): true (middle) and predicted (bottom) |F| per taxel, 0-{peak:.2f} N")
        fig.tight_layout()
        path = out / f"prediction_episode_{e['id']:05d}.png"
        fig.savefig(path, dpi=100)
        plt.close(fig)
        paths.append(path)
    return paths


def write_outputs(result: dict, json_path: str | Path | None, markdown_path: str | Path | None) -> None:
    from mtnet.io import atomic_write_text

    if json_path:
        atomic_write_text(Path(json_path), json.dumps(result, indent=1))
    if markdown_path:
        atomic_write_text(Path(markdown_path), markdown_table(result))
