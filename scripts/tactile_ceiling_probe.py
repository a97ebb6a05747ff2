"""How well can MTNet's latent and decoder reproduce a force map at all? A probe on the tactile path alone.

MTNet decodes every prediction through one latent z and the shared taxel
decoder. This probe trains the tactile path by itself, as an autoencoder that
*sees* the true forces: the PointNet encoder, the tactile posterior head, the
decoder and the contact head, with the tactile half of the reconstruction
losses (3, 4 and 5) and the KL to N(0, I) (7), at the demo preset's weights.
No image is involved, so what it scores on the val split is a ceiling for the
visual path through the same latent and decoder: a contact state the decoder
cannot draw from the true forces, no visual feature will make it draw.
``--decode mean`` trains on the posterior's mean instead of a sample, which
tells the posterior's noise apart from the decoder's capacity. ``--peak W``
adds the auxiliary ``peak`` hinge (mtnet.losses.peak_loss) at weight W.

Mind the seed: at the default 2,000 steps three seeds of the demo sizes scored
T-IoU 0.614, 0.780 and 0.701 (docs/model.md, "What the decoder draws"), so compare
variants over several ``--seed`` values, or with more ``--steps``.

Besides the five metrics it reports how the decoded maps compare with the true
ones on sensor-frames in true contact: the median ratio of the predicted to the
true maximum taxel force (the quantity the 0.05 N contact threshold is applied
to) and of the sensor sums, and the median sum / max of the predicted maps (the
true maps' is about 13: a touch spreads over about 13 taxels' worth of force).

    python scripts/tactile_ceiling_probe.py --data data/vt2k --model '{"latent_dim": 128}' --json out.json

About 5 minutes per 2,000 steps on one core with the demo sizes.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from mtnet.data import format as fmt
from mtnet.losses import LossConfig, contact_bce, kl_standard_normal, peak_loss, sensor_peaks, taxel_weights, weighted_mae, weighted_mse
from mtnet.metrics import MetricAccumulator, contact_map_shape, map_shape_summary
from mtnet.models.mtnet import MTNet
from mtnet.train import preset


def load_forces(data: Path, episodes: list[dict]) -> list[tuple[np.ndarray, np.ndarray]]:
    """(forces T x N x 3, contact T x S) of each episode, without its frames."""
    out = []
    for e in episodes:
        with np.load(data / e["file"]) as z:
            out.append((z["forces"].astype(np.float32), z["contact"].astype(bool)))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", default="data/vt2k")
    ap.add_argument("--train-episodes", type=int, default=600, help="the first N episodes of the train split")
    ap.add_argument("--val-episodes", type=int, default=200, help="the first N episodes of the val split")
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--batch", type=int, default=48, help="frames a step (the demo preset's 8 runs x 6 windows)")
    ap.add_argument("--model", default="{}", help="JSON overrides of the demo preset's model config, e.g. '{\"latent_dim\": 128}'")
    ap.add_argument("--decode", choices=("sample", "mean"), default="sample",
                    help="decode a sample of q_t in training, as MTNet does (default), or its mean (a plain autoencoder)")
    ap.add_argument("--peak", type=float, default=0.0, help="weight of the auxiliary peak hinge on the sensors' largest taxels (off: 0)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--json", help="write the result here")
    args = ap.parse_args()

    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    data = Path(args.data)
    manifest, hand = fmt.read_manifest(data), fmt.load_hand(data)
    cfg = preset("demo")
    overrides = json.loads(args.model)
    model_cfg = cfg.model.from_dict({**cfg.model.to_dict(), **overrides})
    loss_cfg: LossConfig = cfg.loss
    train = load_forces(data, [e for e in manifest["episodes"] if e["split"] == "train"][: args.train_episodes])
    val = load_forces(data, [e for e in manifest["episodes"] if e["split"] == "val"][: args.val_episodes])
    forces = np.concatenate([f for f, _ in train])
    contact = np.concatenate([c for _, c in train]).astype(np.float32)
    touched, every = np.flatnonzero(contact.any(1)), np.arange(len(forces))

    model = MTNet(hand, model_cfg)
    params = [p for m in (model.tactile_encoder, model.tactile_posterior_head, model.decoder, model.contact_head) for p in m.parameters()]
    optimiser = torch.optim.AdamW(params, lr=cfg.lr, weight_decay=cfg.weight_decay)
    rng = np.random.default_rng(args.seed)
    w, s = loss_cfg.weights, loss_cfg.force_scale
    t0 = time.perf_counter()
    for _ in tqdm(range(args.steps), desc="tactile autoencoder", unit="step"):
        # the training sampler's share of frames around a contact
        pick = np.where(rng.random(args.batch) < cfg.contact_run_fraction, rng.choice(touched, args.batch), rng.choice(every, args.batch))
        f, c = torch.from_numpy(forces[pick]), torch.from_numpy(contact[pick])
        q = model.tactile_posterior_head(model.tactile(f))
        pred, logits = model.decode(q.sample() if args.decode == "sample" else q.mean)
        weights = taxel_weights(c, model.taxel_sensor, loss_cfg.contact_weight)
        loss = (w["wmse_tactile"] * weighted_mse(pred / s, f / s, weights) + w["wmae_tactile"] * weighted_mae(pred / s, f / s, weights)
                + w["bce_contact"] * contact_bce(logits, c) + w["kl_tactile"] * kl_standard_normal(q.mean, q.logvar))
        if args.peak:
            peaks = sensor_peaks(pred / s, model.taxel_sensor, hand.n_sensors)
            loss = loss + args.peak * peak_loss(peaks, c, loss_cfg.peak_high, loss_cfg.peak_low)
        optimiser.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(params, cfg.grad_clip)
        optimiser.step()
    seconds = time.perf_counter() - t0

    model.eval()
    acc = MetricAccumulator(hand.taxel_sensor)
    shapes = []
    with torch.no_grad():
        for f, _ in val:
            pred, _ = model.decode(model.tactile_posterior_head(model.tactile(torch.from_numpy(f))).mean)
            acc.add_episode(pred.numpy(), f)
            shapes.append(contact_map_shape(pred.numpy(), f, hand.taxel_sensor, acc.threshold, hand.n_sensors))
    shape = map_shape_summary(np.concatenate(shapes))
    metrics = acc.result()
    result = {
        "model_overrides": overrides,
        "decode": args.decode,
        "peak_weight": args.peak,
        "steps": args.steps,
        "train_episodes": len(train),
        "val_episodes": len(val),
        "seed": args.seed,
        "train_seconds": round(seconds, 1),
        **{m: metrics[m] for m in ("nrmse", "s_cossim", "s_ccc", "t_iou", "w_f1")},
        "sensor_frames_in_contact": shape["sensor_frames"],
        "max_ratio_median": shape["max_ratio"],
        "sum_ratio_median": shape["sum_ratio"],
        "pred_sum_over_max_median": shape["pred_spread"],
        "true_sum_over_max_median": shape["true_spread"],
    }
    print(json.dumps(result, indent=1))
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(result, indent=1) + "\n")


if __name__ == "__main__":
    main()
