"""MTNet inference and training cost on this machine.

Measured side by side in one run, on the same loaded model:

* one window of K frames (the REST endpoint's work), median and p99;
* one new frame pushed to the streaming predictor (the live stream's work),
  which re-encodes only that frame; the ratio of the two;
* one window of a client that slides it a frame at a time (what a REST
  client of a camera sends), with the predictor's frame-feature cache, which
  encodes only the frame it has not seen, against the same windows without it;
* a whole video predicted in batches (frames per second);
* the model's FLOPs per window and per streamed frame (counted by
  ``torch.utils.flop_counter``) against the machine's measured float32
  matrix-multiply peak, so the latencies can be read as a share of what the
  cores could do;
* with ``--data``, the training step of the shipped model's command
  (``benchmarks/bench_train.py``'s, touch maps included), and from it the
  time of one epoch (every train window once);
* what the encoder's first stage costs, timed call by call in turn with the
  model itself: a model of the same config with the other choice of first
  stage (without the full-resolution stage, or with one) and, when a stage
  has more than one block, with one block per stage (what the depth costs);
* fast inference (``Predictor(fast=True)``: the frame encoder compiled,
  bfloat16 where the CPU has it), its window and streamed frame timed
  against the eager ones in alternating blocks, its compile time, and with ``--data`` what it
  changes in the metrics: a few test episodes streamed frame by frame
  through both predictors.

Goal (issue 3): a window in <= 10 ms, so a 30 Hz camera has >= 3x headroom.
"""

from __future__ import annotations

import copy
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from benchmarks import Result, cores, load, machine, median, now

GOAL_WINDOW_MS = 10.0
CAMERA_HZ = 30.0


def _percentile(values, q: float) -> float:
    return float(np.percentile(np.asarray(values), q))


def matmul_peak(n: int = 1024, repeats: int = 20) -> float:
    """Float32 GFLOP/s of an n x n matrix product, best of ``repeats``."""
    a, b = torch.randn(n, n), torch.randn(n, n)
    for _ in range(3):
        a @ b
    best = 0.0
    for _ in range(repeats):
        t0 = time.perf_counter()
        a @ b
        best = max(best, 2 * n**3 / (time.perf_counter() - t0) / 1e9)
    return best


def count_flops(fn) -> int:
    from torch.utils.flop_counter import FlopCounterMode

    with FlopCounterMode(display=False) as counter:
        fn()
    return counter.get_total_flops()


def _predictor(checkpoint: str | None, tmp: Path):
    """The shipped demo model (or ``checkpoint``); an untrained model of the
    demo preset's size when neither exists: the cost does not depend on the
    weights."""
    from mtnet.predict import Predictor, demo_checkpoint

    if checkpoint is None:
        try:
            checkpoint = str(demo_checkpoint())
        except FileNotFoundError:
            from mtnet.checkpoint import save_checkpoint
            from mtnet.hand.robot import default_robot_hand
            from mtnet.models.mtnet import MTNet
            from mtnet.train import preset

            cfg = preset("demo")
            hand = default_robot_hand()
            torch.manual_seed(0)
            save_checkpoint(tmp / "untrained", MTNet(hand, cfg.model), hand, cfg.to_dict())
            checkpoint = str(tmp / "untrained")
    root = Path(__file__).resolve().parent.parent  # named as in the repository, not by this machine's absolute path
    shown = Path(checkpoint).resolve()
    return Predictor(checkpoint), str(shown.relative_to(root) if shown.is_relative_to(root) else checkpoint)


def _timed_in_turn(fns: dict, repeats: int, warmup: int = 5) -> dict[str, list[float]]:
    """Time each function once per round, in turn, so load changes on a shared
    machine hit every variant alike."""
    for _ in range(warmup):
        for fn in fns.values():
            fn()
    times: dict[str, list[float]] = {name: [] for name in fns}
    for _ in range(repeats):
        for name, fn in fns.items():
            t0 = time.perf_counter()
            fn()
            times[name].append(time.perf_counter() - t0)
    return times


def _timed_in_blocks(fns: dict, repeats: int, block: int = 20, warmup: int = 3) -> dict[str, list[float]]:
    """Time each function in blocks of ``block`` calls, the blocks in turn.

    For the fast predictor against the plain one: called alternately, call
    by call, both ran slower here (a window 31 and 17 ms against 19 and
    9-11 ms in blocks), most likely because the compiled kernels' OpenMP
    threads and PyTorch's own spin-wait against each other on 2 cores. In
    blocks each runs as it would alone, and the rounds still spread the
    machine's changing speed over both."""
    times: dict[str, list[float]] = {name: [] for name in fns}
    for _ in range(max(1, repeats // block)):
        for name, fn in fns.items():
            for _ in range(warmup):
                fn()
            for _ in range(block):
                t0 = time.perf_counter()
                fn()
                times[name].append(time.perf_counter() - t0)
    return times


def _sliding(predictor, frames: np.ndarray):
    """A call that predicts the next window of ``frames`` (one frame further
    on at each call, round and round), as a client sliding its window sends them."""
    k, n = predictor.k, len(frames) - predictor.k + 1
    step = iter(range(10**9))
    return lambda: predictor.predict_window(frames[(i := next(step) % n) : i + k])


def _with_cache(predictor, frames: int):
    """The same predictor (model, compiled graphs) with a frame-feature cache of its own."""
    from mtnet.predict import FrameFeatureCache

    cached = copy.copy(predictor)
    cached.cache = FrameFeatureCache(frames)
    return cached


def _encoder_variants(predictor) -> dict:
    """Window predictors for the encoder comparison: the model itself, the
    same config with the other choice of first stage (none if the model has
    one, one block per stage if not) and, when a stage of the model has more
    than one block, the same config with one block per stage: what the extra
    depth costs (the demo model's three stride-8 blocks against the single
    block it had before run 25, docs/model.md)."""
    import dataclasses

    from mtnet.models.mtnet import MTNet

    cfg = predictor.model.config
    counts = predictor.model.frame_encoder.blocks
    if counts[0] > 0:
        other, name = (0, *counts[1:]), "no full-resolution stage"
    else:  # the other stages as they are (a 1 here cut the model's deeper stages to one block too)
        other, name = (1, *counts[1:]), "a full-resolution first stage"
    shapes = {name: other}
    if any(c > 1 for c in counts):
        shapes["one block per stage"] = 1
    variants = {"model": predictor.model}
    variants.update({n: MTNet(predictor.hand, dataclasses.replace(cfg, blocks_per_stage=b)).eval() for n, b in shapes.items()})
    return variants


def fast_agreement(data: str, eager, fast, episodes: int = 20) -> dict:
    """Stream ``episodes`` test episodes frame by frame through both
    predictors (the live path, where fast inference applies) and score both
    against the truth: the metrics, and how many sensor contact states differ."""
    from mtnet.data import format as fmt
    from mtnet.metrics import DEFAULT_THRESHOLD, MetricAccumulator, sensor_contact

    manifest = fmt.read_manifest(data)
    hand = eager.hand
    chosen = [e for e in manifest["episodes"] if e["split"] == "test"][:episodes]
    acc = {name: MetricAccumulator(hand.taxel_sensor) for name in ("eager", "fast")}
    changed = states = 0
    largest = 0.0
    for e in chosen:
        ep = fmt.read_episode(Path(data) / e["file"], fmt.hand_sizes(hand))
        if ep.n_frames < eager.k:
            continue
        out = {}
        for name, p in (("eager", eager), ("fast", fast)):
            stream = p.stream()
            preds = [stream.push(f) for f in ep.frames][eager.k - 1 :]
            out[name] = np.stack([q.forces for q in preds])
            acc[name].add_episode(out[name], ep.forces[eager.k - 1 :])
        on = [sensor_contact(out[n], hand.taxel_sensor, DEFAULT_THRESHOLD, hand.n_sensors) for n in ("eager", "fast")]
        changed += int((on[0] != on[1]).sum())
        states += on[0].size
        largest = max(largest, float(np.abs(out["eager"] - out["fast"]).max()))
    return {"episodes": len(chosen), "eager": acc["eager"].result(), "fast": acc["fast"].result(),
            "states_changed": changed, "states": states, "largest_force_difference": largest}


def run(checkpoint: str | None = None, repeats: int = 200, video_frames: int = 300, data: str | None = None, train_steps: int = 9) -> Result:
    from mtnet.predict import Predictor, native_bfloat16

    torch.set_num_threads(cores())
    info = machine()
    date = now()
    with tempfile.TemporaryDirectory(prefix="mtnet-bench-model-") as tmp:
        predictor, used = _predictor(checkpoint, Path(tmp))
        k, h, w = predictor.k, predictor.height, predictor.width
        rng = np.random.default_rng(0)
        window = rng.integers(0, 256, (k, h, w, 3), dtype=np.uint8)
        video = rng.integers(0, 256, (video_frames, h, w, 3), dtype=np.uint8)

        stream = predictor.stream()
        for f in window:
            stream.push(f)
        frame = window[-1]
        x = torch.from_numpy(window).permute(0, 3, 1, 2).contiguous()
        # a clip longer than the cache: each window of it brings one frame the cache has not seen
        clip = rng.integers(0, 256, (400, h, w, 3), dtype=np.uint8)
        cached = _with_cache(predictor, 64)
        variants = _encoder_variants(predictor)
        # Timed call by call in turn, so that the machine's changing speed (a
        # shared host: the same call varies by up to half between minutes)
        # hits every figure of the table alike.
        print(f"[model] timing one window ({k} frames {w}x{h}), a streamed frame and the encoder variants, in turn ...", file=sys.stderr, flush=True)
        calls = {"window": lambda: predictor.predict_window(window), "stream": lambda: stream.push(frame),
                 "sliding": _sliding(predictor, clip), "sliding_cached": _sliding(cached, clip)}
        calls.update({name: (lambda m=m: m.predict(x[None])) for name, m in variants.items()})
        with torch.no_grad():
            timed = _timed_in_turn(calls, repeats)
        t_window, t_stream = timed.pop("window"), timed.pop("stream")
        t_sliding, t_sliding_cached = timed.pop("sliding"), timed.pop("sliding_cached")
        cache_stats = cached.cache.stats()
        # compiled only now: the plain figures above are timed as before
        print("[model] compiling the fast predictor's encoder ...", file=sys.stderr, flush=True)
        t0 = time.perf_counter()
        fast = Predictor(used, fast=True)
        compile_s = time.perf_counter() - t0
        fast_stream = fast.stream()
        for f in window:
            fast_stream.push(f)
        print("[model] timing the fast predictor against the plain one, in blocks ...", file=sys.stderr, flush=True)
        blocks = _timed_in_blocks({"window": lambda: predictor.predict_window(window), "window_fast": lambda: fast.predict_window(window),
                                   "stream": lambda: stream.push(frame), "stream_fast": lambda: fast_stream.push(frame),
                                   "sliding_cached": _sliding(_with_cache(predictor, 64), clip),
                                   "sliding_cached_fast": _sliding(_with_cache(fast, 64), clip)}, repeats)
        t_window_fast, t_stream_fast = blocks["window_fast"], blocks["stream_fast"]
        t_window_blocks, t_stream_blocks = blocks["window"], blocks["stream"]
        t_variants = timed
        print(f"[model] timing a {video_frames}-frame video ...", file=sys.stderr, flush=True)
        t_video = _timed_in_turn({"video": lambda: predictor.predict_video(video)}, max(3, repeats // 40), warmup=1)["video"]

        flops_variants = {name: count_flops(lambda m=m: m.predict(x[None])) for name, m in variants.items() if name != "model"}
        flops_window = count_flops(lambda: predictor.from_features(predictor.features(x)))
        flops_frame = count_flops(lambda: stream.push(frame))
        print("[model] measuring the matrix-multiply peak ...", file=sys.stderr, flush=True)
        peak = matmul_peak()

        epoch_row = agreement = None
        if data is not None:
            from benchmarks.bench_loader import training_rate
            from benchmarks.bench_train import shipped_config, shipped_dataset

            print("[model] timing the shipped model's training step ...", file=sys.stderr, flush=True)
            ds = shipped_dataset(data)
            rates, _, per_step = training_rate(ds, repeats=train_steps, steps=1)
            step_s = per_step / median(rates)
            preset_steps = shipped_config().steps
            epoch_s = len(ds) / per_step * step_s
            epoch_row = ["training epoch (the shipped model's command, `--preset demo --ablate no_distribution`; every train window once)",
                         f"{epoch_s / 60:.1f} min ({len(ds):,} windows, {per_step} a step, {step_s:.3f} s a step, median of {train_steps}); the preset's {preset_steps:,} steps: {preset_steps * step_s / 60:.1f} min"]
            del ds
            print("[model] streaming test episodes through the eager and the fast predictor ...", file=sys.stderr, flush=True)
            agreement = fast_agreement(data, predictor, fast)
    info["load_after"] = load()

    win_ms, stream_ms = 1000 * median(t_window), 1000 * median(t_stream)
    video_fps = video_frames / median(t_video)
    headroom = (1000.0 / CAMERA_HZ) / win_ms
    verdict = "meets" if win_ms <= GOAL_WINDOW_MS else "MISSES"

    def share(flops: int, seconds: float) -> str:
        return f"{flops / seconds / 1e9:.1f} GFLOP/s = {100 * flops / seconds / 1e9 / peak:.0f} % of peak"

    rows = [
        ["model", f"`{used}`: K={k}, {w}x{h} frames, {sum(p.numel() for p in predictor.model.parameters()):,} parameters"],
        ["one window (predict_window, K frames)", f"median {win_ms:.2f} ms, p99 {1000 * _percentile(t_window, 99):.2f} ms; {verdict} the goal of <= {GOAL_WINDOW_MS:.0f} ms; {headroom:.1f}x headroom at {CAMERA_HZ:.0f} Hz"],
        ["one streamed frame (StreamingPredictor.push)", f"median {stream_ms:.2f} ms, p99 {1000 * _percentile(t_stream, 99):.2f} ms"],
        ["ratio window / streamed frame", f"{win_ms / stream_ms:.1f}x"],
        ["one window of a client sliding it a frame a request (predict_window), with the frame-feature cache / without",
         f"median {1000 * median(t_sliding_cached):.2f} / {1000 * median(t_sliding):.2f} ms, p99 {1000 * _percentile(t_sliding_cached, 99):.2f} / "
         f"{1000 * _percentile(t_sliding, 99):.2f} ms: {median(t_sliding) / median(t_sliding_cached):.1f}x faster with the cache; "
         f"{'meets' if 1000 * median(t_sliding_cached) <= GOAL_WINDOW_MS else 'misses'} {GOAL_WINDOW_MS:.0f} ms with the cache "
         f"({cache_stats['hits']:,} of {cache_stats['hits'] + cache_stats['misses']:,} frames found in it)"],
        [f"batched video ({video_frames} frames, predict_video)", f"{video_fps:.0f} frames/s ({video_fps / CAMERA_HZ:.0f}x real time at {CAMERA_HZ:.0f} Hz)"],
        ["FLOPs per window / per streamed frame", f"{flops_window / 1e6:.1f} MFLOP / {flops_frame / 1e6:.1f} MFLOP"],
        ["measured float32 matmul peak (1024x1024)", f"{peak:.1f} GFLOP/s"],
        ["achieved: window / streamed frame / video", f"{share(flops_window, median(t_window))}; {share(flops_frame, median(t_stream))}; {share(flops_frame * video_frames, median(t_video))}"],
    ]
    fast_ms, fast_stream_ms = 1000 * median(t_window_fast), 1000 * median(t_stream_fast)
    plain_ms, plain_stream_ms = 1000 * median(t_window_blocks), 1000 * median(t_stream_blocks)
    fast_verdict = "meets" if fast_ms <= GOAL_WINDOW_MS else "MISSES"
    precision = "bfloat16" if native_bfloat16() else "float32 (no native bfloat16 on this CPU)"
    rows += [
        [f"one window, fast inference (encoder compiled, {precision})", f"median {fast_ms:.2f} ms, p99 {1000 * _percentile(t_window_fast, 99):.2f} ms, against {plain_ms:.2f} ms plain in the same blocks: {plain_ms / fast_ms:.2f}x faster; {fast_verdict} the goal of <= {GOAL_WINDOW_MS:.0f} ms; {(1000.0 / CAMERA_HZ) / fast_ms:.1f}x headroom at {CAMERA_HZ:.0f} Hz"],
        ["one streamed frame, fast inference", f"median {fast_stream_ms:.2f} ms, p99 {1000 * _percentile(t_stream_fast, 99):.2f} ms, against {plain_stream_ms:.2f} ms plain: {plain_stream_ms / fast_stream_ms:.2f}x faster"],
        ["one window of a sliding client with the feature cache, fast inference",
         f"median {1000 * median(blocks['sliding_cached_fast']):.2f} ms, p99 {1000 * _percentile(blocks['sliding_cached_fast'], 99):.2f} ms, "
         f"against {1000 * median(blocks['sliding_cached']):.2f} ms plain with the cache in the same blocks"],
        ["fast inference: compiling at start-up (a window and a streamed frame)", f"{compile_s:.0f} s"],
    ]
    if agreement:
        a, b = agreement["eager"], agreement["fast"]
        rows.append([f"fast inference against eager, {agreement['episodes']} test episodes streamed",
                     "T-IoU {:.3f} / {:.3f}, W-F1 {:.3f} / {:.3f}, S-CCC {:.3f} / {:.3f}, NRMSE {:.4f} / {:.4f}; {:,} of {:,} sensor contact states differ; largest force difference {:.4f} N".format(
                         a["t_iou"], b["t_iou"], a["w_f1"], b["w_f1"], a["s_ccc"], b["s_ccc"], a["nrmse"], b["nrmse"],
                         agreement["states_changed"], agreement["states"], agreement["largest_force_difference"])])
    base = median(t_variants["model"])
    for name, flops in flops_variants.items():
        rows.append([f"one window (model.predict), the model / {name}",
                     f"median {1000 * base:.2f} / {1000 * median(t_variants[name]):.2f} ms: {median(t_variants[name]) / base:.2f}x the model's time ({flops / 1e6:.1f} MFLOP a window)"])
    if epoch_row:
        rows.append(epoch_row)
    notes = [
        f"{repeats} timed calls each after 5 warm-up calls (the video {max(3, repeats // 40)} after 1; fast inference in blocks of 20 calls after 3, below), all in this one run on {cores()} threads; random frames (the cost does not depend on the content).",
        "Fast inference is a second predictor of the same checkpoint (`Predictor(fast=True)`: the frame encoder compiled by torch.compile with frozen weights, under bfloat16 autocast where the CPU has native bfloat16; fusion, prior and decoder stay float32). It and the plain predictor are timed in blocks of 20 calls, the blocks in turn: called alternately call by call, both ran slower (most likely the compiled kernels' OpenMP threads and PyTorch's spin-waiting against each other on 2 cores).",
        "A sliding client's windows are those of a 400-frame random clip, each one frame on from the last; the cache holds 64 frames, so each window brings one frame it has not seen (the first, and the first after the clip starts over, bring K). Without the cache every window encodes its K frames; it is not the goal's window either way (that is one window from nothing, the row above), but what a camera's REST client costs.",
        "The window, the streamed frame and the encoder variants are timed call by call in turn, so the machine's changing speed hits them alike; the variants and the model run model.predict on a preprocessed window (predict_window adds the frame conversion); the variants are untrained, as their cost does not depend on the weights.",
    ]
    return Result("model", "MTNet inference and training cost", ["measure", "result"], rows, notes, info, date)
