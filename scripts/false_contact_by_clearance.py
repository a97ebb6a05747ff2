"""How often a model calls a sensor touched when it is not, by how far the nearest object is.

For the val episodes of a dataset, each checkpoint's contact states (from its
predicted forces, as ``mtnet eval`` takes them) are compared with the truth,
and the untouched sensor-frames are binned by their clearance to the nearest
object (:mod:`mtnet.data.proximity`). The share predicted in contact in each
bin says whether false alarms come from gaps below a pixel or from objects
plainly clear of the pad. docs/model.md, "Proximity", has the result.

    python scripts/false_contact_by_clearance.py --data data/vt2k --run "run 30" shipped \\
        --run "run 36" runs/prox --out docs/experiments/run36/false_contact_by_clearance.json
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

from mtnet.data import format as fmt
from mtnet.data.proximity import episode_clearance
from mtnet.hand.kinematics import Kinematics
from mtnet.metrics import DEFAULT_THRESHOLD, sensor_contact
from mtnet.predict import Predictor, preprocess

BANDS_MM = ((0, 2), (2, 5), (5, 10), (10, 20), (20, 30), (30, None))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", required=True, type=Path)
    ap.add_argument("--run", nargs=2, action="append", metavar=("NAME", "CHECKPOINT"), required=True,
                    help="a name and a run directory ('shipped' for the shipped demo model); repeatable")
    ap.add_argument("--episodes", type=int, default=100, help="the first N val episodes")
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()
    torch.set_num_threads(2)
    manifest, hand = fmt.read_manifest(args.data), fmt.load_hand(args.data)
    kin = Kinematics(hand)
    episodes = [e for e in manifest["episodes"] if e["split"] == "val"][: args.episodes]
    result = {"data": str(args.data), "episodes": len(episodes), "runs": {}}
    for name, checkpoint in args.run:
        predictor = Predictor(None if checkpoint == "shipped" else checkpoint, hand=hand)
        k = predictor.k
        clearance, predicted, true = [], [], []
        for e in episodes:
            ep = fmt.read_episode(args.data / e["file"], fmt.hand_sizes(hand))
            with torch.no_grad():
                p = predictor.from_features(predictor.features(preprocess(ep.frames, predictor.height, predictor.width)))
            predicted.append(sensor_contact(np.asarray(p.forces), hand.taxel_sensor, DEFAULT_THRESHOLD, hand.n_sensors))
            true.append(ep.contact[k - 1 :])
            clearance.append(episode_clearance(kin, ep.joints, ep.hand_pose, ep.object_pose, ep.meta["objects"])[k - 1 :] * 1000)
        mm, pred, touched = np.concatenate(clearance), np.concatenate(predicted), np.concatenate(true)
        rows = [{"band": "touched", "sensor_frames": int(touched.sum()), "predicted_in_contact": int(pred[touched].sum())}]
        for lo, hi in BANDS_MM:
            # clearance is clipped at 30 mm, so the last band is "30 mm or more, or no object in view"
            m = ~touched & (mm >= lo - 1e-6) & ((mm < hi - 1e-6) if hi is not None else True)
            rows.append({"band": f"not touched, {lo}-{hi} mm" if hi else f"not touched, {lo} mm or more", "sensor_frames": int(m.sum()), "predicted_in_contact": int(pred[m].sum())})
        for r in rows:
            r["share"] = r["predicted_in_contact"] / r["sensor_frames"] if r["sensor_frames"] else None
        result["runs"][name] = rows
        print(name)
        for r in rows:
            print(f"  {r['band']:<32} {r['predicted_in_contact']:>6} of {r['sensor_frames']:>6}  {r['share']:.3f}")
    args.out.write_text(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
