"""Render the bundled sample clips of the browser demo (webui/samples/*.mp4).

Robot clips from the synthetic generator: a small dataset with its own seed
(not the training data's, so the shipped model never saw them). The shipped
demo model under-predicts force (docs/model.md), so the episodes are ranked
by the largest per-finger force *the shipped model predicts* on them, and the
clips are made of the top ones, four consecutive episodes each: the demo then
shows curves that rise and, at a low enough reflex threshold, flicks. Joined
into H.264 MP4s (faststart, 30 Hz, 160 x 120). Run once; the clips are
committed (about 200 kB in all):

    .venv/bin/python scripts/make_samples.py
"""

from __future__ import annotations

import json
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "webui" / "samples"
SEED = 2026  # not the default dataset's seed (0)
EPISODES = 60
CLIPS = ("robot-touch-a", "robot-touch-b", "robot-touch-c")
PER_CLIP = 4  # episodes per clip


def main() -> int:
    from mtnet.data import format as fmt
    from mtnet.data.generate import GenerateConfig, generate
    from mtnet.data.preview import write_mp4
    from mtnet.predict import Predictor, demo_checkpoint
    from mtnet.reflex import finger_max

    predictor = Predictor(demo_checkpoint())
    hand = predictor.hand
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "samples"
        generate(root, GenerateConfig(episodes=EPISODES, hand_sequences=0, seed=SEED), workers=2, progress=True)
        manifest = json.loads((root / "dataset.json").read_text())
        ranked = []
        for e in manifest["episodes"]:
            ep = fmt.read_episode(root / e["file"])
            peak = float(finger_max(predictor.predict_video(ep.frames).magnitude, hand.taxel_finger, hand.n_fingers).max())
            ranked.append((peak, e))
        ranked.sort(key=lambda x: -x[0])
        OUT.mkdir(parents=True, exist_ok=True)
        index = []
        for c, name in enumerate(CLIPS):
            chosen = sorted(ranked[c * PER_CLIP : (c + 1) * PER_CLIP], key=lambda x: x[1]["id"])
            eps = [e for _, e in chosen]
            frames = np.concatenate([fmt.read_episode(root / e["file"]).frames for e in eps])
            path = OUT / f"{name}.mp4"
            write_mp4(path, frames, crf=23)
            objects = sorted({e["object"].replace("_", " ") for e in eps})
            index.append({"file": path.name, "title": f"Robot hand {name[-1].upper()}: {', '.join(objects)}", "kind": "robot",
                          "episodes": [e["id"] for e in eps], "predicted_peak_N": round(max(p for p, _ in chosen), 3),
                          "frames": len(frames), "duration_s": round(len(frames) / 30, 2)})  # fmt: skip
            print(f"{path}: {len(frames)} frames, {path.stat().st_size // 1024} kB")
        meta = {"seed": SEED, "episodes": EPISODES, "ranked_by": "largest per-finger force predicted by the shipped demo model", "clips": index}
        (OUT / "samples.json").write_text(json.dumps(meta, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
