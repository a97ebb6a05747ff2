"""The reflex simulator and the motion curve (mtnet/reflex.py)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mtnet.reflex import (
    DEFAULT_RESET_S,
    DEFAULT_THRESHOLD,
    MotionStream,
    ReflexConfig,
    ReflexInputError,
    ReflexStream,
    finger_max,
    motion_curve,
    simulate_reflex,
)

FPS = 10.0  # 0.1 s per frame keeps the arithmetic readable


def _events(curve, **kw):
    a = np.asarray(curve, dtype=float).reshape(-1, 1)
    return simulate_reflex(a, fps=FPS, fingers=["index"], **kw)


def test_defaults_are_the_designs():
    assert DEFAULT_THRESHOLD == 0.2 and DEFAULT_RESET_S == 0.5
    assert ReflexConfig() == ReflexConfig(0.2, 0.5)


def test_a_crossing_fires_once_with_time_finger_and_peak():
    ev = _events([0.0, 0.1, 0.3, 0.5, 0.4, 0.1, 0.0])
    assert len(ev) == 1
    e = ev[0]
    assert (e.frame, e.finger, e.finger_name) == (2, 0, "index")
    assert e.time == pytest.approx(0.2)
    assert e.force == pytest.approx(0.3) and e.peak == pytest.approx(0.5)
    assert e.to_dict()["peak"] == pytest.approx(0.5)


def test_exactly_at_the_threshold_does_not_fire():
    assert _events([0.2, 0.2, 0.2]) == []
    assert len(_events([0.2, 0.2000001])) == 1


def test_ready_again_only_after_the_reset_time_below_threshold():
    # fire at frame 1; below from frame 2 (t=0.2); ready at t >= 0.7 (frame 7)
    curve = [0, 1, 0, 0, 0, 0, 0, 1, 0]
    ev = _events(curve)
    assert [e.frame for e in ev] == [1, 7]
    # one frame earlier is still within the reset time: no second flick
    curve = [0, 1, 0, 0, 0, 0, 1, 0]
    assert [e.frame for e in _events(curve)] == [1]


def test_going_above_during_the_reset_restarts_it():
    # below 0.3 s, above again (no flick), then below: the 0.5 s count starts over
    curve = [1, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 0, 1]
    assert [e.frame for e in _events(curve)] == [0, 15]
    # the re-crossing inside the reset time does not raise the first event's peak
    assert _events([0.5, 0, 0.9])[0].peak == pytest.approx(0.5)


def test_threshold_and_reset_are_settable():
    curve = [0, 0.15, 0, 0, 0.15]
    assert _events(curve) == []
    ev = _events(curve, config=ReflexConfig(threshold=0.1, reset_s=0.2))
    assert [e.frame for e in ev] == [1, 4]
    assert [e.frame for e in _events(curve, config=ReflexConfig(threshold=0.1, reset_s=0.5))] == [1]
    with pytest.raises(ReflexInputError, match="threshold"):
        ReflexConfig(threshold=float("nan"))
    with pytest.raises(ReflexInputError, match="reset"):
        ReflexConfig(reset_s=-1)


def test_frames_without_values_change_nothing():
    nan = float("nan")
    # the first K-1 frames of a video have no prediction
    assert [e.frame for e in _events([nan, nan, 0.5, 0.0])] == [2]
    # NaN frames neither fire nor count towards the reset
    curve = [1, 0, nan, nan, nan, nan, nan, nan, 1]
    # below since t=0.1, and the NaN frames do not stop the clock: t=0.8 - 0.1 >= 0.5
    assert [e.frame for e in _events(curve)] == [0, 8]


def test_time_stamps_instead_of_a_frame_rate_and_several_fingers():
    f = np.array([[0.0, 0.0], [0.3, 0.0], [0.0, 0.25], [0.0, 0.0], [0.3, 0.0]])
    t = [0.0, 0.1, 0.2, 1.0, 1.2]
    ev = simulate_reflex(f, times=t, fingers=["index", "thumb"])
    assert [(e.finger_name, e.frame, e.time) for e in ev] == [("index", 1, 0.1), ("thumb", 2, 0.2), ("index", 4, 1.2)]


@pytest.mark.parametrize(
    "kw, match",
    [
        ({"finger_forces": np.zeros(4), "fps": 30}, r"\(T, F\)"),
        ({"finger_forces": np.zeros((3, 2)), "times": [0, 1], }, "time stamps for"),
        ({"finger_forces": np.zeros((3, 2)), "times": [0, 2, 1]}, "must not decrease"),
        ({"finger_forces": np.zeros((3, 2)), "times": [0, np.nan, 1]}, "NaN"),
        ({"finger_forces": np.zeros((3, 2))}, "frame rate"),
        ({"finger_forces": np.zeros((3, 2)), "fps": 0}, "positive"),
        ({"finger_forces": np.zeros((3, 2)), "fps": 30, "fingers": ["a"]}, "names"),
        ({"finger_forces": np.full((3, 2), np.inf), "fps": 30}, "infinite"),
        # a magnitude below 0 read as "no touch", and two fingers of one name made events no one could tell apart
        ({"finger_forces": np.array([[0.0, 0.0], [0.1, -0.3]]), "fps": 30}, r"frame 1, finger 1: a force of -0.3 N; finger forces are magnitudes"),
        ({"finger_forces": np.zeros((3, 2)), "fps": 30, "fingers": ["index", "index"]}, "finger 1 is named 'index', as finger 0 is"),
    ],
)
def test_bad_input_says_what_is_wrong(kw, match):
    with pytest.raises(ReflexInputError, match=match):
        simulate_reflex(**kw)


def test_stream_reports_events_when_they_fire_and_grows_the_peak():
    s = ReflexStream(["index", "thumb"])
    assert s.push(0.0, [0.0, 0.0]) == []
    (ev,) = s.push(0.1, [0.3, 0.0])
    assert (ev.finger_name, ev.force, ev.peak) == ("index", 0.3, 0.3)
    assert s.ready == [False, True]
    assert s.push(0.2, [0.6, 0.0]) == []
    assert ev.peak == pytest.approx(0.6) and s.events == [ev]
    with pytest.raises(ReflexInputError, match="backwards"):
        s.push(0.1, [0, 0])
    with pytest.raises(ReflexInputError, match="finger values"):
        s.push(0.3, [0, 0, 0])
    with pytest.raises(ReflexInputError, match=r"finger 1 \('thumb'\) has a force of -0.1 N"):
        s.push(0.3, [0.0, -0.1])
    s.reset()
    assert s.events == [] and s.ready == [True, True]


curves = st.lists(
    st.lists(st.one_of(st.floats(0, 1), st.just(float("nan"))), min_size=3, max_size=3), min_size=1, max_size=60
)


@settings(max_examples=60, deadline=None)
@given(curves, st.floats(0.05, 0.5), st.floats(0.0, 1.0))
def test_stream_equals_whole_sequence(rows, threshold, reset_s):
    a = np.asarray(rows)
    cfg = ReflexConfig(threshold, reset_s)
    whole = simulate_reflex(a, fps=30, config=cfg)
    s = ReflexStream(3, cfg)
    for i, row in enumerate(a):
        s.push(i / 30, row)
    assert [e.to_dict() for e in s.events] == [e.to_dict() for e in whole]
    # invariants: one flick per excursion at most, always above threshold, peak >= force
    for e in whole:
        assert e.force > threshold and e.peak >= e.force
        assert a[e.frame, e.finger] == e.force
    for f in range(3):
        frames = [e.frame for e in whole if e.finger == f]
        assert all(b - a_ >= 1 for a_, b in itertools.pairwise(frames))


# ----------------------------------------------------------------------------- finger max
def test_finger_max_from_vectors_and_magnitudes(robot_hand):
    rng = np.random.default_rng(0)
    forces = rng.normal(0, 0.1, (4, robot_hand.n_taxels, 3))
    fm = finger_max(forces, robot_hand.taxel_finger, robot_hand.n_fingers)
    assert fm.shape == (4, robot_hand.n_fingers)
    mag = np.linalg.norm(forces, axis=-1)
    for f in range(robot_hand.n_fingers):
        assert np.allclose(fm[:, f], mag[:, robot_hand.taxel_finger == f].max(axis=1))
    assert np.allclose(finger_max(mag, robot_hand.taxel_finger, robot_hand.n_fingers), fm)
    # a frame without a prediction stays without a value; a finger without taxels feels 0
    mag[1] = np.nan
    out = finger_max(mag, robot_hand.taxel_finger, robot_hand.n_fingers + 1)
    assert np.isnan(out[1]).all() and (out[[0, 2, 3], -1] == 0).all()
    with pytest.raises(ReflexInputError, match="taxels"):
        finger_max(mag[:, :10], robot_hand.taxel_finger)
    with pytest.raises(ReflexInputError, match="shape"):
        finger_max(np.zeros(5), [0, 0, 1, 1, 1])


# ----------------------------------------------------------------------------- motion curve
def test_motion_curve_is_the_mean_absolute_grey_difference():
    frames = np.zeros((3, 4, 5, 3), np.uint8)
    frames[1] = 100  # grey 100 everywhere (weights sum to 1)
    frames[2, :2] = 100  # half the image stays at 100, half drops to 0
    m = motion_curve(frames)
    assert m.shape == (3,)
    assert m[0] == 0.0
    assert m[1] == pytest.approx(100.0)
    assert m[2] == pytest.approx(50.0)
    # a pure-red change weighs 0.299
    red = np.zeros((2, 2, 2, 3), np.uint8)
    red[1, ..., 0] = 200
    assert motion_curve(red)[1] == pytest.approx(0.299 * 200)
    # float frames in [0, 1] are read as such
    assert np.allclose(motion_curve(frames.astype(np.float32) / 255.0), m)
    with pytest.raises(ReflexInputError):
        motion_curve(np.zeros((3, 4, 5)))


def test_motion_stream_equals_the_whole_curve():
    rng = np.random.default_rng(1)
    frames = rng.integers(0, 256, (6, 8, 10, 3), dtype=np.uint8)
    s = MotionStream()
    assert np.allclose([s.push(f) for f in frames], motion_curve(frames))
    s.reset()
    assert s.push(frames[3]) == 0.0
    with pytest.raises(ReflexInputError, match="one"):
        s.push(frames)
