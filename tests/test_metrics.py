"""Section-7 metrics on small hand-made cases (values computed by hand here)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mtnet import metrics as M
from mtnet.metrics import MetricAccumulator

# 4 taxels, 3 sensors: taxels 0,1 -> sensor 0, taxel 2 -> sensor 1, taxel 3 -> sensor 2.
TS = np.array([0, 0, 1, 2])


def _forces_from_mags(mags, axis=0):
    """(T, N) magnitudes -> (T, N, 3) forces along one axis."""
    mags = np.asarray(mags, dtype=float)
    f = np.zeros(mags.shape + (3,))
    f[..., axis] = mags
    return f


def _random_episode(rng, t, ts=TS, p_on=0.4):
    """Sparse random forces: each sensor on for random runs; some taxels below threshold."""
    n = len(ts)
    s = ts.max() + 1
    on = np.zeros((t, s), bool)
    for k in range(s):
        state = rng.random() < 0.3
        for i in range(t):
            if rng.random() < 0.2:
                state = not state
            on[i, k] = state
    f = rng.normal(size=(t, n, 3)) * 0.3
    f *= on[:, ts][..., None]
    f += rng.normal(size=(t, n, 3)) * 0.005  # sub-threshold noise everywhere
    return f


# ----------------------------------------------------------------------------- building blocks


def test_contact_is_strictly_above_threshold_on_sensor_max():
    mags = np.array([[0.05, 0.0, 0.051, 0.0], [0.0, 0.06, 0.0, 0.0]])
    c = M.sensor_contact(_forces_from_mags(mags), TS, 0.05)
    assert c.tolist() == [[False, True, False], [True, False, False]]


@pytest.mark.parametrize("threshold", [-1.0, math.nan, math.inf])
def test_a_threshold_that_is_no_force_is_refused(threshold):
    """A negative threshold called every frame touched (T-IoU 1.0 for any prediction) and
    NaN none (T-IoU nan), unsaid."""
    f = _forces_from_mags([[0.0, 0.2, 0.0, 0.0]])
    with pytest.raises(ValueError, match="contact threshold must be a finite force >= 0 N"):
        M.t_iou(f, f, TS, threshold=threshold)
    with pytest.raises(ValueError, match="contact threshold must be a finite force >= 0 N"):
        MetricAccumulator(TS, threshold=threshold)


def test_sensor_signals_sum_over_taxels_and_empty_sensor():
    mags = np.array([[1.0, 2.0, 3.0, 4.0]])
    assert M.sensor_signals(mags, TS).tolist() == [[3.0, 3.0, 4.0]]
    # num_sensors larger than used: sensor 3 has no taxels and is never in contact
    c = M.sensor_contact(_forces_from_mags(mags), TS, num_sensors=4)
    assert c.tolist() == [[True, True, True, False]]


def test_moving_average_edge_normalised():
    y = M.moving_average(np.arange(1.0, 7.0), 5)
    # t0: mean(1,2,3); t1: mean(1..4); t2: mean(1..5); t3: mean(2..6); t4: mean(3..6); t5: mean(4,5,6)
    np.testing.assert_allclose(y, [2.0, 2.5, 3.0, 4.0, 4.5, 5.0])
    np.testing.assert_allclose(M.moving_average(np.array([0.0, 0, 5, 0, 0, 0, 0]), 5), [5 / 3, 5 / 4, 1, 1, 1, 0, 0])
    np.testing.assert_allclose(M.moving_average(np.arange(4.0), 1), np.arange(4.0))
    with pytest.raises(ValueError):
        M.moving_average(np.arange(4.0), 4)


def test_ccc_known_value():
    # x = [1,2,3], y = [2,2,4]: means 2, 8/3; var_x = 2/3, var_y = 8/9, cov = 2/3;
    # den = 2/3 + 8/9 + (2/3)^2 = 2  ->  CCC = 2 * (2/3) / 2 = 2/3
    assert M.ccc([1, 2, 3], [2, 2, 4]) == pytest.approx(2 / 3)
    assert M.ccc([1, 2, 3], [1, 2, 3]) == pytest.approx(1.0)
    assert M.ccc([1, 2, 3], [3, 2, 1]) == pytest.approx(-1.0)
    assert M.ccc([2, 2, 2], [2, 2, 2]) == 1.0  # both constant and equal
    assert M.ccc([2, 2, 2], [1, 1, 1]) == 0.0  # both constant, different


def test_onsets_and_initial_contact():
    c = np.array([1, 1, 0, 1, 0, 0, 1], bool)
    assert M.contact_onsets(c).tolist() == [0, 3, 6]
    assert M.contact_onsets(c, count_initial_onset=False).tolist() == [3, 6]


def test_onset_matching_is_optimal_not_greedy():
    # greedy by smallest |dt| would pair (3,3) first and leave 0 and 6 unmatched (1 TP);
    # the optimal matching pairs (0,3) and (3,6): 2 TP.
    assert M.match_onsets([0, 3], [3, 6], 3) == (2, 0, 0)
    assert M.match_onsets([0], [4], 3) == (0, 1, 1)
    assert M.match_onsets([5, 5], [5], 3) == (1, 1, 0)  # one to one
    assert M.match_onsets([], [1, 2], 3) == (0, 0, 2)


def test_pred_contact_forms():
    c = np.array([[True, False], [False, True]])
    assert M.as_contact_states(c, (2, 2)).tolist() == c.tolist()
    assert M.as_contact_states(c.astype(int), (2, 2)).tolist() == c.tolist()
    assert M.as_contact_states(np.array([[0.9, 0.5], [0.1, 0.51]]), (2, 2)).tolist() == c.tolist()
    with pytest.raises(ValueError):
        M.as_contact_states(np.array([[2, 0], [0, 1]]), (2, 2))
    with pytest.raises(ValueError):
        M.as_contact_states(c, (3, 2))


# ----------------------------------------------------------------------------- one episode


def _episode_a():
    """T=8: sensor 0 on at frames 1-4 (taxels 0,1), sensor 1 on at 3-6, sensor 2 never."""
    mags = np.zeros((8, 4))
    mags[1:5, 0] = [0.2, 0.5, 0.8, 0.4]
    mags[1:5, 1] = [0.1, 0.3, 0.2, 0.1]
    mags[3:7, 2] = [0.3, 0.6, 0.9, 0.2]
    f = _forces_from_mags(mags)
    f[..., 1] = 0.3 * f[..., 0]  # not axis-aligned
    return f


def _all(pred, true, **kw):
    return (
        M.nrmse(pred, true),
        M.s_cossim(pred, true, TS, **kw),
        M.s_ccc(pred, true, TS),
        M.t_iou(pred, true, TS, **kw),
        M.w_f1(pred, true, TS, **kw),
    )


def test_perfect_prediction():
    f = _episode_a()
    n, cs, cc, iou, f1 = _all(f, f)
    assert n == 0.0 and cs == pytest.approx(1.0) and cc == pytest.approx(1.0) and iou == 1.0 and f1 == 1.0
    acc = MetricAccumulator(TS)
    acc.add_episode(f, f)
    r = acc.result()
    assert r["nrmse"] == 0.0 and r["s_cossim"] == pytest.approx(1.0) and r["s_ccc"] == pytest.approx(1.0)
    assert r["t_iou"] == 1.0 and r["w_f1"] == 1.0
    assert r["frames"] == 8 and r["episodes"] == 1 and r["onsets_true"] == 2 and r["onsets_pred"] == 2


def test_all_zero_prediction():
    f = _episode_a()
    z = np.zeros_like(f)
    m = M.force_magnitudes(f)
    n, cs, cc, iou, f1 = _all(z, f)
    assert n == pytest.approx(np.sqrt(np.mean(m**2)) / (m.max() - 0.0))
    assert cs == 0.0  # prediction is all zero on every eligible frame
    assert cc == 0.0  # constant prediction vs varying truth: cov 0
    assert iou == 0.0
    assert f1 == 0.0  # 2 FN, no TP
    assert M.w_f1_counts(z, f, TS).sum(0).tolist() == [0, 0, 2]


def _shift(f, k):
    out = np.zeros_like(f)
    out[k:] = f[: len(f) - k]
    return out


def test_shifted_prediction_w_f1():
    f = np.zeros((20, 4, 3))
    f[2:6, 0, 0] = 1.0  # sensor 0 onset 2
    f[9:12, 2, 0] = 1.0  # sensor 1 onset 9
    f[13:15, 0, 0] = 1.0  # sensor 0 onset 13
    assert M.w_f1(_shift(f, 2), f, TS) == 1.0
    assert M.w_f1(_shift(f, 3), f, TS) == 1.0
    assert M.w_f1(_shift(f, 4), f, TS) == 0.0
    # W-F1 is about onsets only. T-IoU of the 2-frame shift: sensor 0 true {2..5, 13, 14} vs
    # predicted {4..7, 15, 16} -> overlap 2, union 10; sensor 1 {9..11} vs {11..13} -> 1, union 5
    assert M.t_iou(_shift(f, 2), f, TS) == pytest.approx(3 / 15)


def test_s_ccc_by_formula():
    # one sensor in contact; true g = [1..6], predicted g = 2 * true. window 5 smooths both the same way.
    true = np.zeros((6, 4, 3))
    true[:, 2, 0] = np.arange(1.0, 7.0)  # sensor 1
    pred = 2 * true
    xs = np.array([2.0, 2.5, 3.0, 4.0, 4.5, 5.0])  # moving average of 1..6 by hand
    ys = 2 * xs
    mx, my = xs.mean(), ys.mean()
    want = 2 * np.mean((xs - mx) * (ys - my)) / (xs.var() + ys.var() + (mx - my) ** 2)
    assert M.s_ccc(pred, true, TS) == pytest.approx(want)
    assert M.s_ccc_per_sensor(pred, true, TS) == {1: pytest.approx(want)}
    # window 1: the raw CCC of [1..6] and [2..12] by formula
    x = np.arange(1.0, 7.0)
    y = 2 * x
    raw = 2 * np.mean((x - x.mean()) * (y - y.mean())) / (x.var() + y.var() + (x.mean() - y.mean()) ** 2)
    assert M.s_ccc(pred, true, TS, window=1) == pytest.approx(raw)
    # ... and the known [1,2,3] vs [2,2,4] = 2/3 through the episode function
    t3 = np.zeros((3, 4, 3))
    t3[:, 3, 2] = [1, 2, 3]
    p3 = np.zeros((3, 4, 3))
    p3[:, 3, 2] = [2, 2, 4]
    assert M.s_ccc(p3, t3, TS, window=1) == pytest.approx(2 / 3)


def test_t_iou_hand_maps():
    # true: sensor 0 on at frames 0-2, sensor 1 at frame 3.
    true = np.zeros((4, 4, 3))
    true[0:3, 1, 0] = 1.0
    true[3, 2, 0] = 1.0
    # predicted map: sensor 0 on at 1-3, sensor 2 at 0 -> intersection 2, union 4 + 1 + 1 = 6
    pc = np.zeros((4, 3), bool)
    pc[1:4, 0] = True
    pc[0, 2] = True
    assert M.t_iou(np.zeros_like(true), true, TS, pred_contact=pc) == pytest.approx(2 / 6)
    # the same map given as probabilities
    assert M.t_iou(np.zeros_like(true), true, TS, pred_contact=pc * 0.9 + 0.05) == pytest.approx(1 / 3)
    assert math.isnan(M.t_iou(true, np.zeros_like(true), TS))  # no true contact: not eligible


def test_s_cossim_union_includes_predicted_only_sensor():
    true = np.zeros((3, 4, 3))
    pred = np.zeros((3, 4, 3))
    # frame 0: true sensor 0 only; predicted sensor 0 right and sensor 2 (predicted only) on.
    true[0, 0] = [1, 0, 0]
    pred[0, 0] = [1, 0, 0]
    pred[0, 3] = [0, 1, 0]  # sensor 2, in the union -> counts
    pred[0, 2] = [0.01, 0, 0]  # sensor 1 below threshold on both sides -> not in the union
    # frame 1: no true contact (predicted contact only) -> not eligible
    pred[1, 0] = [1, 1, 1]
    # frame 2: true contact, prediction zero -> 0
    true[2, 1] = [0, 0, 2]
    want = (1 / math.sqrt(2) + 0.0) / 2
    assert M.s_cossim(pred, true, TS) == pytest.approx(want)
    np.testing.assert_allclose(M.s_cossim_frames(pred, true, TS), [1 / math.sqrt(2), 0.0])
    # with an explicit predicted map that omits sensor 2, the union is sensor 0 only -> frame 0 gives 1
    pc = np.zeros((3, 3), bool)
    pc[0, 0] = True
    assert M.s_cossim(pred, true, TS, pred_contact=pc) == pytest.approx(0.5)

    acc = MetricAccumulator(TS)
    acc.add_episode(pred, true)
    assert acc.result()["s_cossim"] == pytest.approx(want)
    ps = acc.per_sensor()
    assert ps[0]["s_cossim"] == pytest.approx(0.5)  # frames 0 (cos 1) and 2 (cos 0) over sensor 0's taxels
    assert math.isnan(ps[2]["s_cossim"])  # never in true contact
    assert math.isnan(ps[1]["s_cossim"])


def test_nrmse_normaliser_over_split():
    # one taxel (sensor 0); ep1 true m = [0, 1], pred [0.5, 1]; ep2 true [0.5, 3], pred [0.5, 2]
    ts = np.array([0])
    e1t, e1p = _forces_from_mags([[0.0], [1.0]]), _forces_from_mags([[0.5], [1.0]])
    e2t, e2p = _forces_from_mags([[0.5], [3.0]]), _forces_from_mags([[0.5], [2.0]])
    acc = MetricAccumulator(ts)
    acc.add_episode(e1p, e1t)
    acc.add_episode(e2p, e2t)
    want = math.sqrt((0.25 + 0 + 0 + 1) / 4) / (3.0 - 0.0)
    assert acc.result()["nrmse"] == pytest.approx(want)
    assert M.nrmse(e1p, e1t) == pytest.approx(math.sqrt(0.125) / 1.0)
    assert M.nrmse(e2p, e2t) == pytest.approx(math.sqrt(0.5) / 2.5)
    assert want != pytest.approx((M.nrmse(e1p, e1t) + M.nrmse(e2p, e2t)) / 2)
    # per sensor: frames where sensor 0 is in true contact (m > 0.05): 3 frames, true range 3 - 0.5
    assert acc.per_sensor()[0]["nrmse"] == pytest.approx(math.sqrt(1.0 / 3) / 2.5)


# ----------------------------------------------------------------------------- accumulator


def test_accumulator_single_episode_equals_standalone():
    rng = np.random.default_rng(0)
    true = _random_episode(rng, 40)
    pred = true + rng.normal(size=true.shape) * 0.1
    acc = MetricAccumulator(TS)
    acc.add_episode(pred, true)
    r = acc.result()
    for name, v in zip(M.METRIC_NAMES, _all(pred, true)):
        assert r[name] == pytest.approx(v), name


def test_accumulator_many_episodes_equals_pooled_standalone():
    rng = np.random.default_rng(1)
    eps = []
    for t in (30, 17, 45, 8):
        true = _random_episode(rng, t)
        pred = 0.8 * true + rng.normal(size=true.shape) * 0.08
        eps.append((pred, true))
    eps.append((np.zeros((10, 4, 3)), np.zeros((10, 4, 3))))  # an episode with no contact at all
    acc = MetricAccumulator(TS)
    for p, t in eps:
        acc.add_episode(p, t)
    r = acc.result()

    allp = np.concatenate([p for p, _ in eps])
    allt = np.concatenate([t for _, t in eps])
    m, mh = M.force_magnitudes(allt), M.force_magnitudes(allp)
    assert r["nrmse"] == pytest.approx(np.sqrt(np.mean((mh - m) ** 2)) / (m.max() - m.min()))
    frames = np.concatenate([M.s_cossim_frames(p, t, TS) for p, t in eps])
    assert r["s_cossim"] == pytest.approx(frames.mean())
    assert r["cossim_frames"] == frames.size
    items = [v for p, t in eps for v in M.s_ccc_per_sensor(p, t, TS).values()]
    assert r["s_ccc"] == pytest.approx(np.mean(items)) and r["ccc_items"] == len(items)
    ious = [M.t_iou(p, t, TS) for p, t in eps]
    ious = [v for v in ious if not math.isnan(v)]
    assert r["t_iou"] == pytest.approx(np.mean(ious)) and r["iou_episodes"] == 4
    tp, fp, fn = sum(M.w_f1_counts(p, t, TS).sum(0) for p, t in eps)
    assert (r["tp"], r["fp"], r["fn"]) == (tp, fp, fn)
    assert r["w_f1"] == pytest.approx(2 * tp / (2 * tp + fp + fn))
    assert r["onsets_true"] == tp + fn and r["onsets_pred"] == tp + fp
    assert r["frames"] == sum(len(t) for _, t in eps) and r["episodes"] == 5


def test_per_sensor_equals_standalone_on_that_sensor():
    rng = np.random.default_rng(2)
    eps = []
    for t in (25, 31, 12):
        true = _random_episode(rng, t)
        pred = 0.9 * true + rng.normal(size=true.shape) * 0.06
        eps.append((pred, true))
    acc = MetricAccumulator(TS)
    for p, t in eps:
        acc.add_episode(p, t)
    ps = acc.per_sensor()
    assert sorted(ps) == [0, 1, 2]
    for k in range(3):
        idx = np.flatnonzero(TS == k)
        sub = MetricAccumulator(np.zeros(idx.size, int))
        for p, t in eps:
            sub.add_episode(p[:, idx], t[:, idx])
        rs = sub.result()
        # with a single sensor, the restricted S-CosSim / S-CCC / T-IoU / W-F1 are the split metrics
        for name in ("s_cossim", "s_ccc", "t_iou", "w_f1"):
            assert ps[k][name] == pytest.approx(rs[name], nan_ok=True), (k, name)
        # NRMSE: over sensor k's taxels, frames where k is in true contact, range over the same values
        sq, mm = [], []
        for p, t in eps:
            c = M.sensor_contact(t, TS)[:, k]
            m = M.force_magnitudes(t)[c][:, idx]
            mh = M.force_magnitudes(p)[c][:, idx]
            sq.append(((mh - m) ** 2).ravel())
            mm.append(m.ravel())
        sq, mm = np.concatenate(sq), np.concatenate(mm)
        assert ps[k]["nrmse"] == pytest.approx(np.sqrt(sq.mean()) / (mm.max() - mm.min()))
        assert ps[k]["contact_frames"] == sum(M.sensor_contact(t, TS)[:, k].sum() for _, t in eps)


def test_accumulator_with_given_contact_and_probabilities():
    rng = np.random.default_rng(3)
    true = _random_episode(rng, 30)
    pred = true + rng.normal(size=true.shape) * 0.05
    prob = rng.random((30, 3))
    a, b = MetricAccumulator(TS), MetricAccumulator(TS)
    a.add_episode(pred, true, pred_contact=prob)
    b.add_episode(pred, true, pred_contact=prob > 0.5)
    assert a.result() == b.result()
    assert a.result()["t_iou"] == pytest.approx(M.t_iou(pred, true, TS, pred_contact=prob > 0.5))
    assert a.result()["w_f1"] == pytest.approx(M.w_f1(pred, true, TS, pred_contact=prob))
    assert a.pred_contact_sources == {"given"}


def test_empty_accumulator_is_nan_with_zero_counts():
    r = MetricAccumulator(TS).result()
    assert all(math.isnan(r[k]) for k in M.METRIC_NAMES)
    assert r["frames"] == r["episodes"] == r["onsets_true"] == r["onsets_pred"] == 0


def test_shape_checks():
    acc = MetricAccumulator(TS)
    with pytest.raises(ValueError):
        acc.add_episode(np.zeros((3, 5, 3)), np.zeros((3, 5, 3)))
    with pytest.raises(ValueError):
        acc.add_episode(np.zeros((3, 4, 3)), np.zeros((4, 4, 3)))
    with pytest.raises(ValueError):
        MetricAccumulator(TS, window=4)


def test_contact_errors_sorts_false_positives_by_kind():
    from mtnet.metrics import contact_errors

    g = np.zeros((20, 3), bool)
    g[5:10, 0] = True  # one touch of sensor 0
    g[15:17, 1] = True  # a second touch, of sensor 1, never predicted
    p = np.zeros_like(g)
    p[7:12, 0] = True  # sensor 0 found, ends 2 frames late: 2 timing FPs
    p[6:8, 2] = True  # sensor 2 during sensor 0's touch: 2 wrong-sensor FPs
    p[0:2, 1] = True  # nothing touched near frames 0-1: 2 no-touch FPs
    e = contact_errors(p, g, tolerance=3)
    assert e == {"segments": 2, "segments_detected": 1, "tp_frames": 3, "fp_timing": 2,
                 "fp_wrong_sensor": 2, "fp_no_touch": 2, "fn_frames": 4}
    with pytest.raises(ValueError, match="same"):
        contact_errors(p[:, :2], g)


def test_contact_timing_on_a_hand_made_episode():
    g = np.zeros((30, 3), bool)
    g[5:10, 0] = True  # touch A of sensor 0 (frames 5-9)
    g[20:24, 0] = True  # touch B of sensor 0 (frames 20-23)
    g[12:15, 1] = True  # a touch of sensor 1, never predicted: left out
    g[25:28, 2] = True  # a touch of sensor 2
    p = np.zeros_like(g)
    p[3:12, 0] = True  # A: begins 2 early, ends 2 late
    p[21:23, 0] = True  # B: two predicted runs inside it, taken together:
    p[23, 0] = False  # ... begins 1 late, ends 1 early
    p[26, 2] = p[28, 2] = True  # sensor 2: frame 26 overlaps it (1 late, ends 1 early); frame 28 does not touch it
    p[0, 1] = True  # a false alarm away from any touch: no timing
    on, off = M.contact_timing(p, g)
    assert sorted(zip(on.tolist(), off.tolist())) == [(-2, 2), (1, -1), (1, -1)]
    # one predicted run across two touches gives each of them its ends
    p2 = np.zeros_like(g)
    p2[4:25, 0] = True
    on, off = M.contact_timing(p2, g)
    assert on.tolist() == [-1, -16] and off.tolist() == [15, 1]
    summary = M.timing_summary([-2, 1, 1, -5], [2, -1, -1, 7], tolerance=3, fps=30.0)
    assert summary["touches"] == 4 and summary["onset"]["median_frames"] == -0.5  # of -5, -2, 1, 1
    assert summary["onset"]["median_ms"] == pytest.approx(-500 / 30) and summary["onset"]["quartiles_frames"] == [-2.75, 1.0]
    assert summary["onset"]["within_tolerance"] == 0.75 and summary["onset"]["early"] == 0.25 and summary["onset"]["late"] == 0.0
    assert summary["offset"]["late"] == 0.25 and summary["offset"]["median_frames"] == 0.5
    assert summary["offset"]["median_ms"] == pytest.approx(500 / 30)
    assert summary["onset"]["histogram"] == {"-5": 1, "-2": 1, "1": 2}
    assert sorted(M.lags_from_histogram(summary["offset"]["histogram"]).tolist()) == [-1, -1, 2, 7]
    assert M.timing_summary([], [])["onset"] is None
    with pytest.raises(ValueError, match="same"):
        M.contact_timing(p[:, :2], g)


def test_auroc_on_hand_made_cases():
    assert M.auroc([0.1, 0.2, 0.8, 0.9], [0, 0, 1, 1]) == 1.0
    assert M.auroc([0.9, 0.8, 0.2, 0.1], [0, 0, 1, 1]) == 0.0
    # pairs (pos, neg): (0.8, 0.1) win, (0.8, 0.9) lose, (0.3, 0.1) win, (0.3, 0.9) lose -> 2 of 4
    assert M.auroc([0.1, 0.8, 0.3, 0.9], [0, 1, 1, 0]) == 0.5
    assert M.auroc([0.5, 0.5, 0.5], [1, 0, 0]) == 0.5  # ties count half
    assert M.auroc([0.2, 0.7, 0.4], [1, 0, 1]) == 0.0 and M.auroc([1.0, 2.0], [0, 0]) is None
    with pytest.raises(ValueError, match="differ in size"):
        M.auroc([0.1, 0.2], [1])


def test_contact_errors_split_false_alarms_once_by_what_the_scene_held():
    from mtnet.metrics import FALSE_ALARM_CAUSES, contact_error_masks, contact_errors, episode_scene

    t, s = 40, 3
    g = np.zeros((t, s), bool)
    g[20:24, 0] = True  # one real touch of sensor 0
    p = np.zeros((t, s), bool)
    p[2:4, 1] = True  # frames 2-3: inside the near miss (and a distractor in view)
    p[12, 2] = True  # frame 12: the touching object on its way in, 8 frames before contact
    p[22, 1] = True  # during the touch, wrong sensor: not a no-touch false alarm
    p[30:33, [1, 2]] = True  # frames 30-32, two sensors: a distractor alone
    p[36, 0] = True  # frame 36: nothing in the scene
    meta = {
        "frames": t + 2,
        "events": [{"kind": "near_miss", "start": 2, "end": 7}, {"kind": "touch", "start": 12, "end": 30}],
        "objects": [{"name": "cylinder"}, {"name": "distractor_box"}],
    }
    pose = np.zeros((t + 2, 2, 7), np.float32)
    pose[:, 1] = np.nan
    pose[4:7, 1] = 0.0  # the distractor in view at stored frames 4-6 and 32-35
    pose[32:36, 1] = 0.0
    scene = episode_scene(meta, pose, first_frame=2)  # scored frame 0 is stored frame 2
    assert scene["near_miss"][:6].all() and not scene["near_miss"][6:].any()
    assert scene["touch_event"][10:29].all() and not scene["touch_event"][29:].any()
    assert scene["distractor"][[2, 3, 4, 30, 31, 32, 33]].all() and not scene["distractor"][[0, 1, 5, 29, 34]].any()

    counts = contact_errors(p, g, tolerance=3, scene=scene)
    assert {k: counts[k] for k in FALSE_ALARM_CAUSES} == {"fa_near_miss": 2, "fa_touch_approach": 1, "fa_distractor": 6, "fa_other": 1}
    assert sum(counts[k] for k in FALSE_ALARM_CAUSES) == counts["fp_no_touch"] == contact_errors(p, g, tolerance=3)["fp_no_touch"]
    masks = contact_error_masks(p, g, scene, tolerance=3)
    assert masks["fa_near_miss"][2:4, 1].all() and masks["fa_other"][36, 0] and masks["fa_touch_approach"][12, 2]
    assert not (masks["fa_near_miss"] & masks["fa_distractor"]).any()  # frames 2-3 hold both: counted once, as a near miss
    assert episode_scene({"frames": 5}, None) is None  # an imported recording records no events
    with pytest.raises(ValueError, match="near_miss"):
        contact_errors(p, g, scene={**scene, "near_miss": scene["near_miss"][:5]})


def test_contact_map_shape_compares_the_largest_taxel_and_the_sum_where_there_is_contact():
    # frame 0: sensor 0 truly touched (taxels 0.4, 0.2 N), predicted spread thin (0.15, 0.15);
    # sensor 1 predicted 0.3 N but not truly touched (not a row); frame 1: sensor 2 touched
    # at 0.1 N, predicted 0 (a row with no spread)
    true = _forces_from_mags([[0.4, 0.2, 0.0, 0.0], [0.0, 0.0, 0.0, 0.1]])
    pred = _forces_from_mags([[0.15, 0.15, 0.3, 0.0], [0.0, 0.0, 0.0, 0.0]], axis=2)
    rows = M.contact_map_shape(pred, true, TS, num_sensors=3)
    assert np.allclose(rows, [[0.15, 0.4, 0.3, 0.6], [0.0, 0.1, 0.0, 0.1]])
    s = M.map_shape_summary(rows)
    assert s["sensor_frames"] == 2
    assert s["max_ratio"] == pytest.approx((0.15 / 0.4 + 0.0) / 2)  # median of two values
    assert s["sum_ratio"] == pytest.approx((0.5 + 0.0) / 2)
    assert s["pred_spread"] == pytest.approx(2.0)  # the all-zero prediction has none
    assert s["true_spread"] == pytest.approx((1.5 + 1.0) / 2)
    assert M.map_shape_summary(np.zeros((0, 4)))["max_ratio"] is None
