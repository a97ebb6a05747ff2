"""One-off: the shipped model's forces times a gain, scored on vt2k val and the 800 unseen episodes.

    .venv/bin/python docs/experiments/force_gain/force_gain.py   # from the repository root, about 9 min

Writes run37.json beside this file (docs/model.md, "Nor does a gain on the forces").
"""
import json
from pathlib import Path

from mtnet.data import format as fmt
from mtnet.metrics import MetricAccumulator
from mtnet.predict import Predictor

GAINS = (0.7, 0.85, 1.0, 1.2, 1.4, 1.7, 2.0)
sets = [("data/vt2k", "val")] + [(d, s) for d in ("data/vt_s777", "data/vt_s4242") for s in ("train", "val", "test")]
pred = None
out = {}
for data, split in sets:
    data = Path(data); man = fmt.read_manifest(data); hand = fmt.load_hand(data)
    pred = pred or Predictor(None, hand=hand)
    acc = {g: MetricAccumulator(hand.taxel_sensor) for g in GAINS}
    eps = [e for e in man["episodes"] if e["split"] == split]
    for e in eps:
        ep = fmt.read_episode(data / e["file"], fmt.hand_sizes(hand))
        p = pred.predict_video(ep.frames)
        for g in GAINS:
            acc[g].add_episode(p.forces * g, ep.forces[pred.k - 1:])
    out[f"{data.name} {split}"] = {"episodes": len(eps), **{str(g): {m: acc[g].result()[m] for m in ("t_iou", "w_f1", "s_ccc", "nrmse")} for g in GAINS}}
    print(data.name, split, {g: round(acc[g].result()["t_iou"], 3) for g in GAINS}, flush=True)
(Path(__file__).parent / "run37.json").write_text(json.dumps(out, indent=1))
unseen = [k for k in out if not k.startswith("vt2k")]
n = sum(out[k]["episodes"] for k in unseen)
for g in GAINS:
    print(g, {m: round(sum(out[k][str(g)][m] * out[k]["episodes"] for k in unseen) / n, 4) for m in ("t_iou", "w_f1", "s_ccc")})
