"""Evaluation metrics for predicted taxel forces (DESIGN.md section 7).

Pure numpy (plus ``scipy.optimize.linear_sum_assignment`` for onset matching).

Notation, for one episode
-------------------------
* ``F_hat``, ``F``: predicted and true forces, shape ``(T, N, 3)`` (newtons).
* ``m = |F|``: per-taxel force magnitude, shape ``(T, N)`` (``m_hat`` likewise).
* ``taxel_sensor``: ``(N,)`` int array mapping each taxel to its sensor
  ``0..S-1``. Nothing assumes N = 1140 or S = 11. ``S`` is
  ``taxel_sensor.max() + 1`` unless ``num_sensors`` is given (a sensor with
  no taxels is never in contact).
* ``g_s(t)``: a sensor's signal, the sum of ``m`` over its taxels.
* Contact: sensor ``s`` is in contact at ``t`` when the largest taxel
  magnitude on it *strictly exceeds* the threshold (default 0.05 N), i.e.
  ``max_{i in s} m[t, i] > threshold`` -- the same rule as
  :mod:`mtnet.sim.contact` and the importer.
* True contact always comes from the true forces. Predicted contact comes,
  by default, from thresholding the *predicted forces* with the same rule;
  alternatively the caller passes a ``(T, S)`` array (see
  :func:`as_contact_states`). **The headline evaluation uses the default**
  (thresholded predicted forces), so models with and without a contact head
  are scored identically; metrics with the model's own contact head
  (probabilities thresholded at 0.5) are a separate, labelled variant.
  Predicted contact affects S-CosSim (which taxels are compared), T-IoU and
  W-F1 only; NRMSE and S-CCC use forces alone.

The five metrics (split-level definitions, as computed by
:class:`MetricAccumulator`)
----------------------------------------------------------------------------
* **NRMSE** = ``sqrt(mean over all frames and taxels of (m_hat - m)^2) /
  (max m - min m)``, mean, max and min over the whole evaluated split
  (normaliser from the *true* magnitudes). NaN when there are no frames or
  when ``max m == min m`` (normaliser zero, e.g. a split with no force).
* **S-CosSim**: for every frame with *true* contact on at least one sensor,
  take the set ``U`` of sensors in contact in truth *or* prediction, flatten
  the 3-vectors of ``F_hat`` and ``F`` over all taxels of ``U`` and take their
  cosine similarity; it is 0 when either flattened vector is all zero. Mean
  over all such frames of the split (frames pooled across episodes, so long
  episodes weigh more). NaN if no frame has true contact.
* **S-CCC**: ``g_s`` of prediction and truth are each smoothed with a
  centred moving average of ``window`` (5) frames, within the episode only.
  Edge handling: ``'same'`` convolution with an edge-normalised window -- at
  the ends the average is over the frames that exist (frame 0 averages
  frames 0..2 for window 5). ``window`` must be odd (a centred window). Then
  Lin's concordance correlation coefficient with population (1/T) moments,
  ``2 cov / (var_x + var_y + (mean_x - mean_y)^2)``, per (episode, sensor)
  with any true contact in that episode; mean over those items. When the
  denominator is 0 (both series constant and equal) CCC is defined as 1
  (perfect agreement); two constant but different series give 0 (their
  covariance is 0 and the denominator ``(mean_x - mean_y)^2 > 0``). NaN if
  no item is eligible.
* **T-IoU**: per episode with any true contact, ``|P & G| / |P | G|`` of the
  predicted and true binary contact maps (sensors x frames); mean over
  those episodes. NaN if none.
* **W-F1**: onsets are the rising edges of each sensor's contact state,
  frames ``t`` with ``c[t] and not c[t-1]``. A contact already on at frame 0
  **counts as an onset at t = 0** (the state before the episode is taken as
  "no contact"; ``count_initial_onset=False`` switches this off), so a
  prediction and a truth that both start in contact agree. A predicted onset
  matches a true onset of the *same sensor and episode* when
  ``|t_pred - t_true| <= tolerance`` (3); matching is one to one and
  **optimal**: the maximum number of matched pairs, ties broken by the least
  total ``|dt|`` (an assignment problem, solved with
  ``scipy.optimize.linear_sum_assignment``). TP = matched pairs, FP =
  unmatched predicted onsets, FN = unmatched true onsets, pooled over all
  episodes and sensors of the split; ``F1 = 2TP / (2TP + FP + FN)``. NaN
  only when there is no onset at all (neither true nor predicted); predicted
  onsets with no true onset give 0.

Per-sensor restriction (:meth:`MetricAccumulator.per_sensor`)
--------------------------------------------------------------
For sensor ``s``:

* NRMSE over the taxels of ``s`` and the frames where ``s`` is in *true*
  contact: RMSE of magnitudes over those taxel-frames divided by
  ``max m - min m`` over the same taxel-frames (the whole split). NaN if
  ``s`` is never in true contact or the range is zero.
* S-CosSim over frames where ``s`` is in true contact: cosine similarity of
  the flattened vectors over ``s``'s taxels only (0 if either is all zero);
  mean over those frames.
* S-CCC: mean over the episodes in which ``s`` has any true contact.
* T-IoU: IoU of ``s``'s row of the contact maps, mean over the episodes in
  which ``s`` has any true contact.
* W-F1: TP/FP/FN of ``s`` pooled over episodes.

Memory
------
The accumulator keeps only sums, counts and extrema (O(S) numbers per
episode at most for the per-item lists), never the forces, so a whole test
split streams through it one episode at a time.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import linear_sum_assignment

__all__ = [
    "DEFAULT_THRESHOLD",
    "DEFAULT_TOLERANCE",
    "DEFAULT_WINDOW",
    "METRIC_NAMES",
    "PROB_THRESHOLD",
    "MetricAccumulator",
    "as_contact_states",
    "ccc",
    "contact_onsets",
    "force_magnitudes",
    "match_onsets",
    "moving_average",
    "nrmse",
    "s_ccc",
    "s_ccc_per_sensor",
    "s_cossim",
    "s_cossim_frames",
    "sensor_contact",
    "sensor_max",
    "sensor_signals",
    "t_iou",
    "w_f1",
    "w_f1_counts",
]

DEFAULT_THRESHOLD = 0.05  # N, contact threshold (configuration)
DEFAULT_WINDOW = 5  # frames, centred moving average before S-CCC
DEFAULT_TOLERANCE = 3  # frames, W-F1 onset matching window (+-)
PROB_THRESHOLD = 0.5  # predicted contact probabilities: contact when p > 0.5


def check_threshold(threshold) -> float:
    """The contact threshold as a float, refused unless a finite number >= 0 N
    (a negative one calls every frame touched, NaN none: every metric would
    score that without a word)."""
    t = float(threshold)
    if not math.isfinite(t) or t < 0:
        raise ValueError(f"the contact threshold must be a finite force >= 0 N; got {threshold!r}")
    return t
METRIC_NAMES = ("nrmse", "s_cossim", "s_ccc", "t_iou", "w_f1")


# ----------------------------------------------------------------------------
# Building blocks
# ----------------------------------------------------------------------------


def _check_forces(pred: np.ndarray, true: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    pred = np.asarray(pred, dtype=np.float64)
    true = np.asarray(true, dtype=np.float64)
    if pred.ndim != 3 or pred.shape[-1] != 3:
        raise ValueError(f"pred_forces must be (T, N, 3), got {pred.shape}")
    if pred.shape != true.shape:
        raise ValueError(f"pred_forces {pred.shape} and true_forces {true.shape} differ in shape")
    return pred, true


def _check_taxel_sensor(taxel_sensor, n_taxels: int | None = None, num_sensors: int | None = None) -> tuple[np.ndarray, int]:
    ts = np.asarray(taxel_sensor)
    if ts.ndim != 1 or not np.issubdtype(ts.dtype, np.integer):
        raise ValueError("taxel_sensor must be a 1-D integer array")
    if ts.size and ts.min() < 0:
        raise ValueError("taxel_sensor entries must be >= 0")
    if n_taxels is not None and ts.shape[0] != n_taxels:
        raise ValueError(f"taxel_sensor has {ts.shape[0]} entries but forces have {n_taxels} taxels")
    s = int(ts.max()) + 1 if ts.size else 0
    if num_sensors is not None:
        if num_sensors < s:
            raise ValueError(f"num_sensors={num_sensors} but taxel_sensor uses sensor {s - 1}")
        s = int(num_sensors)
    return ts.astype(np.int64), s


def _one_hot(taxel_sensor: np.ndarray, n_sensors: int) -> np.ndarray:
    a = np.zeros((taxel_sensor.shape[0], n_sensors))
    a[np.arange(taxel_sensor.shape[0]), taxel_sensor] = 1.0
    return a


def force_magnitudes(forces: np.ndarray) -> np.ndarray:
    """``(T, N, 3)`` forces -> ``(T, N)`` magnitudes ``|F|`` (float64)."""
    return np.linalg.norm(np.asarray(forces, dtype=np.float64), axis=-1)


def sensor_max(magnitudes: np.ndarray, taxel_sensor, num_sensors: int | None = None) -> np.ndarray:
    """``(T, N)`` magnitudes -> ``(T, S)`` largest taxel magnitude per sensor (0 for a sensor with no taxels)."""
    m = np.asarray(magnitudes, dtype=np.float64)
    ts, s = _check_taxel_sensor(taxel_sensor, m.shape[-1], num_sensors)
    out = np.zeros(m.shape[:-1] + (s,))
    for k in range(s):
        idx = np.flatnonzero(ts == k)
        if idx.size:
            out[..., k] = m[..., idx].max(axis=-1)
    return out


def sensor_signals(magnitudes: np.ndarray, taxel_sensor, num_sensors: int | None = None) -> np.ndarray:
    """``(T, N)`` magnitudes -> ``(T, S)`` sensor signals ``g_s(t)`` = sum of ``m`` over the sensor's taxels."""
    m = np.asarray(magnitudes, dtype=np.float64)
    ts, s = _check_taxel_sensor(taxel_sensor, m.shape[-1], num_sensors)
    return m @ _one_hot(ts, s)


def sensor_contact(forces: np.ndarray, taxel_sensor, threshold: float = DEFAULT_THRESHOLD, num_sensors: int | None = None) -> np.ndarray:
    """``(T, N, 3)`` forces -> ``(T, S)`` bool: largest taxel magnitude on the sensor ``> threshold`` (strict)."""
    return sensor_max(force_magnitudes(forces), taxel_sensor, num_sensors) > check_threshold(threshold)


def as_contact_states(pred_contact, shape: tuple[int, int]) -> np.ndarray:
    """Validate a caller-supplied predicted contact array and return it as ``(T, S)`` bool.

    * bool arrays are used as they are;
    * integer arrays must hold only 0/1 and are cast to bool;
    * floating arrays are read as contact *probabilities* (the model's contact
      head after its sigmoid) and thresholded: contact when ``p > 0.5``
      (strict, matching the strict force threshold; ``p == 0.5``, i.e. logit
      0, is *not* contact).
    """
    c = np.asarray(pred_contact)
    if c.shape != tuple(shape):
        raise ValueError(f"pred_contact must be (T, S) = {tuple(shape)}, got {c.shape}")
    if c.dtype == np.bool_:
        return c.copy()
    if np.issubdtype(c.dtype, np.integer):
        if not np.isin(c, (0, 1)).all():
            raise ValueError("integer pred_contact must contain only 0 and 1")
        return c.astype(bool)
    if np.issubdtype(c.dtype, np.floating):
        if not np.isfinite(c).all():
            raise ValueError("pred_contact probabilities must be finite")
        return c > PROB_THRESHOLD
    raise ValueError(f"unsupported pred_contact dtype {c.dtype}")


def moving_average(x: np.ndarray, window: int = DEFAULT_WINDOW) -> np.ndarray:
    """Centred moving average along axis 0 with edge-normalised window.

    ``y[t] = mean(x[max(0, t - h) : min(T, t + h + 1)])`` with ``h = window // 2``:
    a ``'same'`` convolution with a box of ``window`` ones, divided by the
    number of samples that actually fall inside the series (so the ends are
    averages over fewer frames, not zero-padded). ``window`` must be a
    positive odd integer; ``window=1`` is the identity. Works on ``(T,)`` or
    ``(T, ...)`` arrays.
    """
    if int(window) != window or window < 1 or window % 2 == 0:
        raise ValueError(f"window must be a positive odd integer, got {window}")
    x = np.asarray(x, dtype=np.float64)
    t = x.shape[0]
    if window == 1 or t == 0:
        return x.copy()
    h = window // 2
    c = np.concatenate([np.zeros((1,) + x.shape[1:]), np.cumsum(x, axis=0)], axis=0)
    hi = np.minimum(np.arange(t) + h + 1, t)
    lo = np.maximum(np.arange(t) - h, 0)
    n = (hi - lo).astype(np.float64).reshape((t,) + (1,) * (x.ndim - 1))
    return (c[hi] - c[lo]) / n


def ccc(x: np.ndarray, y: np.ndarray) -> float:
    """Lin's concordance correlation coefficient with population (1/n) moments.

    ``2 cov(x, y) / (var x + var y + (mean x - mean y)^2)``. When the
    denominator is zero (both series constant and equal) the result is 1.
    NaN for empty input.
    """
    x = np.asarray(x, dtype=np.float64).ravel()
    y = np.asarray(y, dtype=np.float64).ravel()
    if x.shape != y.shape:
        raise ValueError("ccc: series differ in length")
    if x.size == 0:
        return math.nan
    mx, my = x.mean(), y.mean()
    dx, dy = x - mx, y - my
    vx, vy = np.mean(dx * dx), np.mean(dy * dy)
    cov = np.mean(dx * dy)
    den = vx + vy + (mx - my) ** 2
    if den <= 0.0:
        return 1.0
    return float(2.0 * cov / den)


def contact_onsets(contact: np.ndarray, count_initial_onset: bool = True) -> np.ndarray:
    """Rising edges of a 1-D contact-state series: frame indices ``t`` with ``c[t] and not c[t-1]``.

    With ``count_initial_onset`` (default) the state before frame 0 is "no
    contact", so contact at frame 0 is an onset at 0.
    """
    c = np.asarray(contact, dtype=bool).ravel()
    if c.size == 0:
        return np.zeros(0, dtype=np.int64)
    prev = np.concatenate([[False] if count_initial_onset else [c[0]], c[:-1]])
    return np.flatnonzero(c & ~prev).astype(np.int64)


def match_onsets(pred_onsets, true_onsets, tolerance: int = DEFAULT_TOLERANCE) -> tuple[int, int, int]:
    """Optimal one-to-one matching of onset times -> ``(tp, fp, fn)``.

    A pair may match when ``|t_pred - t_true| <= tolerance``. The matching
    maximises the number of pairs and, among maximum matchings, minimises the
    total ``|dt|`` (linear assignment with a forbidden-pair cost larger than
    any sum of allowed costs).
    """
    p = np.asarray(pred_onsets, dtype=np.int64).ravel()
    g = np.asarray(true_onsets, dtype=np.int64).ravel()
    if p.size == 0 or g.size == 0:
        return 0, int(p.size), int(g.size)
    dt = np.abs(p[:, None] - g[None, :]).astype(np.float64)
    allowed = dt <= tolerance
    if not allowed.any():
        return 0, int(p.size), int(g.size)
    big = (tolerance + 1.0) * min(p.size, g.size) + 1.0
    cost = np.where(allowed, dt, big)
    rows, cols = linear_sum_assignment(cost)
    tp = int(allowed[rows, cols].sum())
    return tp, int(p.size) - tp, int(g.size) - tp


def _f1(tp: int, fp: int, fn: int) -> float:
    den = 2 * tp + fp + fn
    return math.nan if den == 0 else 2.0 * tp / den


def _cos(dot, na2, nb2):
    """Cosine from a dot product and squared norms; 0 where either norm is 0."""
    dot = np.asarray(dot, dtype=np.float64)
    den = np.sqrt(np.asarray(na2, dtype=np.float64) * np.asarray(nb2, dtype=np.float64))
    out = np.zeros(np.broadcast(dot, den).shape)
    ok = den > 0
    np.divide(dot, den, out=out, where=ok)
    return np.clip(out, -1.0, 1.0)


def _pred_contact(pred, taxel_sensor, threshold, pred_contact, num_sensors=None):
    c = sensor_contact(pred, taxel_sensor, threshold, num_sensors)
    if pred_contact is None:
        return c
    return as_contact_states(pred_contact, c.shape)


# ----------------------------------------------------------------------------
# Standalone per-episode metrics
# ----------------------------------------------------------------------------


def nrmse(pred_forces: np.ndarray, true_forces: np.ndarray) -> float:
    """NRMSE of one episode (normaliser = range of true magnitudes over this episode only).

    ``sqrt(mean_{t,i} (m_hat - m)^2) / (max m - min m)``; NaN if the episode is
    empty or the range is 0. For a split, use :class:`MetricAccumulator`,
    whose normaliser spans all episodes.
    """
    pred, true = _check_forces(pred_forces, true_forces)
    if pred.size == 0:
        return math.nan
    mh, m = force_magnitudes(pred), force_magnitudes(true)
    rng = m.max() - m.min()
    if rng <= 0:
        return math.nan
    return float(np.sqrt(np.mean((mh - m) ** 2)) / rng)


def s_cossim_frames(pred_forces, true_forces, taxel_sensor, threshold=DEFAULT_THRESHOLD, pred_contact=None) -> np.ndarray:
    """Per-frame S-CosSim values of one episode, for the frames with true contact only (in frame order).

    For each frame with true contact on any sensor: the cosine similarity of
    the flattened 3-vectors of prediction and truth over all taxels of the
    sensors in contact in truth *or* prediction; 0 if either vector is all
    zero. ``pred_contact`` as in :func:`as_contact_states` (default: the
    thresholded predicted forces).
    """
    pred, true = _check_forces(pred_forces, true_forces)
    ts, s = _check_taxel_sensor(taxel_sensor, pred.shape[1])
    gc = sensor_contact(true, ts, threshold, s)
    pc = _pred_contact(pred, ts, threshold, pred_contact, s)
    a = _one_hot(ts, s)
    d = np.einsum("tnk,tnk->tn", pred, true) @ a
    p2 = np.einsum("tnk,tnk->tn", pred, pred) @ a
    q2 = np.einsum("tnk,tnk->tn", true, true) @ a
    u = gc | pc
    frames = gc.any(axis=1)
    return _cos((d * u).sum(1), (p2 * u).sum(1), (q2 * u).sum(1))[frames]


def s_cossim(pred_forces, true_forces, taxel_sensor, threshold=DEFAULT_THRESHOLD, pred_contact=None) -> float:
    """S-CosSim of one episode: mean of :func:`s_cossim_frames`; NaN if no frame has true contact."""
    v = s_cossim_frames(pred_forces, true_forces, taxel_sensor, threshold, pred_contact)
    return float(v.mean()) if v.size else math.nan


def s_ccc_per_sensor(pred_forces, true_forces, taxel_sensor, threshold=DEFAULT_THRESHOLD, window=DEFAULT_WINDOW) -> dict[int, float]:
    """``{sensor: CCC}`` for the sensors with any true contact in this episode.

    CCC (population moments) of the predicted and true ``g_s(t)``, each after
    :func:`moving_average` with ``window`` frames.
    """
    pred, true = _check_forces(pred_forces, true_forces)
    ts, s = _check_taxel_sensor(taxel_sensor, pred.shape[1])
    gc = sensor_contact(true, ts, threshold, s)
    gh = moving_average(sensor_signals(force_magnitudes(pred), ts, s), window)
    g = moving_average(sensor_signals(force_magnitudes(true), ts, s), window)
    return {k: ccc(gh[:, k], g[:, k]) for k in np.flatnonzero(gc.any(axis=0)).tolist()}


def s_ccc(pred_forces, true_forces, taxel_sensor, threshold=DEFAULT_THRESHOLD, window=DEFAULT_WINDOW) -> float:
    """S-CCC of one episode: mean of :func:`s_ccc_per_sensor`; NaN if no sensor has true contact."""
    v = s_ccc_per_sensor(pred_forces, true_forces, taxel_sensor, threshold, window)
    return float(np.mean(list(v.values()))) if v else math.nan


def t_iou(pred_forces, true_forces, taxel_sensor, threshold=DEFAULT_THRESHOLD, pred_contact=None) -> float:
    """T-IoU of one episode: IoU of predicted and true ``(T, S)`` contact maps; NaN if no true contact."""
    pred, true = _check_forces(pred_forces, true_forces)
    ts, s = _check_taxel_sensor(taxel_sensor, pred.shape[1])
    gc = sensor_contact(true, ts, threshold, s)
    pc = _pred_contact(pred, ts, threshold, pred_contact, s)
    if not gc.any():
        return math.nan
    return float((gc & pc).sum() / (gc | pc).sum())


def w_f1_counts(pred_forces, true_forces, taxel_sensor, threshold=DEFAULT_THRESHOLD, tolerance=DEFAULT_TOLERANCE,
                pred_contact=None, count_initial_onset: bool = True) -> np.ndarray:
    """``(S, 3)`` int array of ``(tp, fp, fn)`` onset counts per sensor for one episode (see :func:`match_onsets`)."""
    pred, true = _check_forces(pred_forces, true_forces)
    ts, s = _check_taxel_sensor(taxel_sensor, pred.shape[1])
    gc = sensor_contact(true, ts, threshold, s)
    pc = _pred_contact(pred, ts, threshold, pred_contact, s)
    return _onset_counts(pc, gc, tolerance, count_initial_onset)


def _onset_counts(pc, gc, tolerance, count_initial_onset):
    out = np.zeros((gc.shape[1], 3), dtype=np.int64)
    for k in range(gc.shape[1]):
        out[k] = match_onsets(contact_onsets(pc[:, k], count_initial_onset), contact_onsets(gc[:, k], count_initial_onset), tolerance)
    return out


def w_f1(pred_forces, true_forces, taxel_sensor, threshold=DEFAULT_THRESHOLD, tolerance=DEFAULT_TOLERANCE,
         pred_contact=None, count_initial_onset: bool = True) -> float:
    """W-F1 of one episode (TP/FP/FN pooled over its sensors); NaN if there is no onset at all."""
    tp, fp, fn = w_f1_counts(pred_forces, true_forces, taxel_sensor, threshold, tolerance, pred_contact, count_initial_onset).sum(0)
    return _f1(int(tp), int(fp), int(fn))


# ----------------------------------------------------------------------------
# Streaming accumulator
# ----------------------------------------------------------------------------


def auroc(scores, labels) -> float | None:
    """Area under the ROC curve of ``scores`` for the boolean ``labels``: the
    chance that a random positive scores above a random negative (ties count
    half; Mann-Whitney U). None when either class is absent."""
    from scipy.stats import rankdata

    scores, labels = np.asarray(scores, dtype=float).ravel(), np.asarray(labels, dtype=bool).ravel()
    if scores.shape != labels.shape:
        raise ValueError(f"scores {scores.shape} and labels {labels.shape} differ in size")
    pos, neg = int(labels.sum()), int((~labels).sum())
    if pos == 0 or neg == 0:
        return None
    ranks = rankdata(scores)
    return float((ranks[labels].sum() - pos * (pos + 1) / 2) / (pos * neg))


ERROR_CLASSES = ("fp_timing", "fp_wrong_sensor", "fp_no_touch", "fn")
FALSE_ALARM_CAUSES = ("fa_near_miss", "fa_touch_approach", "fa_distractor", "fa_other")


def _contact_pair(pred_contact, true_contact) -> tuple[np.ndarray, np.ndarray]:
    pc, gc = np.asarray(pred_contact, bool), np.asarray(true_contact, bool)
    if pc.shape != gc.shape or pc.ndim != 2:
        raise ValueError(f"contact maps must be the same (T, S) shape; got {pc.shape} and {gc.shape}")
    return pc, gc


def contact_error_masks(pred_contact: np.ndarray, true_contact: np.ndarray, scene: dict | None = None,
                        tolerance: int = DEFAULT_TOLERANCE) -> dict[str, np.ndarray]:
    """The wrong sensor-frames of one episode, by kind: ``(T, S)`` bool masks.

    False positives split three ways: ``fp_timing`` (the right sensor within
    ``tolerance`` frames of a true contact: a boundary off), ``fp_wrong_sensor``
    (while another sensor is touched, within ``tolerance``: the touch seen,
    the sensor wrong) and ``fp_no_touch`` (no sensor touched near that frame);
    ``fn`` the missed sensor-frames. With ``scene`` (per scored frame, bool
    ``(T,)`` arrays ``near_miss``: inside a near-miss event, an object stopping
    1.5-5 mm short; ``touch_event``: inside a touch event, approach to
    retreat; ``distractor``: a distractor object in view, see
    :func:`episode_scene`), ``fp_no_touch`` is split again by what the scene
    held, each sensor-frame in the first that applies: ``fa_near_miss``,
    ``fa_touch_approach`` (the object of a real touch on its way in or out),
    ``fa_distractor``, ``fa_other``.
    """
    from scipy import ndimage

    pc, gc = _contact_pair(pred_contact, true_contact)
    span = np.ones((2 * tolerance + 1, 1), bool)
    near_same = ndimage.binary_dilation(gc, structure=span) if gc.any() else np.zeros_like(gc)
    near_any = np.repeat(near_same.any(axis=1, keepdims=True), gc.shape[1], axis=1)
    fp = pc & ~gc
    masks = {"fp_timing": fp & near_same, "fp_wrong_sensor": fp & ~near_same & near_any, "fp_no_touch": fp & ~near_any, "fn": gc & ~pc}
    if scene is not None:
        left = np.ones(pc.shape[0], bool)
        for key, name in zip(FALSE_ALARM_CAUSES[:3], ("near_miss", "touch_event", "distractor")):
            flag = np.asarray(scene[name], bool)
            if flag.shape != (pc.shape[0],):
                raise ValueError(f"scene[{name!r}] must be ({pc.shape[0]},) bool; got {flag.shape}")
            masks[key] = masks["fp_no_touch"] & (left & flag)[:, None]
            left &= ~flag
        masks["fa_other"] = masks["fp_no_touch"] & left[:, None]
    return masks


def contact_errors(pred_contact: np.ndarray, true_contact: np.ndarray, tolerance: int = DEFAULT_TOLERANCE,
                   scene: dict | None = None) -> dict[str, int]:
    """Where one episode's contact errors are (a diagnostic, not one of the five metrics).

    ``pred_contact``, ``true_contact``: ``(T, S)`` bool. Returns counts:
    ``segments`` (runs of true contact of one sensor) and ``segments_detected``
    (those that any predicted contact of the same sensor overlaps);
    ``tp_frames`` (sensor-frames right); the false-positive sensor-frames
    ``fp_timing``, ``fp_wrong_sensor`` and ``fp_no_touch``, and ``fn_frames``,
    as :func:`contact_error_masks` defines them; with ``scene``, also the
    ``fa_*`` split of ``fp_no_touch``.
    """
    from scipy import ndimage

    pc, gc = _contact_pair(pred_contact, true_contact)
    segments = detected = 0
    for s in range(gc.shape[1]):
        labels, n = ndimage.label(gc[:, s])
        segments += n
        detected += len(np.setdiff1d(np.unique(labels[pc[:, s]]), [0]))
    masks = contact_error_masks(pc, gc, scene, tolerance)
    counts = {("fn_frames" if name == "fn" else name): int(mask.sum()) for name, mask in masks.items()}
    return {"segments": int(segments), "segments_detected": int(detected), "tp_frames": int((pc & gc).sum()), **counts}


def contact_timing(pred_contact: np.ndarray, true_contact: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """How early or late the predicted contact begins and ends around each
    true touch of one episode (a diagnostic, not one of the five metrics).

    ``pred_contact``, ``true_contact``: ``(T, S)`` bool. For every run of
    true contact of one sensor that a predicted run of the same sensor
    overlaps, the predicted runs overlapping it are taken together, and
    returned are ``(onset_lags, offset_lags)``, frames each (int arrays, one
    entry per such touch): where that predicted contact starts minus where
    the touch starts, and where it ends minus where the touch ends, so
    negative is early and positive late. A lag can only reach as far as the
    episode's scored frames. Touches no prediction overlaps are left out
    (:func:`contact_errors` counts them).
    """
    from scipy import ndimage

    pc, gc = _contact_pair(pred_contact, true_contact)
    onsets, offsets = [], []
    for s in range(gc.shape[1]):
        if not gc[:, s].any() or not pc[:, s].any():
            continue
        true_runs, n = ndimage.label(gc[:, s])
        pred_runs, _ = ndimage.label(pc[:, s])
        for i in range(1, n + 1):
            frames = np.flatnonzero(true_runs == i)
            hit = np.setdiff1d(np.unique(pred_runs[frames]), [0])
            if not len(hit):
                continue
            covered = np.flatnonzero(np.isin(pred_runs, hit))
            onsets.append(covered[0] - frames[0])
            offsets.append(covered[-1] - frames[-1])
    return np.asarray(onsets, dtype=np.int64), np.asarray(offsets, dtype=np.int64)


def timing_summary(onset_lags, offset_lags, tolerance: int = DEFAULT_TOLERANCE, fps: float = 30.0) -> dict:
    """Medians, quartiles and shares over :func:`contact_timing`'s lags (frames):
    for onsets and offsets each, the share within ``tolerance`` frames (W-F1's
    window for onsets), the shares earlier and later than that, the median
    in milliseconds at ``fps``, and the count of each lag (``histogram``,
    lag -> touches), from which several sets' summaries pool exactly
    (:func:`lags_from_histogram`)."""
    out: dict = {"touches": len(onset_lags), "tolerance_frames": int(tolerance)}
    for name, lags in (("onset", onset_lags), ("offset", offset_lags)):
        lags = np.asarray(lags, dtype=np.float64)
        if not len(lags):
            out[name] = None
            continue
        q1, med, q3 = np.percentile(lags, [25, 50, 75])
        out[name] = {
            "median_frames": float(med), "quartiles_frames": [float(q1), float(q3)], "median_ms": float(med * 1000.0 / fps),
            "within_tolerance": float((np.abs(lags) <= tolerance).mean()),
            "early": float((lags < -tolerance).mean()), "late": float((lags > tolerance).mean()),
            "histogram": {str(int(v)): int(c) for v, c in zip(*np.unique(lags, return_counts=True))},
        }
    return out


def lags_from_histogram(histogram: dict) -> np.ndarray:
    """The lags a :func:`timing_summary` histogram counts, as an int array."""
    return np.repeat(np.array([int(k) for k in histogram], dtype=np.int64), [int(v) for v in histogram.values()])


def contact_map_shape(pred_forces: np.ndarray, true_forces: np.ndarray, taxel_sensor, threshold: float = DEFAULT_THRESHOLD,
                      num_sensors: int | None = None) -> np.ndarray:
    """How the predicted force maps compare with the true ones where there is contact (a diagnostic).

    Rows ``(pred max, true max, pred sum, true sum)`` of the per-sensor largest
    taxel magnitude and sensor signal ``g_s``, one per sensor-frame in true
    contact: ``(M, 4)``. The contact state is the largest taxel against the
    threshold, so a prediction with the right sum but spread over too many
    taxels (pred max / true max well below 1) sits near the threshold and
    flickers across it, which T-IoU and W-F1 punish and NRMSE hardly sees.
    """
    p, g = _check_forces(pred_forces, true_forces)
    pm, gm = force_magnitudes(p), force_magnitudes(g)
    p_max, g_max = sensor_max(pm, taxel_sensor, num_sensors), sensor_max(gm, taxel_sensor, num_sensors)
    p_sum, g_sum = sensor_signals(pm, taxel_sensor, num_sensors), sensor_signals(gm, taxel_sensor, num_sensors)
    on = g_max > check_threshold(threshold)
    return np.stack([p_max[on], g_max[on], p_sum[on], g_sum[on]], axis=1)


def map_shape_summary(rows: np.ndarray) -> dict[str, float | int | None]:
    """Medians over :func:`contact_map_shape` rows: ``max_ratio`` (pred / true
    largest taxel), ``sum_ratio`` (pred / true sensor signal), and the maps'
    spread, sum / max, predicted and true (how many taxels' worth of force)."""
    rows = np.asarray(rows, dtype=np.float64).reshape(-1, 4)
    if not len(rows):
        return {"sensor_frames": 0, "max_ratio": None, "sum_ratio": None, "pred_spread": None, "true_spread": None}
    pred_max, true_max, pred_sum, true_sum = rows.T
    spread = pred_max > 0  # a prediction of exactly zero has no spread
    return {
        "sensor_frames": int(len(rows)),
        "max_ratio": float(np.median(pred_max / true_max)),
        "sum_ratio": float(np.median(pred_sum / true_sum)),
        "pred_spread": float(np.median(pred_sum[spread] / pred_max[spread])) if spread.any() else None,
        "true_spread": float(np.median(true_sum / true_max)),
    }


def episode_scene(meta: dict, object_pose: np.ndarray | None, first_frame: int = 0) -> dict[str, np.ndarray] | None:
    """The ``scene`` flags of :func:`contact_error_masks` for the frames from
    ``first_frame`` on, from a synthetic episode's ``meta`` events and
    ``object_pose``; None for an episode without recorded events (an imported
    recording)."""
    events = meta.get("events")
    # an imported recording writes "events": [] and no objects: nothing is known
    # of its scene, which all-False flags would report as "none of these"
    if events is None or "frames" not in meta or meta.get("source") == "imported" or (not events and not meta.get("objects")):
        return None
    t = int(meta["frames"])
    flags = {name: np.zeros(t, bool) for name in ("near_miss", "touch_event", "distractor")}
    for event in events:
        key = "near_miss" if event.get("kind") == "near_miss" else "touch_event"
        flags[key][max(0, int(event["start"])) : int(event["end"]) + 1] = True
    names = [o.get("name", "") for o in meta.get("objects", [])]
    if object_pose is not None and names:
        for i, name in enumerate(names):
            if name.startswith("distractor_") and i < object_pose.shape[1]:
                flags["distractor"] |= ~np.isnan(object_pose[:, i, 0])
    return {name: flag[first_frame:] for name, flag in flags.items()}


class MetricAccumulator:
    """Accumulate the five section-7 metrics over a split, one episode at a time.

    Parameters
    ----------
    taxel_sensor : (N,) int array, taxel -> sensor index.
    threshold : contact threshold in newtons (strict ``>``), default 0.05.
    window : odd moving-average length for S-CCC, default 5.
    tolerance : W-F1 onset matching tolerance in frames (``<=``), default 3.
    num_sensors : optional S (default ``taxel_sensor.max() + 1``).
    count_initial_onset : whether contact at frame 0 is an onset (default True).

    See the module docstring for every definition. Only sums, counts,
    extrema and one float per eligible (episode, sensor) are kept.
    """

    def __init__(self, taxel_sensor, threshold: float = DEFAULT_THRESHOLD, window: int = DEFAULT_WINDOW,
                 tolerance: int = DEFAULT_TOLERANCE, num_sensors: int | None = None, count_initial_onset: bool = True):
        self.taxel_sensor, self.n_sensors = _check_taxel_sensor(taxel_sensor, None, num_sensors)
        self.n_taxels = int(self.taxel_sensor.shape[0])
        self.threshold = check_threshold(threshold)
        moving_average(np.zeros(1), window)  # validates window
        self.window = int(window)
        if tolerance < 0:
            raise ValueError("tolerance must be >= 0")
        self.tolerance = int(tolerance)
        self.count_initial_onset = bool(count_initial_onset)
        self._onehot = _one_hot(self.taxel_sensor, self.n_sensors)
        self._sensor_taxels = [np.flatnonzero(self.taxel_sensor == k) for k in range(self.n_sensors)]
        self.pred_contact_sources: set[str] = set()  # {"forces"} / {"given"} / both
        self.reset()

    def reset(self) -> None:
        s = self.n_sensors
        self.episodes = 0
        self.frames = 0
        # NRMSE (split)
        self._sq_sum = 0.0
        self._sq_n = 0
        self._m_min = math.inf
        self._m_max = -math.inf
        # S-CosSim (split)
        self._cos_sum = 0.0
        self._cos_n = 0
        # S-CCC / T-IoU items
        self._ccc_items: list[float] = []
        self._iou_items: list[float] = []
        # W-F1 (split)
        self._onsets = np.zeros(3, dtype=np.int64)  # tp, fp, fn
        self._onsets_true = 0
        self._onsets_pred = 0
        # per sensor
        self._ps_sq_sum = np.zeros(s)
        self._ps_sq_n = np.zeros(s, dtype=np.int64)
        self._ps_m_min = np.full(s, math.inf)
        self._ps_m_max = np.full(s, -math.inf)
        self._ps_cos_sum = np.zeros(s)
        self._ps_cos_n = np.zeros(s, dtype=np.int64)
        self._ps_ccc: list[list[float]] = [[] for _ in range(s)]
        self._ps_iou: list[list[float]] = [[] for _ in range(s)]
        self._ps_onsets = np.zeros((s, 3), dtype=np.int64)
        self._ps_contact_frames = np.zeros(s, dtype=np.int64)
        self.pred_contact_sources = set()

    def add_episode(self, pred_forces, true_forces, pred_contact=None) -> None:
        """Add one episode.

        ``pred_forces``, ``true_forces``: ``(T, N, 3)``. ``pred_contact``:
        optional ``(T, S)`` predicted contact states (bool, 0/1 ints, or
        probabilities thresholded at ``p > 0.5``, see
        :func:`as_contact_states`); default: thresholded predicted forces.
        """
        pred, true = _check_forces(pred_forces, true_forces)
        t, n, _ = pred.shape
        if n != self.n_taxels:
            raise ValueError(f"forces have {n} taxels, taxel_sensor has {self.n_taxels}")
        a = self._onehot
        mh, m = force_magnitudes(pred), force_magnitudes(true)
        gc = sensor_max(m, self.taxel_sensor, self.n_sensors) > self.threshold
        pc_forces = sensor_max(mh, self.taxel_sensor, self.n_sensors) > self.threshold
        if pred_contact is None:
            pc = pc_forces
            self.pred_contact_sources.add("forces")
        else:
            pc = as_contact_states(pred_contact, gc.shape)
            self.pred_contact_sources.add("given")
        self.episodes += 1
        self.frames += t
        if t == 0:
            return

        # NRMSE
        sq = (mh - m) ** 2
        self._sq_sum += float(sq.sum())
        self._sq_n += sq.size
        self._m_min = min(self._m_min, float(m.min()))
        self._m_max = max(self._m_max, float(m.max()))

        # S-CosSim
        d = np.einsum("tnk,tnk->tn", pred, true) @ a
        p2 = (mh * mh) @ a
        q2 = (m * m) @ a
        u = gc | pc
        frames = gc.any(axis=1)
        cos = _cos((d * u).sum(1), (p2 * u).sum(1), (q2 * u).sum(1))[frames]
        self._cos_sum += float(cos.sum())
        self._cos_n += int(cos.size)

        # S-CCC
        gh = moving_average(mh @ a, self.window)
        g = moving_average(m @ a, self.window)
        any_true = gc.any(axis=0)
        for k in np.flatnonzero(any_true).tolist():
            v = ccc(gh[:, k], g[:, k])
            self._ccc_items.append(v)
            self._ps_ccc[k].append(v)

        # T-IoU
        if any_true.any():
            self._iou_items.append(float((gc & pc).sum() / (gc | pc).sum()))
            inter = (gc & pc).sum(0)
            union = (gc | pc).sum(0)
            for k in np.flatnonzero(any_true).tolist():
                self._ps_iou[k].append(float(inter[k] / union[k]))

        # W-F1
        counts = _onset_counts(pc, gc, self.tolerance, self.count_initial_onset)
        self._ps_onsets += counts
        self._onsets += counts.sum(0)
        self._onsets_pred += int(counts[:, 0].sum() + counts[:, 1].sum())
        self._onsets_true += int(counts[:, 0].sum() + counts[:, 2].sum())

        # per-sensor NRMSE (taxels of s, frames where s is in true contact) and S-CosSim
        self._ps_contact_frames += gc.sum(0)
        cos_s = _cos(d, p2, q2)  # (T, S): cosine over each sensor's own taxels
        for k in range(self.n_sensors):
            fr = gc[:, k]
            if not fr.any():
                continue
            idx = self._sensor_taxels[k]
            mk = m[np.ix_(fr, idx)]
            self._ps_sq_sum[k] += float(sq[np.ix_(fr, idx)].sum())
            self._ps_sq_n[k] += mk.size
            self._ps_m_min[k] = min(self._ps_m_min[k], float(mk.min()))
            self._ps_m_max[k] = max(self._ps_m_max[k], float(mk.max()))
            self._ps_cos_sum[k] += float(cos_s[fr, k].sum())
            self._ps_cos_n[k] += int(fr.sum())

    @staticmethod
    def _nrmse(sq_sum, n, lo, hi) -> float:
        if n == 0 or not hi > lo:
            return math.nan
        return float(math.sqrt(sq_sum / n) / (hi - lo))

    @staticmethod
    def _scale(sq_sum, n, lo, hi) -> dict:
        return {"rmse_n": math.sqrt(sq_sum / n) if n else None, "nrmse_range_n": float(hi - lo) if n and hi > lo else None}

    def scale(self) -> dict:
        """What NRMSE is made of: the RMSE of |F| in newtons (``rmse_n``) and
        the range of the true |F| it is divided by (``nrmse_range_n``); None
        where there is nothing. Sets with different ranges compare by RMSE."""
        return self._scale(self._sq_sum, self._sq_n, self._m_min, self._m_max)

    def sensor_scale(self, k: int) -> dict:
        """:meth:`scale` of sensor ``k``'s NRMSE (its taxels, its true-contact frames)."""
        return self._scale(self._ps_sq_sum[k], int(self._ps_sq_n[k]), self._ps_m_min[k], self._ps_m_max[k])

    def result(self) -> dict:
        """Split-level metrics and counts.

        Keys: ``nrmse, s_cossim, s_ccc, t_iou, w_f1`` (floats, NaN where no
        item is eligible: no frames / zero range, no true-contact frame, no
        (episode, sensor) with true contact, no episode with true contact, no
        onset at all) and the counts ``frames, episodes, onsets_true,
        onsets_pred`` plus ``tp, fp, fn`` (W-F1), ``cossim_frames`` (frames
        with true contact), ``ccc_items`` ((episode, sensor) items),
        ``iou_episodes`` (episodes with true contact).
        """
        tp, fp, fn = (int(x) for x in self._onsets)
        return {
            "nrmse": self._nrmse(self._sq_sum, self._sq_n, self._m_min, self._m_max),
            "s_cossim": self._cos_sum / self._cos_n if self._cos_n else math.nan,
            "s_ccc": float(np.mean(self._ccc_items)) if self._ccc_items else math.nan,
            "t_iou": float(np.mean(self._iou_items)) if self._iou_items else math.nan,
            "w_f1": _f1(tp, fp, fn),
            "frames": int(self.frames),
            "episodes": int(self.episodes),
            "onsets_true": int(self._onsets_true),
            "onsets_pred": int(self._onsets_pred),
            "tp": tp,
            "fp": fp,
            "fn": fn,
            "cossim_frames": int(self._cos_n),
            "ccc_items": len(self._ccc_items),
            "iou_episodes": len(self._iou_items),
        }

    def per_sensor(self) -> dict[int, dict]:
        """``{sensor_index: {nrmse, s_cossim, s_ccc, t_iou, w_f1, ...counts}}``, restricted to that sensor.

        Restriction (module docstring): NRMSE and S-CosSim over the sensor's
        own taxels and the frames where it is in true contact (NRMSE's range
        over those same taxel-frames); S-CCC and T-IoU averaged over the
        episodes where it has any true contact; W-F1 pooled over episodes.
        Counts: ``contact_frames`` (true-contact frames), ``onsets_true``,
        ``onsets_pred``, ``tp, fp, fn``.
        """
        out = {}
        for k in range(self.n_sensors):
            tp, fp, fn = (int(x) for x in self._ps_onsets[k])
            out[k] = {
                "nrmse": self._nrmse(self._ps_sq_sum[k], self._ps_sq_n[k], self._ps_m_min[k], self._ps_m_max[k]),
                "s_cossim": float(self._ps_cos_sum[k] / self._ps_cos_n[k]) if self._ps_cos_n[k] else math.nan,
                "s_ccc": float(np.mean(self._ps_ccc[k])) if self._ps_ccc[k] else math.nan,
                "t_iou": float(np.mean(self._ps_iou[k])) if self._ps_iou[k] else math.nan,
                "w_f1": _f1(tp, fp, fn),
                "contact_frames": int(self._ps_contact_frames[k]),
                "onsets_true": tp + fn,
                "onsets_pred": tp + fp,
                "tp": tp,
                "fp": fp,
                "fn": fn,
            }
        return out
