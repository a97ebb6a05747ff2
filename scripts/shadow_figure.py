"""The same episodes rendered without and with the key light's shadows: a figure for docs/model.md.

`mtnet data generate` with the same seed makes the same scenes with or without
shadows (`--shadows`), so two such datasets differ in their frames alone.
For a few episodes this lays out, without shadows above and with them below,
the frames where the object approaches (3 frames before the first press),
holds the press, and has retreated to where it stays parked, each cropped
around the touched pad and enlarged:

    python scripts/shadow_figure.py data/vt2k data/vt2k_shadow docs/images/shadows.png
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np


def crop(frame: np.ndarray, u: float, v: float, half: int = 22) -> np.ndarray:
    h, w = frame.shape[:2]
    u0 = int(np.clip(round(u) - half, 0, w - 2 * half))
    v0 = int(np.clip(round(v) - half, 0, h - 2 * half))
    return frame[v0 : v0 + 2 * half, u0 : u0 + 2 * half]


def main(argv: list[str] | None = None) -> int:
    import cv2

    from mtnet.data import format as fmt

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("without", type=Path, help="dataset made with --no-shadows")
    ap.add_argument("with_", metavar="with", type=Path, help="the same seed and size, with shadows")
    ap.add_argument("out", type=Path)
    ap.add_argument("--split", default="val")
    ap.add_argument("--episodes", type=int, default=4)
    ap.add_argument("--scale", type=int, default=3)
    args = ap.parse_args(argv)

    manifest = fmt.read_manifest(args.with_)
    rows = []
    for item in manifest["episodes"]:
        if len(rows) == args.episodes:
            break
        if item["split"] != args.split:
            continue
        a = fmt.read_episode(args.without / item["file"])
        b = fmt.read_episode(args.with_ / item["file"])
        if not np.array_equal(a.arrays["forces"], b.arrays["forces"]):
            raise SystemExit(f"{item['file']}: the forces differ, so these are not the same scenes (same seed and size?)")
        touches = [e for e in b.meta["events"] if e["kind"] in ("touch", "dual")]  # not near misses, nor incidental contacts
        if not touches:
            continue
        ev, last = touches[0], b.meta["events"][-1]
        n = len(b.arrays["forces"])
        picks = [max(0, ev["press_start"] - 3), (ev["press_start"] + ev["release_end"]) // 2, min(n - 1, last["end"] + 4)]
        # centre the crops on the object at the press, projected with the episode's camera
        cam = b.meta["camera"]
        k, rt = np.asarray(cam["intrinsics"]), np.asarray(cam["world_to_camera"])
        p = rt @ np.append(b.arrays["object_pose"][picks[1], 0, :3], 1.0)
        u, v = (k @ (p[:3] / p[2]))[:2]
        row = [np.concatenate([crop(ep.arrays["frames"][t], u, v) for t in picks], 1) for ep in (a, b)]
        rows.append(np.concatenate(row, 0))
    if not rows:
        raise SystemExit(f"no touch episode in the {args.split} split")
    gap = np.full((4, rows[0].shape[1], 3), 255, np.uint8)
    img = np.concatenate([x for r in rows for x in (r, gap)][:-1], 0)
    img = cv2.resize(img, None, fx=args.scale, fy=args.scale, interpolation=cv2.INTER_NEAREST)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(args.out), img[..., ::-1])
    print(f"wrote {args.out}: {len(rows)} episodes; columns approach, press, parked; in each pair without shadows above")
    return 0


if __name__ == "__main__":
    sys.exit(main())
