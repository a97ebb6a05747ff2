"""How well contact states drawn from the true geometry alone would score: a ceiling for seeing gaps.

The truth's contact state is a sensor's largest taxel force above 0.05 N. A
camera sees geometry: where the object is, how near the pad. Even a perceiver
that saw every gap exactly would call a touch from the gap, not the force, and
a press starts and a release ends with the object on the pad below the
threshold. This scores, on a synthetic dataset's episodes (which store every
object's pose), the contact states "the nearest object is less than G mm from
the sensor" (:mod:`mtnet.data.proximity`) for a few G, with the five metrics'
T-IoU and W-F1 exactly as `mtnet eval` takes them: G = 0 is a perfect eye for
contact, larger G an eye that cannot tell a gap of G from a touch.

    python scripts/geometric_oracle.py --data data/vt_s777 --data data/vt_s4242 \\
        --json docs/experiments/geometric_oracle/unseen800.json
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


GAPS_MM = (0.0, 0.5, 1.0, 2.0, 5.0, 10.0)


def oracle(datasets: list[Path], splits: list[str] | None, gaps_mm=GAPS_MM, k: int = 5, progress: bool = True) -> dict:
    from tqdm import tqdm

    from mtnet.data import format as fmt
    from mtnet.data.proximity import episode_clearance
    from mtnet.hand.kinematics import Kinematics
    from mtnet.metrics import DEFAULT_THRESHOLD, MetricAccumulator

    acc = None
    scored = []
    for data in datasets:
        manifest, hand = fmt.read_manifest(data), fmt.load_hand(data)
        if acc is None:
            acc = {g: MetricAccumulator(hand.taxel_sensor, threshold=DEFAULT_THRESHOLD) for g in gaps_mm}
        kin = Kinematics(hand)
        chosen = [e for e in manifest["episodes"] if splits is None or e["split"] in splits]
        for e in tqdm(chosen, desc=f"oracle {data.name}", unit="ep", disable=not progress):
            ep = fmt.read_episode(data / e["file"], fmt.hand_sizes(hand))
            if "object_pose" in ep.meta.get("missing", ()):
                raise SystemExit(f"error: {data / e['file']}: no object poses (an imported recording); the oracle needs a synthetic dataset")
            if ep.n_frames < k:
                continue
            # the frames `mtnet eval` scores: those that end a full window of k
            gap = episode_clearance(kin, ep.joints, ep.hand_pose, ep.object_pose, ep.meta["objects"])[k - 1 :] * 1000.0
            true = ep.forces[k - 1 :]
            for g in gaps_mm:
                # clearance is clipped at 0, so "within 0 mm" is "on the pad"
                acc[g].add_episode(true, true, pred_contact=gap <= g + 1e-6)
        scored.append({"data": str(data), "episodes": len(chosen)})
    if acc is None or not any(s["episodes"] for s in scored):
        raise SystemExit("error: no episodes to score")
    return {"sets": scored, "splits": splits or "all", "oracles": [{"gap_mm": g, **{m: acc[g].result()[m] for m in ("t_iou", "w_f1")}} for g in gaps_mm]}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", action="append", type=Path, required=True, help="a synthetic dataset; repeat to pool several")
    ap.add_argument("--split", action="append", default=None, help="score only these splits (repeatable; default: every episode)")
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--quiet", action="store_true")
    args = ap.parse_args(sys.argv[1:] if argv is None else argv)
    from mtnet.data.format import DatasetFormatError

    try:
        result = oracle(args.data, args.split, progress=not args.quiet)
    except DatasetFormatError as e:
        raise SystemExit(f"error: {e}") from None
    print(f"{sum(s['episodes'] for s in result['sets'])} episodes; contact states from the true gap alone:")
    for r in result["oracles"]:
        print(f"  gap <= {r['gap_mm']:g} mm: T-IoU {r['t_iou']:.3f}, W-F1 {r['w_f1']:.3f}")
    if args.json:
        from mtnet.io import atomic_write_text

        atomic_write_text(args.json, json.dumps(result, indent=1))  # makes the folder; never half-written
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
