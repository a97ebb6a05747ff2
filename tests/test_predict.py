"""Prediction: preprocessing, windows, whole videos, streaming, video files."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
import torch

from mtnet.checkpoint import CheckpointError, save_checkpoint
from mtnet.models.mtnet import MTNet
from mtnet.predict import FrameFeatureCache, PredictionInputError, Predictor, StreamingPredictor, predict_video_file, preprocess

torch.set_num_threads(1)  # the CPU is shared: keep the tests light

from helpers import H, K, W, tiny_config  # noqa: E402
from helpers import write_mp4 as _mp4  # noqa: E402


def _write_mp4_(path, frames, fps=30):
    return _mp4(path, frames, fps)


def _video_frames(t, h=48, w=64, seed=0):
    """(T, h, w, 3) uint8 RGB frames: a bright bar moving over a noisy background."""
    rng = np.random.default_rng(seed)
    frames = rng.integers(0, 60, (t, h, w, 3), dtype=np.uint8)
    for i in range(t):
        x = (5 * i) % (w - 10)
        frames[i, :, x : x + 10] = (220, 180, 40)
    return frames


@pytest.fixture(scope="module")
def run_dir(robot_hand, tmp_path_factory):
    """A saved tiny checkpoint whose BatchNorm statistics are not the defaults."""
    torch.manual_seed(0)
    model = MTNet(robot_hand, tiny_config())
    model.train()
    frames = torch.from_numpy(_video_frames(6 * K, h=H, w=W).transpose(0, 3, 1, 2).copy()).view(6, K, 3, H, W)
    with torch.no_grad():
        for _ in range(3):
            model(frames)  # updates the running statistics
    # make the contact head say "contact" so that decoded forces are not tiny
    with torch.no_grad():
        model.contact_head[-1].bias.add_(3.0)
    model.eval()
    run = tmp_path_factory.mktemp("predict") / "run"
    save_checkpoint(run, model, robot_hand, {"note": "predict tests"})
    return run


@pytest.fixture(scope="module")
def predictor(run_dir, robot_hand):
    return Predictor(run_dir, hand=robot_hand)


# ----------------------------------------------------------------------------- preprocess
def test_preprocess_resizes_frames_of_another_size():
    frames = _video_frames(2, h=48, w=64)
    x = preprocess(frames, H, W)
    assert x.dtype == torch.uint8 and x.shape == (2, 3, H, W)
    # area interpolation at an exact 2x reduction is the mean of each 2x2 block
    blocks = frames.reshape(2, H, 2, W, 2, 3).astype(np.float64).mean(axis=(2, 4))
    got = x.numpy().transpose(0, 2, 3, 1).astype(np.float64)
    assert np.abs(got - blocks).max() <= 1.0
    # frames smaller than the model's are enlarged as a decoded video's are (linear), so a clip predicts
    # the same from its file and from its frames: they were enlarged with area interpolation here
    small = _video_frames(2, h=12, w=16)
    want = np.stack([cv2.resize(f, (W, H), interpolation=cv2.INTER_LINEAR) for f in small])
    assert np.array_equal(preprocess(small, H, W).numpy().transpose(0, 2, 3, 1), want)


def test_preprocess_keeps_the_right_size_untouched_and_goes_channels_first():
    frames = _video_frames(3, h=H, w=W)
    x = preprocess(frames, H, W)
    assert np.array_equal(x.numpy(), frames.transpose(0, 3, 1, 2))


def test_preprocess_single_frame():
    frame = _video_frames(1, h=H, w=W)[0]
    x = preprocess(frame, H, W)
    assert x.shape == (1, 3, H, W)
    assert np.array_equal(x[0].numpy(), frame.transpose(2, 0, 1))


def test_preprocess_bgr_reverses_channels():
    frames = _video_frames(2, h=H, w=W)
    bgr = frames[..., ::-1].copy()
    x = preprocess(bgr, H, W, bgr=True)
    assert np.array_equal(x.numpy(), frames.transpose(0, 3, 1, 2))
    assert np.array_equal(x[:, 0].numpy(), bgr[..., 2])
    # and with resizing, the same as converting first
    big = _video_frames(2, h=48, w=64)
    assert torch.equal(preprocess(big[..., ::-1], H, W, bgr=True), preprocess(big, H, W))
    # without bgr=True the channels are taken as they come
    assert not torch.equal(preprocess(bgr, H, W), x)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_preprocess_float_frames_in_unit_range(dtype):
    a = np.zeros((1, H, W, 3), dtype=dtype)
    a[0, 0, 0] = (0.0, 1.0, 0.5)
    a[0, 0, 1] = (0.2, 0.999, 1e-3)
    x = preprocess(a, H, W)
    assert x.dtype == torch.uint8
    assert x[0, :, 0, 0].tolist() == [0, 255, 128]  # round(0.5 * 255) = 128 (127.5 rounds up)
    assert x[0, :, 0, 1].tolist() == [51, 255, 0]
    # the same image as uint8 gives the same input
    u8 = np.round(np.asarray(a, np.float64) * 255).astype(np.uint8)
    assert torch.equal(preprocess(u8, H, W), x)


def _preprocess_at_once(a, height, width, bgr=False):
    """The conversion as it was, the whole array at once (the reference)."""
    from mtnet.video import resize_frame

    if a.dtype != np.uint8:
        a = (np.clip(a, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
    if bgr:
        a = a[..., ::-1]
    if a.shape[1:3] != (height, width):
        a = np.stack([resize_frame(f, (width, height)) for f in a])
    return torch.from_numpy(np.ascontiguousarray(a.transpose(0, 3, 1, 2)))


@pytest.mark.parametrize("dtype", [np.float16, np.float32, np.float64, np.uint8])
@pytest.mark.parametrize("bgr", [False, True])
@pytest.mark.parametrize("size", [(H, W), (2 * H + 3, 2 * W + 1), (H // 2, W // 2)])
def test_preprocess_a_chunk_at_a_time_gives_what_the_whole_array_at_once_gave(monkeypatch, dtype, bgr, size):
    """Float frames are converted (and any frames resized) a few frames at a
    time; the result is the whole-array conversion's, bit for bit."""
    import mtnet.predict

    rng = np.random.default_rng(3)
    a = rng.uniform(-1e-3, 1 + 1e-3, (11, *size, 3))  # the edges, and just past them (clipped)
    a[0, 0, :4, 0] = (0.0, 1.0, 0.5, 127.5 / 255)
    a = (a * 255).astype(np.uint8) if dtype == np.uint8 else a.astype(dtype)
    want = _preprocess_at_once(a, H, W, bgr)
    monkeypatch.setattr(mtnet.predict, "PREPROCESS_CHUNK_BYTES", 3 * a[0].nbytes + 1)  # 4 chunks: 3 + 3 + 3 + 2 frames
    assert torch.equal(preprocess(a, H, W, bgr=bgr), want)
    monkeypatch.setattr(mtnet.predict, "PREPROCESS_CHUNK_BYTES", 1)  # a frame at a time
    assert torch.equal(preprocess(a, H, W, bgr=bgr), want)


def test_preprocess_of_a_float_video_holds_no_float_copy_of_it():
    """Converting a float64 video at once took a float copy as large as the
    video (numpy reuses it for the rest); a chunk at a time, the peak is the
    uint8 result and one chunk's temporaries, well under half the video."""
    import tracemalloc

    a = np.random.default_rng(0).random((240, 120, 160, 3))  # 111 MB of float64, at the model's size: no resize
    tracemalloc.start()
    try:
        x = preprocess(a, 120, 160)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert x.shape == (240, 3, 120, 160)
    assert peak < a.nbytes / 2, f"peak {peak / 1e6:.0f} MB converting {a.nbytes / 1e6:.0f} MB"


@pytest.mark.parametrize(
    "shape",
    [(H, W), (2, H, W, 4), (2, H, W, 1), (2, 3, H, W), (0, H, W, 3), (1, 2, H, W, 3), (3,)],
)
def test_preprocess_refuses_wrong_shapes(shape):
    with pytest.raises(PredictionInputError):
        preprocess(np.zeros(shape, np.uint8), H, W)


def test_preprocess_refuses_floats_outside_the_unit_range_and_names_the_shape_given():
    a = np.full((2, H, W, 3), 0.5, np.float32)
    a[1, 0, 0] = 255.0  # 0-255 values as floats: clipped, the frame would be white
    with pytest.raises(PredictionInputError, match=r"span 0.5 to 255 \(values of 0-255\? divide them by 255"):
        preprocess(a, H, W)
    a[1, 0, 0] = -0.2
    with pytest.raises(PredictionInputError, match=r"must lie in \[0, 1\]; these span -0.2 to 0.5$"):
        preprocess(a, H, W)
    a[1, 0, 0] = 1.0005  # a rounding's slack is clipped, not refused
    assert preprocess(a, H, W)[1, :, 0, 0].tolist() == [255, 255, 255]
    with pytest.raises(PredictionInputError, match=r"got \(5, 120, 160\)"):  # grey frames: the shape as given
        preprocess(np.zeros((5, 120, 160), np.uint8), H, W)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_preprocess_refuses_nan_and_infinite_floats(bad):
    a = np.full((2, H, W, 3), 0.5, np.float32)
    a[1, 3, 4, 2] = bad
    with pytest.raises(PredictionInputError, match="NaN or infinite"):
        preprocess(a, H, W)


@pytest.mark.parametrize("dtype", [np.int64, np.uint16, bool])
def test_preprocess_refuses_other_dtypes(dtype):
    with pytest.raises(PredictionInputError, match="uint8 or float"):
        preprocess(np.zeros((1, H, W, 3), dtype), H, W)


# ----------------------------------------------------------------------------- Predictor
def test_predictor_reads_its_geometry_from_the_checkpoint(predictor, robot_hand):
    assert (predictor.k, predictor.height, predictor.width) == (K, H, W)
    assert predictor.hand.identity() == robot_hand.identity()
    assert not predictor.model.training


def test_predictor_refuses_another_hand(run_dir, robot_hand):
    d = robot_hand.to_dict()
    d["name"] = "renamed-hand"
    from mtnet.hand.description import HandDescription

    with pytest.raises(CheckpointError, match="renamed-hand"):
        Predictor(run_dir, hand=HandDescription.from_dict(d))


@pytest.mark.parametrize("t", [K - 1, K + 1, 1])
def test_predict_window_refuses_the_wrong_frame_count(predictor, t):
    with pytest.raises(PredictionInputError, match=f"a window is {K} frames"):
        predictor.predict_window(_video_frames(t))


def test_predict_window_matches_the_model(predictor, robot_hand):
    frames = _video_frames(K)
    pred = predictor.predict_window(frames)
    n, s = robot_hand.n_taxels, robot_hand.n_sensors
    assert pred.forces.shape == (1, n, 3) and pred.contact_prob.shape == (1, s)
    assert pred.magnitude.shape == (1, n)
    # the whole-window path of the model (every frame encoded inside forward)
    x = preprocess(frames, H, W)[None]
    f, p = predictor.model.predict(x)
    assert np.allclose(pred.forces, f.numpy(), atol=1e-5)
    assert np.allclose(pred.contact_prob, p.numpy(), atol=1e-6)
    assert np.abs(pred.forces).max() > 0


def test_predict_video_gives_t_minus_k_plus_1_predictions(predictor, robot_hand):
    t = 9
    frames = _video_frames(t)
    pred = predictor.predict_video(frames)
    assert pred.forces.shape == (t - K + 1, robot_hand.n_taxels, 3)
    assert pred.contact_prob.shape == (t - K + 1, robot_hand.n_sensors)
    for i in range(t - K + 1):
        w = predictor.predict_window(frames[i : i + K])
        assert np.allclose(pred.forces[i], w.forces[0], atol=1e-5)
        assert np.allclose(pred.contact_prob[i], w.contact_prob[0], atol=1e-6)
    # different windows, different predictions (the frames change)
    assert not np.allclose(pred.forces[0], pred.forces[-1])
    with pytest.raises(PredictionInputError, match=f"at least {K} frames"):
        predictor.predict_video(frames[: K - 1])


def test_predict_video_batching_does_not_change_results(predictor):
    frames = torch.from_numpy(_video_frames(7, h=H, w=W).transpose(0, 3, 1, 2).copy())
    a = predictor.features(frames, batch=64)
    b = predictor.features(frames, batch=2)
    assert torch.allclose(a, b, atol=1e-5)


def test_streaming_equals_predict_video(predictor):
    t = 8
    frames = _video_frames(t, seed=3)
    full = predictor.predict_video(frames)
    stream = predictor.stream()
    assert isinstance(stream, StreamingPredictor)
    outs = [stream.push(f) for f in frames]
    assert all(o is None for o in outs[: K - 1])
    assert all(o is not None for o in outs[K - 1 :])
    for i, o in enumerate(outs[K - 1 :]):
        assert o.forces.shape == full.forces.shape[1:]
        assert np.allclose(o.forces, full.forces[i], atol=1e-5)
        assert np.allclose(o.contact_prob, full.contact_prob[i], atol=1e-5)
    # reset starts over
    stream.reset()
    assert stream.push(frames[0]) is None
    # BGR frames give the same as RGB ones
    s2 = StreamingPredictor(predictor)
    outs2 = [s2.push(np.ascontiguousarray(f[..., ::-1]), bgr=True) for f in frames]
    assert np.allclose(outs2[-1].forces, full.forces[-1], atol=1e-5)


def _counting(predictor):
    """Record how many frames each call of the predictor's encoder gets."""
    calls, live = [], predictor.live_features
    predictor.live_features = lambda f: calls.append(len(f)) or live(f)
    return calls


def test_feature_cache_encodes_each_frame_of_sliding_windows_once(run_dir, robot_hand, predictor):
    cached = Predictor(run_dir, hand=robot_hand, feature_cache=64)
    calls = _counting(cached)
    t = K + 4
    frames = _video_frames(t, seed=7)
    video = predictor.predict_video(frames)
    for i in range(t - K + 1):  # a client sending overlapping windows, as a 30 Hz camera would
        w = cached.predict_window(frames[i : i + K])
        assert np.allclose(w.forces[0], video.forces[i], atol=1e-5)
        assert np.allclose(w.contact_prob[0], video.contact_prob[i], atol=1e-6)
    assert calls == [K] + [1] * (t - K)  # the first window whole, then one new frame each
    assert cached.cache.stats() == {"capacity": 64, "frames": t, "hits": (t - K) * (K - 1), "misses": t}
    # a batch of windows (the server's) encodes the frames it shares once, and the cached ones not at all
    x = preprocess(_video_frames(t, seed=8), H, W)
    calls.clear()
    both = cached.predict_windows(torch.stack([x[:K], x[1 : K + 1], x[:K]]))
    assert calls == [K + 1]
    assert np.allclose(both.forces[0], both.forces[2]) and not np.allclose(both.forces[0], both.forces[1])
    plain = predictor.predict_windows(torch.stack([x[:K], x[1 : K + 1]]))
    assert np.allclose(both.forces[:2], plain.forces, atol=1e-5)
    calls.clear()
    cached.predict_windows(x[None, 1 : K + 1])
    assert calls == []  # every frame seen before


def test_feature_cache_forgets_the_least_recently_used_frames():
    frames = torch.arange(6, dtype=torch.uint8).view(6, 1, 1, 1).expand(6, 3, 2, 2).contiguous()  # frame i is all i
    encoded = []

    def encode(f):
        encoded.extend(int(v) for v in f[:, 0, 0, 0])
        return f.float().flatten(1)

    cache = FrameFeatureCache(3)
    out = cache.features(frames[[0, 1, 2, 1]], encode)  # a frame twice in one call: encoded once
    assert encoded == [0, 1, 2] and out[:, 0].tolist() == [0, 1, 2, 1]
    cache.features(frames[[0]], encode)  # 0 becomes the most recent: 2 is now the oldest
    cache.features(frames[[3]], encode)
    assert len(cache) == 3 and encoded == [0, 1, 2, 3]
    cache.features(frames[[1, 0, 3]], encode)  # still there
    assert encoded == [0, 1, 2, 3]
    cache.features(frames[[2]], encode)  # forgotten, so encoded again
    assert encoded == [0, 1, 2, 3, 2]
    assert cache.stats() == {"capacity": 3, "frames": 3, "hits": 5, "misses": 5}
    # the same pixels in another shape are another frame
    assert FrameFeatureCache.key(frames[0]) != FrameFeatureCache.key(frames[0].reshape(3, 1, 4))
    with pytest.raises(ValueError, match="at least 1 frame"):
        FrameFeatureCache(0)


def test_fast_predictor_compiles_the_live_shapes_and_agrees_with_eager(run_dir, robot_hand):
    fast = Predictor(run_dir, hand=robot_hand, fast=True)
    eager = Predictor(run_dir, hand=robot_hand)
    assert fast.fast and not eager.fast
    assert sorted(fast.compiled) == [1, K]  # a streamed frame and one window
    frames = _video_frames(K + 3, h=H, w=W, seed=5)
    x = preprocess(frames, H, W)
    calls = []
    for b, fn in list(fast.compiled.items()):  # count the calls that reach each compiled graph
        fast.compiled[b] = lambda f, fn=fn, b=b: calls.append(b) or fn(f)
    # the features agree within bfloat16's precision (float32 where the CPU lacks it)
    ref = eager.features(x[:K])
    assert torch.equal(fast.features(x[:K]), ref) and calls == []  # features() is always eager
    got = fast.live_features(x[:K])
    assert calls == [K]
    assert got.dtype == torch.float32 and got.shape == ref.shape
    assert (got - ref).norm() / ref.norm() < 0.03
    # a window and the stream go through the compiled graphs and give the eager answer
    w_fast, w_eager = fast.predict_window(frames[:K]), eager.predict_window(frames[:K])
    assert np.allclose(w_fast.forces, w_eager.forces, atol=2e-3 * max(1.0, np.abs(w_eager.forces).max()))
    assert np.allclose(w_fast.contact_prob, w_eager.contact_prob, atol=0.02)
    stream = fast.stream()
    outs = [stream.push(f) for f in frames]
    assert calls.count(1) == len(frames)
    video = eager.predict_video(frames)
    assert np.allclose(outs[-1].contact_prob, video.contact_prob[-1], atol=0.02)
    # a single window of predict_windows (the server's lone request) is live too; batches are eager
    one = fast.predict_windows(x[None, :K])
    assert calls[-1] == K and np.allclose(one.forces, w_fast.forces, atol=1e-6)
    n = len(calls)
    two = fast.predict_windows(torch.stack([x[:K], x[1 : K + 1]]))
    assert len(calls) == n and np.allclose(two.forces[0], w_eager.forces[0], atol=1e-5)
    # videos run eagerly, whatever their length: exact, even in chunks of K frames
    assert np.array_equal(fast.predict_video(frames[:K]).forces, eager.predict_video(frames[:K]).forces)
    assert np.allclose(fast.predict_video(frames).forces, video.forces, atol=1e-5)
    assert len(calls) == n


def test_fast_predictor_without_a_compiler_says_so(run_dir, robot_hand, monkeypatch):
    # inductor finds its C++ compiler through $CXX; a missing one must give a clear error
    import torch._inductor.config as inductor_config

    monkeypatch.setattr(inductor_config.cpp, "cxx", ("/nonexistent/c++",))
    torch._dynamo.reset()
    with pytest.raises(RuntimeError, match="C\\+\\+ compiler") as err:
        Predictor(run_dir, hand=robot_hand, fast=True)
    assert "nonexistent" in str(err.value)  # the cause is named, not hidden
    torch._dynamo.reset()


def test_streaming_refuses_several_frames_at_once(predictor):
    with pytest.raises(PredictionInputError, match="one frame at a time"):
        predictor.stream().push(_video_frames(2))


# ----------------------------------------------------------------------------- video files
def test_predict_video_file_writes_npz(predictor, robot_hand, tmp_path):
    from mtnet.video import decode_video

    t = 10
    video = _write_mp4_(tmp_path / "clip.mp4", _video_frames(t, h=48, w=64))
    out = tmp_path / "pred.npz"
    summary = predict_video_file(predictor, video, out)
    assert summary == {"frames": t, "predicted": t - K + 1, "source_frames": t, "resampled": None, "path": str(out), "warnings": []}
    n, s, nf = robot_hand.n_taxels, robot_hand.n_sensors, robot_hand.n_fingers
    with np.load(out, allow_pickle=False) as z:
        forces, prob, contact = z["forces"], z["contact_prob"], z["contact"]
        finger_max, times, meta = z["finger_max"], z["timestamps"], json.loads(str(z["meta"]))
        predicted, source = z["predicted"], z["source_frame"]
    assert forces.shape == (t, n, 3) and forces.dtype == np.float32
    assert np.isnan(forces[: K - 1]).all() and np.isfinite(forces[K - 1 :]).all()
    assert prob.shape == (t, s) and np.isnan(prob[: K - 1]).all()
    assert contact.shape == (t, s) and contact.dtype == bool and not contact[: K - 1].any()
    assert finger_max.shape == (t, nf)
    assert np.isnan(finger_max[: K - 1]).all() and np.isfinite(finger_max[K - 1 :]).all()
    assert times.shape == (t,) and np.allclose(times, np.arange(t) / 30.0, atol=1e-6)
    assert np.array_equal(source, np.arange(t)) and np.array_equal(predicted, np.arange(t) >= K - 1)
    assert meta["frames"] == t and meta["first_predicted_frame"] == K - 1 and meta["fps"] == pytest.approx(30.0)
    assert meta["resampled"] is None and meta["checkpoint"] == str(predictor.checkpoint)
    assert meta["fingers"] == robot_hand.fingers and meta["hand_identity"] == robot_hand.identity()

    # the values: the predictions on the decoded frames, and maxima recomputed here
    expected = predictor.predict_video(decode_video(video)["frames"])
    assert np.allclose(forces[K - 1 :], expected.forces, atol=1e-5)
    assert np.allclose(prob[K - 1 :], expected.contact_prob, atol=1e-6)
    mag = np.linalg.norm(forces[K - 1 :].astype(np.float64), axis=-1)
    for f in range(nf):
        assert np.allclose(finger_max[K - 1 :, f], mag[:, robot_hand.taxel_finger == f].max(axis=1), atol=1e-5)
    for k in range(s):
        peak = mag[:, robot_hand.taxel_sensor == k].max(axis=1)
        assert np.array_equal(contact[K - 1 :, k], peak > 0.05)


def test_a_video_of_another_aspect_is_predicted_with_a_warning(predictor, tmp_path):
    """Stretched to the model's 4:3 without a word, a 16:9 or portrait video scored T-IoU 0.20 and 0.00."""
    from mtnet.predict import stretch_warning

    assert stretch_warning(640, 480, 160, 120) is None and stretch_warning(161, 120, 160, 120) is None
    video = _mp4(tmp_path / "wide.mp4", np.zeros((8, 54, 96, 3), np.uint8))
    summary = predict_video_file(predictor, video, tmp_path / "p.json")
    meta = json.loads((tmp_path / "p.json").read_text())["meta"]
    assert summary["warnings"] == meta["warnings"] and len(meta["warnings"]) == 1
    assert meta["warnings"][0].startswith(f"the frames are 96 x 54 (aspect 1.78), the model's {predictor.width} x {predictor.height} (1.33): "
                                          "they are stretched")


def test_predict_video_file_writes_json(predictor, robot_hand, tmp_path):
    t = 6
    video = _write_mp4_(tmp_path / "clip.mp4", _video_frames(t, h=48, w=64))
    out = tmp_path / "pred.json"
    predict_video_file(predictor, video, out)
    d = json.loads(out.read_text())
    assert d["meta"]["frames"] == t
    assert len(d["finger_max"]) == t and len(d["finger_max"][-1]) == robot_hand.n_fingers
    assert all(row is None for row in d["finger_max"][: K - 1])
    assert all(isinstance(v, float) for row in d["finger_max"][K - 1 :] for v in row)
    assert len(d["contact"]) == t and all(row is None for row in d["contact"][: K - 1])  # no window: no state, not "no contact"
    assert all(len(row) == robot_hand.n_sensors for row in d["contact"][K - 1 :])
    assert d["source_frame"] == list(range(t)) and d["timestamps"] == pytest.approx(np.arange(t) / 30.0, abs=1e-6)


def test_predicting_an_mpeg_ts_stream_cut_short_warns_that_frames_were_lost(run_dir, tmp_path):
    """`mtnet predict` of a .ts cut off mid-stream: the frames up to the cut are
    predicted, and a warning (on stderr and in the output's meta) says the rest is lost."""
    import os
    import subprocess
    import sys

    from helpers import write_ts

    data = write_ts(tmp_path / "whole.ts", frames=30).read_bytes()
    cut = tmp_path / "cut.ts"
    cut.write_bytes(data[: int(len(data) * 0.7)])
    out = tmp_path / "pred.json"
    res = subprocess.run([sys.executable, "-m", "mtnet.cli", "predict", str(cut), "--checkpoint", str(run_dir), "--out", str(out)],
                         capture_output=True, text=True, env={**os.environ, "PYTHONPATH": os.getcwd()})  # fmt: skip
    assert res.returncode == 0, res.stderr
    assert f"warning: {cut}: it ends inside an MPEG-TS packet" in res.stderr and "lost" in res.stderr
    meta = json.loads(out.read_text())["meta"]
    assert 0 < meta["frames"] < 30 and "cut short" in meta["warnings"][0]
    whole = tmp_path / "whole.json"
    assert predict_video_file(Predictor(run_dir), tmp_path / "whole.ts", whole)["warnings"] == []


@pytest.mark.parametrize("fps", [15, 60])
def test_predict_video_file_resamples_to_30_hz(predictor, tmp_path, fps):
    """A window spans K frames of 30 Hz, as the training data and the server's
    jobs have them: a video at another rate is resampled (nearest frame) first."""
    frames = _video_frames(14 if fps == 60 else 12, h=48, w=64)
    video = _write_mp4_(tmp_path / "clip.mp4", frames, fps=fps)
    out = tmp_path / "pred.npz"
    summary = predict_video_file(predictor, video, out)
    with np.load(out, allow_pickle=False) as z:
        got, forces, times, meta = z["source_frame"], z["forces"], z["timestamps"], json.loads(str(z["meta"]))
    if fps == 60:  # every other frame
        assert got.tolist() == list(range(0, len(frames), 2))
    else:  # each frame twice, give or take which of two equally near frames a tie picks
        assert len(got) == 2 * len(frames) - 1 and np.abs(got / 15.0 - np.arange(len(got)) / 30.0).max() <= 1 / 30.0 + 1e-9
    assert np.allclose(times, np.arange(len(got)) / 30.0) and meta["fps"] == 30.0
    assert meta["resampled"]["from_fps"] == pytest.approx(fps) and meta["resampled"]["source_frames"] == len(frames)
    assert summary["frames"] == len(got) == meta["frames"] and summary["source_frames"] == len(frames)
    from mtnet.video import decode_video

    decoded = decode_video(video)["frames"]
    assert np.allclose(forces[K - 1 :], predictor.predict_video(decoded[got]).forces, atol=1e-5)


def test_predict_video_file_keeps_every_frame_of_a_30_hz_matroska_clip(predictor, tmp_path):
    """Matroska's millisecond time stamps put a short 30 Hz clip's rate off 30 Hz by more
    than 0.01 Hz, and the last frame short of its place: it was resampled "from 30 to 30
    Hz", 20 frames to 19."""
    from helpers import write_mkv

    video = write_mkv(tmp_path / "clip.mkv", _video_frames(20, h=48, w=64))
    summary = predict_video_file(predictor, video, tmp_path / "pred.npz")
    with np.load(tmp_path / "pred.npz", allow_pickle=False) as z:
        meta = json.loads(str(z["meta"]))
        assert z["source_frame"].tolist() == list(range(20)) and meta["resampled"] is None
        assert meta["warnings"] == []  # its 33/33/34 ms steps are 30 Hz in whole milliseconds, not a variable rate
    assert summary["frames"] == 20


@pytest.mark.parametrize("rotation, quarter_turns", [(90, 1), (-90, 3), (180, 2)])
def test_a_video_with_a_display_matrix_is_decoded_as_a_player_shows_it(tmp_path, rotation, quarter_turns):
    """A phone stores a portrait video as landscape frames and a matrix saying to turn them:
    the frames were taken as stored, so the model saw the hand on its side."""
    from helpers import write_mp4

    from mtnet.video import decode_video

    stored = np.zeros((6, 48, 64, 3), np.uint8)
    stored[:, :12, :12] = 255  # a mark in the stored top-left corner
    decoded = decode_video(write_mp4(tmp_path / "phone.mp4", stored, lossless=True, rotation=rotation))
    frames = decoded["frames"]
    want = np.rot90(stored, quarter_turns, axes=(1, 2))  # counter-clockwise, as the matrix says
    assert frames.shape == want.shape and decoded["native"] == (want.shape[2], want.shape[1])
    assert np.abs(frames.astype(int) - want).max() <= 2  # lossless H.264: the mark's edge rounds a little


def test_corrupt_video_file_raises_a_clear_error(predictor, tmp_path):
    from mtnet.video import VideoError

    bad = tmp_path / "bad.mp4"
    bad.write_bytes(np.random.default_rng(0).integers(0, 256, 5000, dtype=np.uint8).tobytes())
    out = tmp_path / "pred.npz"
    with pytest.raises(VideoError, match="bad.mp4"):
        predict_video_file(predictor, bad, out)
    assert not out.exists()

    good = _write_mp4_(tmp_path / "good.mp4", _video_frames(8, h=48, w=64)).read_bytes()
    cut = tmp_path / "cut.mp4"
    cut.write_bytes(good[: len(good) // 2])
    with pytest.raises(VideoError, match="cut.mp4"):
        predict_video_file(predictor, cut, out)
    empty = tmp_path / "empty.mp4"
    empty.write_bytes(b"")
    with pytest.raises(VideoError, match="empty"):
        predict_video_file(predictor, empty, out)
    with pytest.raises(VideoError, match="not found"):
        predict_video_file(predictor, tmp_path / "missing.mp4", out)
    assert not out.exists()


def test_predict_video_file_checks_its_output_before_the_video(predictor, tmp_path):
    video = _write_mp4_(tmp_path / "v.mp4", _video_frames(K + 1, h=48, w=64))
    with pytest.raises(ValueError, match=r"pred.txt: the output is .npz .* or .json"):
        predict_video_file(predictor, video, tmp_path / "pred.txt")
    (tmp_path / "afile").write_text("x")
    # the output is refused before the (missing) video is even looked for
    with pytest.raises(ValueError, match="afile is a file, not a directory"):
        predict_video_file(predictor, tmp_path / "missing.mp4", tmp_path / "afile" / "pred.npz")
    with pytest.raises(ValueError, match="it is a directory"):
        predict_video_file(predictor, video, tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["afile", "v.mp4"]  # nothing half-written


def test_video_shorter_than_a_window(predictor, tmp_path):
    video = _write_mp4_(tmp_path / "short.mp4", _video_frames(K - 1, h=48, w=64))
    with pytest.raises(PredictionInputError, match=f"at least {K} frames"):
        predict_video_file(predictor, video, tmp_path / "pred.npz")


def test_finger_without_sensors_has_no_value_before_the_first_window(robot_hand, tmp_path):
    from mtnet.hand.description import HandDescription

    # the default hand's four fingers, but taxels on two sensors only (middle and ring carry none)
    d = robot_hand.to_dict()
    names = [s["name"] for s in d["sensors"]]
    keep = [names.index("index_distal"), names.index("thumb_distal")]
    sensor = np.asarray(d["taxels"]["sensor"])
    sel = np.flatnonzero(np.isin(sensor, keep))[::8]
    d["sensors"] = [d["sensors"][i] for i in keep]
    d["taxels"] = {k: [d["taxels"][k][i] for i in sel] for k in ("pos", "normal", "shear_u")}
    d["taxels"]["sensor"] = [keep.index(int(sensor[i])) for i in sel]
    d["taxels"]["finger"] = [d["fingers"].index(d["sensors"][s]["finger"]) for s in d["taxels"]["sensor"]]
    d["name"] = "four-fingers-two-sensors"
    hand = HandDescription.from_dict(d)
    torch.manual_seed(0)
    model = MTNet(hand, tiny_config()).eval()
    save_checkpoint(tmp_path / "run", model, hand, {})
    video = _write_mp4_(tmp_path / "clip.mp4", _video_frames(6, h=48, w=64))
    predict_video_file(Predictor(tmp_path / "run", hand=hand), video, tmp_path / "pred.npz")
    with np.load(tmp_path / "pred.npz") as z:
        finger_max = z["finger_max"]
    assert finger_max.shape == (6, 4)
    assert np.isnan(finger_max[: K - 1]).all()  # no window yet: no value for any finger
    middle = hand.fingers.index("middle")
    assert (finger_max[K - 1 :, middle] == 0).all()  # no sensors: never any force


@pytest.mark.parametrize("suffix", [".mkv", ".webm"])
def test_a_matroska_video_cut_short_is_refused(tmp_path, suffix):
    """Matroska and WebM declare no frame count, only a duration: a file cut
    short (an interrupted copy) decodes without an error up to where it ends,
    so the decoded frames' span is checked against that duration."""
    import av

    from mtnet.video import VideoError, decode_video

    path = tmp_path / f"clip{suffix}"
    frames = _video_frames(60, h=48, w=64)
    with av.open(str(path), "w") as container:
        stream = container.add_stream("libx264" if suffix == ".mkv" else "libvpx-vp9", rate=30)
        stream.width, stream.height, stream.pix_fmt = 64, 48, "yuv420p"
        for img in frames:
            for packet in stream.encode(av.VideoFrame.from_ndarray(img, format="rgb24")):
                container.mux(packet)
        for packet in stream.encode():
            container.mux(packet)
    assert len(decode_video(path)["frames"]) == 60  # whole, it decodes
    cut = tmp_path / f"cut{suffix}"
    cut.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    with pytest.raises(VideoError, match=r"of the 2.00 s its header declares; the video is truncated"):
        decode_video(cut)


def test_frames_of_different_sizes_or_none_are_named(predictor):
    window = [np.zeros((48, 64, 3), np.uint8)] * (K - 1) + [np.zeros((96, 128, 3), np.uint8)]
    with pytest.raises(PredictionInputError, match="differ in shape"):
        predictor.predict_window(window)
    with pytest.raises(PredictionInputError, match="hold no image"):
        predictor.predict_window(np.zeros((K, 0, 0, 3), np.uint8))


def test_a_tensor_that_requires_grad_is_predicted_from(predictor):
    frames = torch.from_numpy(_video_frames(K).astype(np.float32) / 255.0).requires_grad_()
    assert np.allclose(predictor.predict_window(frames).forces, predictor.predict_window(_video_frames(K)).forces, atol=1e-5)


def test_predict_windows_wants_the_uint8_that_preprocess_makes(predictor):
    x = preprocess(_video_frames(K), predictor.height, predictor.width)[None]
    predictor.predict_windows(x)
    with pytest.raises(PredictionInputError, match="must be uint8"):
        predictor.predict_windows(x.float())  # 0-255 floats would saturate the normalised input


def test_predict_windows_takes_an_array_and_refuses_none_at_all(predictor):
    """A uint8 numpy array was refused as "must be uint8 ...; got uint8", and zero windows
    were torch.cat's bare error."""
    x = preprocess(_video_frames(K), predictor.height, predictor.width)[None]
    assert np.array_equal(predictor.predict_windows(x.numpy()).forces, predictor.predict_windows(x).forces)
    with pytest.raises(PredictionInputError, match="no windows given"):
        predictor.predict_windows(x[:0])
    with pytest.raises(PredictionInputError, match="must be a tensor or array .* got list"):
        predictor.predict_windows([x])


def test_frames_given_channels_first_point_to_predict_windows(predictor):
    x = preprocess(_video_frames(K), predictor.height, predictor.width)  # (K, 3, H, W), a dataset item's frames
    with pytest.raises(PredictionInputError, match="channels first.*Predictor.predict_windows"):
        predictor.predict_window(x)


def test_frames_of_mixed_types_are_refused_as_such(predictor):
    """numpy promoted a uint8 frame beside a float one to float, and the refusal blamed the
    range: "float frames must lie in [0, 1]; these span 0.04 to 185"."""
    u8 = _video_frames(K)
    mixed = [u8[0], *(f.astype(np.float32) / 255 for f in u8[1:])]
    with pytest.raises(PredictionInputError, match=r"the frames differ in type \(float32, uint8\)"):
        predictor.predict_window(mixed)


@pytest.mark.parametrize("threads", [0, -1, 2.5, "2", True])
def test_threads_must_be_a_whole_number(run_dir, threads):
    with pytest.raises(ValueError, match="threads must be a whole number"):
        Predictor(run_dir, threads=threads)


@pytest.mark.parametrize("size", [-1, 2.5, "3", True])
def test_feature_cache_must_be_a_whole_number(run_dir, size):
    """True and 2.5 were taken, and the first window failed inside torch ("empty() takes 1
    positional argument")."""
    with pytest.raises(ValueError, match="feature_cache must be a whole number"):
        Predictor(run_dir, feature_cache=size)


def test_the_hand_may_be_given_as_its_file(run_dir, robot_hand, tmp_path):
    """A path (the CLI's --hand takes one) and a dict were an AttributeError: 'str' object has
    no attribute 'identity'."""
    assert Predictor(run_dir, hand=robot_hand.save(tmp_path / "hand.json")).hand.identity() == robot_hand.identity()
    with pytest.raises(TypeError, match="HandDescription.from_dict makes one of a dict"):
        Predictor(run_dir, hand=robot_hand.to_dict())


def test_a_model_that_predicts_nan_is_an_error_not_no_contact(run_dir):
    p = Predictor(run_dir)
    with torch.no_grad():
        next(p.model.decoder.parameters()).fill_(float("nan"))  # broken after loading, as no checkpoint can be
    with pytest.raises(RuntimeError, match="NaN or infinite"):
        p.predict_window(_video_frames(K))
