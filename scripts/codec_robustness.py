"""What the codecs the product feeds the model cost it: H.264 uploads and the live page's JPEGs.

The datasets' frames are lossless; what reaches the model in the product is
not. A video upload is H.264 or the like, decoded by the server; the live
page sends each webcam frame as a JPEG at quality 0.8 (`webui/live.js`). This
sends every episode's frames through a codec and back and predicts each
version with the same model:

* ``h264_crfN``: libx264, yuv420p, constant rate factor N, written by
  :func:`mtnet.data.preview.write_mp4` (the sample clips are CRF 23) and read
  back by :func:`mtnet.video.decode_video`, the server's reader;
* ``jpeg_q80``: OpenCV's JPEG at quality 80, as the live page's 0.8.

Reported per codec: the five metrics as `mtnet eval` takes them, the mean
absolute pixel change the codec made, and the share of sensor-frames whose
predicted contact state differs from the one predicted on the lossless frames.

    python scripts/codec_robustness.py --data data/vt_s4242 \\
        --json docs/experiments/codecs/run37_vt_s4242.json
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

CODECS = ("lossless", "h264_crf18", "h264_crf23", "h264_crf28", "jpeg_q80")


def roundtrip(frames: np.ndarray, codec: str, workdir: Path) -> np.ndarray:
    """``frames`` (T, H, W, 3) RGB uint8 encoded with ``codec`` and decoded again."""
    import cv2

    if codec == "lossless":
        return frames
    if codec.startswith("h264_crf"):
        from mtnet.data.preview import write_mp4
        from mtnet.video import decode_video

        path = workdir / "clip.mp4"
        write_mp4(path, frames, crf=int(codec.removeprefix("h264_crf")))
        out = decode_video(path)["frames"]
        if out.shape != frames.shape:
            raise RuntimeError(f"{codec}: {frames.shape} frames came back as {out.shape}")
        return out
    if codec.startswith("jpeg_q"):
        quality = [cv2.IMWRITE_JPEG_QUALITY, int(codec.removeprefix("jpeg_q"))]
        return np.stack([cv2.imdecode(cv2.imencode(".jpg", f[..., ::-1], quality)[1], cv2.IMREAD_COLOR)[..., ::-1] for f in frames])
    raise ValueError(f"unknown codec {codec!r}; known: {', '.join(CODECS)}")


def robustness(checkpoint, datasets: list[Path], codecs=CODECS, progress: bool = True) -> dict:
    from tqdm import tqdm

    from mtnet.data import format as fmt
    from mtnet.metrics import DEFAULT_THRESHOLD, MetricAccumulator, sensor_contact
    from mtnet.predict import Predictor

    if codecs[0] != "lossless":
        raise ValueError("the first codec must be 'lossless': the others are compared with it")
    predictor = None
    acc: dict[str, MetricAccumulator] = {}
    changed = {c: [0, 0] for c in codecs}  # sensor-frames whose predicted state differs from lossless's, of all
    pixel_error = {c: [0.0, 0] for c in codecs}
    sets = []
    with tempfile.TemporaryDirectory() as tmp:
        for data in datasets:
            manifest, hand = fmt.read_manifest(data), fmt.load_hand(data)
            if predictor is None:
                predictor = Predictor(checkpoint, hand=hand)
                acc = {c: MetricAccumulator(hand.taxel_sensor, threshold=DEFAULT_THRESHOLD) for c in codecs}
            k = predictor.k
            episodes = manifest["episodes"]
            sets.append({"data": str(data), "episodes": len(episodes)})
            for e in tqdm(episodes, desc=data.name, unit="ep", disable=not progress):
                ep = fmt.read_episode(data / e["file"], fmt.hand_sizes(hand))
                if ep.n_frames < k:
                    continue
                true = ep.forces[k - 1 :]
                reference = None
                for codec in codecs:
                    frames = roundtrip(ep.frames, codec, Path(tmp))
                    pixel_error[codec][0] += float(np.abs(frames.astype(np.int16) - ep.frames).sum())
                    pixel_error[codec][1] += frames.size
                    pred = predictor.predict_video(frames)
                    acc[codec].add_episode(pred.forces, true)
                    state = sensor_contact(pred.forces, hand.taxel_sensor, DEFAULT_THRESHOLD, hand.n_sensors)
                    reference = state if reference is None else reference
                    changed[codec][0] += int((state != reference).sum())
                    changed[codec][1] += state.size
    rows = []
    for codec in codecs:
        r = acc[codec].result()
        rows.append({
            "codec": codec,
            **{m: r[m] for m in ("nrmse", "s_cossim", "s_ccc", "t_iou", "w_f1")},
            "mean_abs_pixel_change": pixel_error[codec][0] / max(pixel_error[codec][1], 1),
            "contact_states_changed": changed[codec][0] / max(changed[codec][1], 1),
        })
    return {"checkpoint": str(checkpoint) if checkpoint else "shipped demo model", "sets": sets, "codecs": rows}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", action="append", type=Path, required=True, help="a dataset; repeat to pool several (every split)")
    ap.add_argument("--checkpoint", type=Path, default=None, help="a run directory [default: the shipped demo model]")
    ap.add_argument("--codec", action="append", default=None, choices=CODECS[1:], help="the codecs to try (repeatable; default: all)")
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--quiet", action="store_true")
    args = ap.parse_args(sys.argv[1:] if argv is None else argv)
    from mtnet.checkpoint import CheckpointError
    from mtnet.data.format import DatasetFormatError

    try:
        result = robustness(args.checkpoint, args.data, ("lossless", *(args.codec or CODECS[1:])), progress=not args.quiet)
    except (DatasetFormatError, CheckpointError) as e:
        raise SystemExit(f"error: {e}") from None
    print(f"{sum(s['episodes'] for s in result['sets'])} episodes:")
    for r in result["codecs"]:
        print(f"  {r['codec']:<11} T-IoU {r['t_iou']:.3f}  W-F1 {r['w_f1']:.3f}  S-CCC {r['s_ccc']:.3f}  NRMSE {r['nrmse']:.4f}"
              f"  pixels changed by {r['mean_abs_pixel_change']:.2f} (of 255)  contact states changed {100 * r['contact_states_changed']:.2f} %")
    if args.json:
        from mtnet.io import atomic_write_text

        atomic_write_text(args.json, json.dumps(result, indent=1))  # makes the folder; never half-written
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
