"""Does a longer temporal context help? A probe on a model's frozen per-frame features.

The per-frame features of a checkpoint (the shipped demo model by default) are
computed once for training and val episodes; then small contact heads, the
same for every context, are trained on them: an MLP over the last K frames'
features (K = 1, 5, 15, 30; windows padded with the first frame, the change of
the last frame appended as in the model's fusion) and a causal GRU over the
whole past. Each head is scored by T-IoU and W-F1 of its contact states on
frames K0-1 .. T-1 of the val episodes (K0 the checkpoint's window), at a few
probability thresholds, since a plain BCE head is not calibrated for the 0.5
cut. It answers whether the 5-frame window, rather than the features, caps the
contact states: docs/model.md has the result.

    python scripts/temporal_context_probe.py --data data/vt2k --train-episodes 800 --out docs/experiments/temporal_probe/temporal_probe.json
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch
from torch import nn
from tqdm import tqdm

from mtnet.data import format as fmt
from mtnet.metrics import MetricAccumulator, sensor_contact
from mtnet.predict import Predictor, preprocess

THRESHOLDS = (0.1, 0.2, 0.3, 0.5)


def episode_features(predictor: Predictor, data: Path, episodes: list[dict], hand) -> list[tuple[np.ndarray, np.ndarray]]:
    out = []
    for e in tqdm(episodes, desc="features", unit="ep"):
        ep = fmt.read_episode(data / e["file"], fmt.hand_sizes(hand))
        feats = predictor.features(preprocess(ep.frames, predictor.height, predictor.width)).numpy()
        out.append((feats, sensor_contact(ep.forces, hand.taxel_sensor, 0.05, hand.n_sensors)))
    return out


def causal_windows(f: torch.Tensor, k: int) -> torch.Tensor:
    """(T, D) -> (T, k, D): each frame's last k frames, the first frame repeated before the start."""
    padded = torch.cat([f[:1].expand(k - 1, -1), f]) if k > 1 else f
    return padded.unfold(0, k, 1).permute(0, 2, 1)


class WindowHead(nn.Module):
    def __init__(self, k: int, d: int, s: int):
        super().__init__()
        self.k = k
        self.net = nn.Sequential(nn.Linear(k * d + d, 256), nn.ReLU(), nn.Linear(256, 256), nn.ReLU(), nn.Linear(256, s))

    def forward(self, episodes: list[torch.Tensor]) -> list[torch.Tensor]:
        w = torch.cat([causal_windows(f, self.k) for f in episodes])
        delta = w[:, -1] - w[:, -2] if self.k > 1 else torch.zeros_like(w[:, -1])
        return list(torch.split(self.net(torch.cat([w.flatten(1), delta], 1)), [len(f) for f in episodes]))


class GRUHead(nn.Module):
    def __init__(self, d: int, s: int):
        super().__init__()
        self.inp = nn.Sequential(nn.Linear(2 * d, 256), nn.ReLU())
        self.gru = nn.GRU(256, 128, batch_first=True)
        self.out = nn.Linear(128 + 256, s)

    def forward(self, episodes: list[torch.Tensor]) -> list[torch.Tensor]:
        f = nn.utils.rnn.pad_sequence(episodes, batch_first=True)  # padded at the end: causal, so no effect on real frames
        delta = torch.cat([torch.zeros_like(f[:, :1]), f[:, 1:] - f[:, :-1]], 1)
        x = self.inp(torch.cat([f, delta], 2))
        h, _ = self.gru(x)
        y = self.out(torch.cat([h, x], 2))
        return [y[i, : len(e)] for i, e in enumerate(episodes)]


def train_and_score(head: nn.Module, train_set, val_set, hand, steps: int, first_scored: int, seed: int) -> dict:
    rng = np.random.default_rng(seed)
    opt = torch.optim.AdamW(head.parameters(), lr=1e-3, weight_decay=1e-4)
    for _ in tqdm(range(steps), desc=type(head).__name__, unit="step", leave=False):
        idx = rng.choice(len(train_set), 16, replace=False)
        logits = head([train_set[i][0] for i in idx])
        loss = nn.functional.binary_cross_entropy_with_logits(torch.cat(logits), torch.cat([train_set[i][1] for i in idx]))
        opt.zero_grad()
        loss.backward()
        opt.step()
    accs = {t: MetricAccumulator(hand.taxel_sensor) for t in THRESHOLDS}
    first_taxel = np.array([np.nonzero(hand.taxel_sensor == s)[0][0] for s in range(hand.n_sensors)])
    with torch.no_grad():
        for f, c in val_set:
            prob = torch.sigmoid(head([f])[0]).numpy()[first_scored:]
            truth_contact = c.numpy()[first_scored:] > 0.5
            # T-IoU and W-F1 score contact states; forces only carry the true states into the accumulator
            truth = np.zeros((len(prob), hand.n_taxels, 3), np.float32)
            truth[:, first_taxel, 0] = truth_contact.astype(np.float32)
            for t, acc in accs.items():
                acc.add_episode(np.zeros_like(truth), truth, pred_contact=prob > t)
    return {str(t): {m: acc.result()[m] for m in ("t_iou", "w_f1")} for t, acc in accs.items()} | {"final_train_bce": loss.item()}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--data", type=Path, default=Path("data/vt2k"))
    p.add_argument("--checkpoint", default=None, help="run directory (default: the shipped demo model)")
    p.add_argument("--train-episodes", type=int, default=800)
    p.add_argument("--steps", type=int, default=1500)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--out", type=Path, required=True)
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    manifest, hand = fmt.read_manifest(args.data), fmt.load_hand(args.data)
    predictor = Predictor(args.checkpoint, hand=hand)
    train_eps = [e for e in manifest["episodes"] if e["split"] == "train"][: args.train_episodes]
    val_eps = [e for e in manifest["episodes"] if e["split"] == "val"]
    raw_train = episode_features(predictor, args.data, train_eps, hand)
    raw_val = episode_features(predictor, args.data, val_eps, hand)
    all_train = np.concatenate([f for f, _ in raw_train])
    mean, std = all_train.mean(0), all_train.std(0) + 1e-3

    def as_tensors(raw):
        return [(torch.tensor((f - mean) / std, dtype=torch.float32), torch.tensor(c, dtype=torch.float32)) for f, c in raw]

    train_set, val_set = as_tensors(raw_train), as_tensors(raw_val)
    d, s = all_train.shape[1], hand.n_sensors
    heads = {f"window K={k}": (lambda k=k: WindowHead(k, d, s)) for k in (1, 5, 15, 30)} | {"GRU, whole past": lambda: GRUHead(d, s)}
    result = {"checkpoint": args.checkpoint or "shipped demo model", "data": str(args.data), "train_episodes": len(train_eps),
              "val_episodes": len(val_eps), "steps": args.steps, "seed": args.seed, "heads": {}}
    for name, make in heads.items():
        torch.manual_seed(args.seed)
        result["heads"][name] = r = train_and_score(make(), train_set, val_set, hand, args.steps, predictor.k - 1, args.seed)
        print(f"{name:16s} " + "  ".join(f"p>{t}: T-IoU {r[str(t)]['t_iou']:.3f} W-F1 {r[str(t)]['w_f1']:.3f}" for t in THRESHOLDS), flush=True)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1) + "\n")


if __name__ == "__main__":
    main()
