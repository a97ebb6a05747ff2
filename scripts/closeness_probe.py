"""Do a model's frozen per-frame features already hold each sensor's gap to an object?

A linear probe: ridge regression from a checkpoint's per-frame features (the
shipped demo model by default) to every sensor's closeness
(:mod:`mtnet.data.proximity`: 1 at contact, 0 at 30 mm or more), fitted on
training episodes and scored on val episodes: mean absolute error and
correlation against the true closeness, and how well the prediction ranks
touched sensor-frames above those near a touch (an object within 30 mm, not
touching). Run on run 30 (trained without the proximity loss) and run 36
(with it), it tells whether the loss put the gap into the features or only
read out what was there. docs/model.md, "Proximity", has the result.

    python scripts/closeness_probe.py --data data/vt2k --out docs/experiments/run36/closeness_probe_run30.json
    python scripts/closeness_probe.py --checkpoint runs/prox --data data/vt2k --out docs/experiments/run36/closeness_probe_run36.json
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from mtnet.data import format as fmt
from mtnet.data.proximity import episode_closeness
from mtnet.hand.kinematics import Kinematics
from mtnet.metrics import auroc
from mtnet.predict import Predictor, preprocess


def features_and_targets(predictor: Predictor, data: Path, episodes: list[dict], hand, kin: Kinematics):
    feats, targets, touched = [], [], []
    for e in tqdm(episodes, desc="features", unit="ep"):
        ep = fmt.read_episode(data / e["file"], fmt.hand_sizes(hand))
        with torch.no_grad():
            feats.append(predictor.features(preprocess(ep.frames, predictor.height, predictor.width)).numpy())
        targets.append(episode_closeness(kin, ep))
        touched.append(ep.contact)
    return np.concatenate(feats), np.concatenate(targets), np.concatenate(touched)


def ridge(x: np.ndarray, y: np.ndarray, alpha: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Weights of y ~ standardised x (closed form), with the standardisation."""
    mean, std = x.mean(0), x.std(0) + 1e-6
    z = np.concatenate([(x - mean) / std, np.ones((len(x), 1))], axis=1)
    gram = z.T @ z + alpha * np.eye(z.shape[1])
    gram[-1, -1] -= alpha  # the intercept is not shrunk
    return np.linalg.solve(gram, z.T @ y), mean, std


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--checkpoint", default=None, help="run directory (default: the shipped demo model)")
    ap.add_argument("--data", required=True, type=Path)
    ap.add_argument("--train-episodes", type=int, default=300)
    ap.add_argument("--val-episodes", type=int, default=100)
    ap.add_argument("--alpha", type=float, default=10.0, help="ridge penalty on the standardised features")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)

    manifest, hand = fmt.read_manifest(args.data), fmt.load_hand(args.data)
    predictor = Predictor(args.checkpoint, hand=hand)
    kin = Kinematics(hand)
    split = {s: [e for e in manifest["episodes"] if e["split"] == s] for s in ("train", "val")}
    x_tr, y_tr, _ = features_and_targets(predictor, args.data, split["train"][: args.train_episodes], hand, kin)
    x_va, y_va, touched = features_and_targets(predictor, args.data, split["val"][: args.val_episodes], hand, kin)
    w, mean, std = ridge(x_tr, y_tr, args.alpha)
    pred = np.clip(np.concatenate([(x_va - mean) / std, np.ones((len(x_va), 1))], axis=1) @ w, 0.0, 1.0)
    near = ~touched & (y_va > 0)
    hard = touched | near
    result = {
        "checkpoint": args.checkpoint or "shipped demo model",
        "data": str(args.data),
        "train_frames": int(len(x_tr)),
        "val_frames": int(len(x_va)),
        "features": int(x_tr.shape[1]),
        "alpha": args.alpha,
        "val_mae": float(np.abs(pred - y_va).mean()),
        "val_pearson": float(np.corrcoef(pred.ravel(), y_va.ravel())[0, 1]),
        "val_pearson_near_only": float(np.corrcoef(pred[near], y_va[near])[0, 1]),
        "val_auroc_touch_vs_near": auroc(pred[hard], touched[hard]),
        "near_sensor_frames": int(near.sum()),
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1))
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
