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

from mtnet.checkpoint import checkpoint_identity
from mtnet.data import format as fmt

METRICS = ("nrmse", "s_cossim", "s_ccc", "t_iou", "w_f1")
PAPER_ALIGNED = {"nrmse": 0.0102, "s_cossim": 0.6097, "s_ccc": 0.9664, "t_iou": 0.8814, "w_f1": 0.7920}
LABELS = {"nrmse": "NRMSE (lower better)", "s_cossim": "S-CosSim", "s_ccc": "S-CCC", "t_iou": "T-IoU", "w_f1": "W-F1"}


def evaluate(checkpoint, data: str | Path, split: str = "test", figures: str | Path | None = None, n_figures: int = 3,
             figure_ids=None, progress: bool = True, json_path: str | Path | None = None,
             markdown_path: str | Path | None = None, predictions: dict | None = None) -> dict:  # fmt: skip
    """Score ``checkpoint`` on ``data``'s ``split``; return the result (see the module docstring).

    ``predictions``: each episode's :class:`~mtnet.predict.Prediction` by id, as
    :func:`predict_split` makes them (several processes' shares put together),
    scored instead of predicting the episodes here; the result is the same.

    ``json_path`` / ``markdown_path`` are written as soon as the metrics are
    known, before any figure is drawn (a figure's failure cannot lose them;
    the JSON is written again with the figures' paths). ``figures``: a folder
    for the Fig. 2b figures of ``n_figures`` episodes with a true touch in the
    scored frames (seen and unseen objects alternately, the split's first of
    each), or of the episodes ``figure_ids`` (ids of the split) instead."""
    from tqdm import tqdm

    from mtnet.metrics import (DEFAULT_THRESHOLD, ERROR_CLASSES, FALSE_ALARM_CAUSES, MetricAccumulator, contact_error_masks,
                               contact_errors, contact_map_shape, contact_timing, episode_scene, map_shape_summary,
                               sensor_contact, timing_summary)
    from mtnet.predict import Predictor, stretch_warning

    data = Path(data)
    manifest = fmt.read_manifest(data)
    hand = fmt.load_hand(data)
    episodes = [e for e in manifest["episodes"] if e["split"] == split]
    if not episodes:
        raise fmt.empty_split(data, manifest, split)
    if figure_ids is not None:
        figure_ids = {int(i) for i in figure_ids}
        unknown = sorted(figure_ids - {int(e["id"]) for e in episodes})
        if unknown:  # before the model loads, not after the split is scored
            raise ValueError(f"{data}: split {split!r} has no episode {', '.join(map(str, unknown))}; give ids of its episodes "
                             f"(the \"episodes\" of {data / fmt.MANIFEST} list each one's id and split)")
    if predictions is None:  # a file missing or damaged is named now, not after the episodes before it are scored
        fmt.check_split_files(data, split, hand)
    predictor = Predictor(checkpoint, hand=hand)
    k = predictor.k
    image = manifest.get("image") or {}
    stretched = stretch_warning(image["width"], image["height"], predictor.width, predictor.height) if image.get("width") else None
    threshold = DEFAULT_THRESHOLD
    acc = {name: MetricAccumulator(hand.taxel_sensor, threshold=threshold) for name in ("all", "seen", "unseen", "imported", "head")}
    # the error budget: T-IoU and W-F1 with one kind of contact error corrected
    budget = {name: MetricAccumulator(hand.taxel_sensor, threshold=threshold) for name in (*ERROR_CLASSES, *FALSE_ALARM_CAUSES)}
    scored = with_scene = 0
    skipped = []
    errors: dict[str, int] = {}
    shapes = []
    onset_lags, offset_lags = [], []
    stored_disagree = stored_total = 0  # the stored contact against the forces' rule, which the metrics use
    candidates = {False: [], True: []}  # figure episodes with a touch, by unseen object
    for e in tqdm(episodes, desc=f"eval {split}", unit="ep", disable=not progress):
        ep = fmt.read_episode(data / e["file"], fmt.hand_sizes(hand))
        if ep.n_frames < k:
            skipped.append(e["id"])
            continue
        if predictions is None:
            pred = predictor.predict_video(ep.frames)
        elif e["id"] in predictions:
            pred = predictions[e["id"]]
        else:
            raise ValueError(f"{data}: no prediction given for episode {e['id']} of split {split!r}; predict_split's shares "
                             "of all the processes must be put together")
        true = ep.forces[k - 1 :]
        acc["all"].add_episode(pred.forces, true)
        # a recording's objects are not known to be seen in training or not: its own row
        acc["imported" if e.get("source") == "imported" else "unseen" if e.get("unseen_object") else "seen"].add_episode(pred.forces, true)
        acc["head"].add_episode(pred.forces, true, pred_contact=pred.contact_prob > 0.5)
        pred_contact, true_contact = (sensor_contact(f, hand.taxel_sensor, threshold, hand.n_sensors) for f in (pred.forces, true))
        stored = ep.contact[k - 1 :]
        stored_disagree += int((stored != true_contact).sum())
        stored_total += stored.size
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
        if figures is None:
            continue
        shown = {"episode": e, "ep": ep, "pred": pred, "true_contact": true_contact, "pred_contact": pred_contact}
        if figure_ids is not None:
            if e["id"] in figure_ids:
                candidates[False].append(shown)
        # a touch in the scored frames (0 .. K-2 have no prediction): the figure shows it
        elif true_contact.any() and len(candidates[bool(e.get("unseen_object"))]) < n_figures:
            candidates[bool(e.get("unseen_object"))].append(shown)
    if not scored:
        raise ValueError(f"{data}: no episode of split {split!r} has the {k} frames of one window")
    overall = acc["all"].result()
    error_budget = {"as_is": {m: overall[m] for m in ("t_iou", "w_f1")}}
    for name, a in budget.items():
        if name in ERROR_CLASSES or with_scene == scored:  # the fa_* split only when every episode records its events
            r = a.result()
            error_budget[f"without_{name}"] = {m: r[m] for m in ("t_iou", "w_f1")}
    result = {
        "split": split,
        "checkpoint": str(checkpoint) if checkpoint else "shipped demo model",
        "model": checkpoint_identity(predictor.checkpoint, predictor.info),
        "data": str(data),
        "dataset": dataset_identity(data),
        "episodes": scored,
        "window_frames": k,
        # shorter than one window: nothing of them can be predicted
        "skipped_short_episodes": skipped,
        **{m: overall[m] for m in METRICS},
        "overall": with_scale(overall, acc["all"]),
        "seen_objects": with_scale(acc["seen"].result(), acc["seen"]),
        "unseen_objects": with_scale(acc["unseen"].result(), acc["unseen"]),
        "imported_recordings": with_scale(acc["imported"].result(), acc["imported"]),
        "contact_errors": {**errors, "detection_rate": errors["segments_detected"] / errors["segments"] if errors.get("segments") else None},
        "contact_head": {f"{m}_head": acc["head"].result()[m] for m in ("t_iou", "w_f1")},
        "map_shape": map_shape_summary(np.concatenate(shapes) if shapes else np.zeros((0, 4))),
        "contact_timing": timing_summary(np.concatenate(onset_lags) if onset_lags else [], np.concatenate(offset_lags) if offset_lags else [],
                                         fps=float(manifest.get("fps", 30.0))),
        "error_budget": error_budget,
        "warnings": [stretched] if stretched else [],
        # training reads the stored contact; the metrics take it from the forces (DESIGN.md section 7), so a
        # recording whose contact file follows another rule is scored on a definition it was not trained on
        "stored_contact_disagreement": {"sensor_frames": stored_disagree, "of": stored_total,
                                        "fraction": stored_disagree / stored_total if stored_total else None},
        "per_sensor": {hand.sensor_names[s]: v for s, v in per_sensor_with_scale(acc["all"]).items()},
        "paper_aligned_mtnet": PAPER_ALIGNED,
    }
    result = json_safe(result)
    write_outputs(result, json_path, markdown_path)  # the metrics are safe before any figure is drawn
    if figures is not None:
        chosen = candidates[False] if figure_ids is not None else alternate(candidates[False], candidates[True], n_figures)
        result["figures"] = [str(p) for p in prediction_figures(chosen, hand, Path(figures), k, threshold)]
        write_outputs(result, json_path, None)
    return result


def predict_split(checkpoint, data: str | Path, split: str, share: tuple[int, int] = (0, 1)) -> dict:
    """Predict ``split``'s episodes (those of one window or more) from
    ``checkpoint``: episode id -> :class:`~mtnet.predict.Prediction`, for
    :func:`evaluate`'s ``predictions``. ``share`` (i, n): only every n-th
    episode of the split from the i-th, so n processes can share the
    predicting, the costly part of an evaluation, each episode predicted
    whole by one of them as :func:`evaluate` would."""
    from mtnet.predict import Predictor

    data = Path(data)
    manifest = fmt.read_manifest(data)
    hand = fmt.load_hand(data)
    predictor = Predictor(checkpoint, hand=hand)
    index, count = share
    out = {}
    for e in [e for e in manifest["episodes"] if e["split"] == split][index::count]:
        ep = fmt.read_episode(data / e["file"], fmt.hand_sizes(hand))
        if ep.n_frames >= predictor.k:
            out[e["id"]] = predictor.predict_video(ep.frames)
    return out


def alternate(seen: list, unseen: list, n: int) -> list:
    """Up to ``n`` of ``seen`` and ``unseen`` taken in turn (seen first), so a
    figure set shows both kinds of object where the split has both."""
    out = []
    for pair in zip(seen, unseen):
        out.extend(pair)
    rest = seen[len(unseen):] or unseen[len(seen):]
    return sorted((out + rest)[:n], key=lambda s: s["episode"]["id"])


def dataset_identity(data) -> dict:
    """What tells one dataset from another: a digest of its manifest (its
    episodes, splits, generator settings and hand), with a few of its fields
    to name what differs, and where it was."""
    import hashlib

    data = Path(data)
    manifest = fmt.read_manifest(data)
    return {
        "path": str(data.resolve()),
        "name": manifest.get("name"),
        "generator_version": manifest.get("generator_version"),
        "hand_identity": (manifest.get("hand") or {}).get("identity"),
        "episodes": len(manifest["episodes"]),
        "test_episodes": sum(e.get("split") == "test" for e in manifest["episodes"]),
        "manifest_sha256": hashlib.sha256(json.dumps(manifest, sort_keys=True).encode()).hexdigest()[:16],
    }


def with_scale(result: dict, acc) -> dict:
    """``result`` with the RMSE in newtons and the range of the true |F| it
    was divided by (:meth:`MetricAccumulator.scale`): each set's NRMSE has its
    own normaliser, so sets compare by RMSE."""
    return {**result, **acc.scale()}


def per_sensor_with_scale(acc) -> dict[int, dict]:
    """:meth:`MetricAccumulator.per_sensor` with each sensor's RMSE (N) and
    normaliser: over its taxels in the frames it is in true contact."""
    return {s: {**r, **acc.sensor_scale(s)} for s, r in acc.per_sensor().items()}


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


def lag(frames: float) -> str:
    """A median lag in frames, signed, to one decimal (a median of an even count can be a half frame); never "-0.0"."""
    text = f"{frames:+.1f}"
    return "+0.0" if text == "-0.0" else text


def markdown_table(result: dict) -> str:
    def fmt_v(v):
        return "n/a" if v is None else f"{v:.4f}"

    rows = [
        "| set | episodes | " + " | ".join(LABELS[m] for m in METRICS) + " |",
        "|---|---|" + "---|" * len(METRICS),
    ]
    for name, key in (("all", "overall"), ("seen objects", "seen_objects"), ("unseen objects", "unseen_objects"),
                      ("imported recordings (objects unknown)", "imported_recordings")):
        r = result.get(key) or {}
        if key != "overall" and not r.get("episodes"):  # no synthetic episodes, or no recordings: no row of n/a
            continue
        rows.append(f"| {name} | {r.get('episodes', '')} | " + " | ".join(fmt_v(r.get(m)) for m in METRICS) + " |")
    rows.append("| paper, aligned MTNet (its real data) | | " + " | ".join(fmt_v(PAPER_ALIGNED[m]) for m in METRICS) + " |")
    skipped = result.get("skipped_short_episodes") or []
    short = f" ({len(skipped)} shorter than the {result.get('window_frames')} frames of one window skipped)" if skipped else ""
    model = result.get("model") or {}
    weights = f" (weights sha256 {model['weights_sha256']}, step {model.get('step')}, mtnet {model.get('mtnet_version')})" if model.get("weights_sha256") else ""
    lines = [f"Split `{result['split']}` of `{result['data']}`, checkpoint `{result['checkpoint']}`{weights}: {result['episodes']} episodes scored{short}.",
             "", *rows, "",
             "NRMSE is the RMSE of |F| per taxel over the set's frames divided by the range of the true |F| in that set, so each "
             "set has its own normaliser (the JSON gives each set's `rmse_n`, in N, and `nrmse_range_n`).", ""]
    for warning in result.get("warnings") or []:
        lines += [f"Warning: {warning}.", ""]
    stored = result.get("stored_contact_disagreement") or {}
    if stored.get("sensor_frames"):
        from mtnet.metrics import DEFAULT_THRESHOLD

        lines += [f"Note: the stored `contact` of {stored['sensor_frames']} of {stored['of']} sensor-frames "
                  f"({100 * stored['fraction']:.1f} %) is not what the forces give (largest taxel above "
                  f"{DEFAULT_THRESHOLD} N): a contact file of another rule. Training reads the stored contact, the metrics "
                  "the forces' (docs/data-format.md).", ""]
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
            f"contact begins a median {lag(on['median_frames'])} (quartiles {lag(on['quartiles_frames'][0])} to {lag(on['quartiles_frames'][1])}), "
            f"{100 * on['within_tolerance']:.0f} % within {tol} frames, {100 * on['early']:.0f} % earlier, {100 * on['late']:.0f} % later; "
            f"it ends a median {lag(off['median_frames'])} (quartiles {lag(off['quartiles_frames'][0])} to {lag(off['quartiles_frames'][1])}), "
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
    labels = {**LABELS, "nrmse": "NRMSE (in contact, sensor's range)"}
    lines += ["Per sensor:", "", "| sensor | " + " | ".join(labels[m] for m in METRICS) + " |", "|---|" + "---|" * len(METRICS)]
    for name, r in result["per_sensor"].items():
        lines.append(f"| {name} | " + " | ".join(fmt_v(r.get(m)) for m in METRICS) + " |")
    lines += ["", "A sensor's NRMSE is taken over its own taxels in the frames it is in true contact and divided by the range of the "
              "true |F| there, not by the split's: it is not comparable with the overall NRMSE above (each sensor's `rmse_n` and "
              "`nrmse_range_n` are in the JSON)."]
    return "\n".join(lines) + "\n"


FIGURE_GAMMA = 0.5  # the figures' colour scale: |F|^0.5, so a prediction far weaker than the truth still shows


def figure_frames(true_forces: np.ndarray, true_contact: np.ndarray, pred_contact: np.ndarray) -> list[tuple[int, str]]:
    """The scored frames (indices) a Fig. 2b figure shows, each with what it
    is: the onset, peak and release of the episode's first true touch, the
    frames 3 before and after it (W-F1's tolerance) and the first false alarm
    (where a predicted contact with no touch near begins, if any); evenly
    spaced frames and that false alarm for an episode without a touch."""
    from mtnet.metrics import contact_error_masks

    t = len(true_contact)
    chosen: dict[int, list[str]] = {}
    touching = true_contact.any(1)
    if touching.any():
        on = int(np.argmax(touching))
        after = np.flatnonzero(~touching[on:])
        last = on + int(after[0]) - 1 if len(after) else t - 1
        peak = on + int(np.argmax(np.linalg.norm(true_forces[on : last + 1], axis=-1).sum(1)))
        for i, label in ((on - 3, "3 before"), (on, "onset"), (peak, "peak"), (last, "release"), (last + 3, "3 after")):
            if 0 <= i < t:
                chosen.setdefault(i, []).append(label)
    else:
        for i in np.unique(np.linspace(0, t - 1, 4).astype(int)):
            chosen.setdefault(int(i), [])
    alarm = contact_error_masks(pred_contact, true_contact)["fp_no_touch"]
    # where a false alarm begins, not a late release running on from a touch; else any false-alarm frame
    began = alarm & ~np.vstack([np.zeros((1, alarm.shape[1]), bool), pred_contact[:-1]])
    alarms = np.flatnonzero(began.any(1)) if began.any() else np.flatnonzero(alarm.any(1))
    if len(alarms):
        chosen.setdefault(int(alarms[0]), []).append("first false alarm")
    return [(i, ", ".join(chosen[i])) for i in sorted(chosen)]


def figure_title(entry: dict, threshold: float) -> str:
    """A prediction figure's title: the episode, its object and whether it was seen in training
    (an imported recording's objects are known to be neither, as the metrics count it)."""
    seen = "imported recording" if entry.get("source") == "imported" else "unseen object" if entry.get("unseen_object") else "seen object"
    return (f"episode {entry['id']} ({entry['object']}, {seen}): true and predicted taxel forces; "
            f"outlined: sensors in contact (largest taxel > {threshold:g} N)")


def prediction_figures(shown: list[dict], hand, out: Path, k: int, threshold: float) -> list[Path]:
    """The paper's Fig. 2b: chosen frames (:func:`figure_frames`) with the true
    and predicted taxel maps on one shared colour scale, the sensors in
    contact outlined in each (true, and as the predicted forces call it)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from mtnet.viz import draw_tactile_map

    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for item in shown:
        e, ep, pred = item["episode"], item["ep"], item["pred"]
        true = ep.forces[k - 1 :]
        frames = figure_frames(true, item["true_contact"], item["pred_contact"])
        fig, axes = plt.subplots(3, len(frames), figsize=(3.2 * len(frames) + 1.0, 8.8), squeeze=False, layout="constrained")
        peak = max(0.2, float(np.linalg.norm(true, axis=-1).max()), float(np.linalg.norm(pred.forces, axis=-1).max()))
        for col, (i, label) in enumerate(frames):
            t = i + k - 1
            axes[0, col].imshow(ep.frames[t])
            axes[0, col].set_title(f"frame {t}" + (f": {label}" if label else ""), fontsize=10)
            axes[0, col].axis("off")
            draw_tactile_map(axes[1, col], hand, true[i], item["true_contact"][i], max_force=peak, gamma=FIGURE_GAMMA)
            coll = draw_tactile_map(axes[2, col], hand, pred.forces[i], item["pred_contact"][i], max_force=peak, gamma=FIGURE_GAMMA)
        axes[1, 0].set_ylabel("true", fontsize=12)
        axes[2, 0].set_ylabel("predicted", fontsize=12)
        bar = fig.colorbar(coll, ax=axes[1:, :].ravel().tolist(), fraction=0.025, pad=0.01)
        bar.set_label("|F| per taxel (N), square-root scale", fontsize=10)
        fig.suptitle(figure_title(e, threshold), fontsize=12)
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
