"""What a camera can see of a touch: the pixels between "touching" and "not yet".

A model that times contact from frames needs something in the image that
changes when an object meets a pad. This measures, on a synthetic dataset
(which stores the camera, the hand's joints and pose and every object's
pose), the two cues the renders have, in pixels of the dataset's frames:

- the gap: an object's distance to the pad it is about to touch (or has just
  left), a few frames before each contact onset and after each offset, in
  millimetres and as the part of it across the image (gap x sin of the angle
  between the pad's normal and the line of sight, at the pad's pixels per
  millimetre: the rest lies along the line of sight, a change of scale only);
- the give: how far a press moves the pad in the image, the compliance
  model's deflection (stored joints against the ones the episode script
  commanded, the latter redrawn from the dataset's generator settings), and
  the pad's motion from one frame to the next at onsets and offsets.

    python scripts/contact_visibility.py --data data/vt_s777 --data data/vt_s4242 \\
        --json docs/experiments/contact_visibility/unseen800.json
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

# the gap is taken k frames before each onset (k = 1: the last frame out of
# contact) and at the k-th frame after each touch ends (k = 1: the first out)
LEADS = (1, 2, 3, 4, 5)
PERCENTILES = (10, 25, 50, 75, 90)


def _summary(values) -> dict:
    a = np.asarray(values, dtype=np.float64)
    if a.size == 0:
        return {"n": 0}
    return {"n": int(a.size), "percentiles": dict(zip([str(p) for p in PERCENTILES], np.round(np.percentile(a, PERCENTILES), 4).tolist()))}


def _project(points: np.ndarray, intrinsics: np.ndarray, world_to_camera: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(..., 3) world points -> (..., 2) pixels and (...) depths (OpenCV camera)."""
    cam = points @ world_to_camera[:3, :3].T + world_to_camera[:3, 3]
    uv = cam[..., :2] / cam[..., 2:3] * np.diag(intrinsics)[:2] + intrinsics[:2, 2]
    return uv, cam[..., 2]


def episode_cues(kin, ep, meta_item: dict, generator) -> dict[str, list[float]]:
    """The cues of one stored VT episode (see the module's docstring), as lists to pool."""
    from mtnet.data.generate import GenerateConfig, commanded_joints
    from mtnet.data.proximity import episode_clearance
    from mtnet.geometry import pose_to_matrix

    hand = kin.hand
    out: dict[str, list[float]] = {k: [] for k in ("px_per_mm", "line_of_sight_deg", "deflection_px", "pad_motion_steady_px",
                                                   "pad_motion_onset_px", "pad_motion_offset_px", "approach_mm_per_frame",
                                                   "retreat_mm_per_frame")}
    for k in LEADS:
        out.update({f"gap_mm_before_onset_{k}": [], f"gap_px_before_onset_{k}": [],
                    f"gap_mm_after_offset_{k}": [], f"gap_px_after_offset_{k}": []})
    contact = np.asarray(ep.contact, dtype=bool)
    if not contact.any():  # nothing to measure: skip the kinematics
        return out
    camera = ep.meta["camera"]
    K, W = np.asarray(camera["intrinsics"]), np.asarray(camera["world_to_camera"])
    eye = -W[:3, :3].T @ W[:3, 3]
    T = ep.n_frames
    base = np.stack([pose_to_matrix(p) for p in ep.hand_pose])
    frames = [kin.taxel_frames(ep.joints[t], base[t]) for t in range(T)]
    pos = np.stack([f[0] for f in frames])  # (T, N, 3), as rendered
    normal = np.stack([f[1] for f in frames])
    pix, depth = _project(pos, K, W)
    q_cmd = commanded_joints(hand, GenerateConfig(**generator), meta_item)
    pix_cmd, _ = _project(np.stack([kin.taxel_frames(q_cmd[t], base[t])[0] for t in range(T)]), K, W)
    gap_mm = episode_clearance(kin, ep.joints, ep.hand_pose, ep.object_pose, ep.meta["objects"]) * 1000.0
    sensor = np.asarray(hand.taxel_sensor)

    for s in range(hand.n_sensors):
        m = sensor == s
        c = contact[:, s]
        if not c.any():
            continue
        centre_px = pix[:, m].mean(1)
        motion = np.r_[np.nan, np.linalg.norm(np.diff(centre_px, axis=0), axis=1)]  # into frame t
        out["deflection_px"] += np.linalg.norm(pix[:, m] - pix_cmd[:, m], axis=-1).mean(1)[c].tolist()
        steady = c & np.r_[False, c[:-1]] & np.r_[c[1:], False]
        out["pad_motion_steady_px"] += motion[steady].tolist()

        def view(t: int) -> tuple[float, float, float]:
            """The pad's pixels per mm, and the sine and cosine of its normal's angle to the line of sight, at frame t."""
            centre, n = pos[t, m].mean(0), normal[t, m].mean(0)
            ray = eye - centre
            cos = abs(float(ray @ n)) / (np.linalg.norm(ray) * np.linalg.norm(n))
            return float(K[0, 0] / np.median(depth[t, m]) / 1000.0), float(np.sqrt(max(0.0, 1.0 - cos * cos))), cos

        for t in np.flatnonzero(c[1:] & ~c[:-1]) + 1:  # onsets: first frame in contact
            ppm, sin, cos = view(t)
            out["px_per_mm"].append(ppm)
            out["line_of_sight_deg"].append(float(np.degrees(np.arccos(min(1.0, cos)))))
            out["pad_motion_onset_px"].append(float(motion[t]))
            for k in LEADS:
                if t - k >= 0 and not c[t - k]:
                    out[f"gap_mm_before_onset_{k}"].append(float(gap_mm[t - k, s]))
                    out[f"gap_px_before_onset_{k}"].append(float(gap_mm[t - k, s]) * ppm * sin)
            if t >= 3 and not c[t - 3 : t].any():
                out["approach_mm_per_frame"].append(float(gap_mm[t - 3, s] - gap_mm[t - 1, s]) / 2.0)
        for t in np.flatnonzero(~c[1:] & c[:-1]) + 1:  # offsets: first frame out of contact
            ppm, sin, _ = view(t)
            out["pad_motion_offset_px"].append(float(motion[t]))
            for k in LEADS:
                if t + k - 1 < T and not c[t : t + k].any():
                    out[f"gap_mm_after_offset_{k}"].append(float(gap_mm[t + k - 1, s]))
                    out[f"gap_px_after_offset_{k}"].append(float(gap_mm[t + k - 1, s]) * ppm * sin)
            if t + 2 < T and not c[t : t + 3].any():
                out["retreat_mm_per_frame"].append(float(gap_mm[t + 2, s] - gap_mm[t, s]) / 2.0)
    return out


def visibility(datasets: list[Path], splits: list[str] | None, limit: int | None = None, progress: bool = True) -> dict:
    from tqdm import tqdm

    from mtnet.data import format as fmt
    from mtnet.hand.kinematics import Kinematics

    pooled: dict[str, list[float]] = {}
    scored = []
    for data in datasets:
        manifest, hand = fmt.read_manifest(data), fmt.load_hand(data)
        generator = manifest.get("generator")
        if manifest.get("source") != "synthetic" or not generator:
            raise SystemExit(f"error: {data}: not a synthetic dataset (no generator settings); the cues need the simulator's scripts")
        kin = Kinematics(hand)
        chosen = [e for e in manifest["episodes"] if splits is None or e["split"] in splits][:limit]
        for e in tqdm(chosen, desc=f"visibility {data.name}", unit="ep", disable=not progress):
            ep = fmt.read_episode(data / e["file"], fmt.hand_sizes(hand))
            for key, values in episode_cues(kin, ep, e, generator).items():
                pooled.setdefault(key, []).extend(values)
        scored.append({"data": str(data), "episodes": len(chosen)})
    if not any(s["episodes"] for s in scored):
        raise SystemExit("error: no episodes to measure")
    return {"sets": scored, "splits": splits or "all", "leads_frames": list(LEADS), "cues": {k: _summary(v) for k, v in pooled.items()}}


def _nth(k: int) -> str:
    return {1: "1st", 2: "2nd", 3: "3rd"}.get(k, f"{k}th")


def report(result: dict) -> str:
    c = result["cues"]

    def med(key: str) -> str:
        p = c[key].get("percentiles")
        return "n/a" if p is None else f"{p['50']:.2f} (quartiles {p['25']:.2f}-{p['75']:.2f})"

    lines = [f"{sum(s['episodes'] for s in result['sets'])} episodes, {c['px_per_mm']['n']} contact onsets; medians:",
             f"  pixels per mm at a touched pad: {med('px_per_mm')}",
             f"  pad normal to the line of sight: {med('line_of_sight_deg')} degrees",
             f"  approach {med('approach_mm_per_frame')} mm a frame, retreat {med('retreat_mm_per_frame')} mm a frame"]
    for k in LEADS:
        lines.append(f"  the {_nth(k)} frame before a touch: gap {med(f'gap_mm_before_onset_{k}')} mm, across the image {med(f'gap_px_before_onset_{k}')} px")
    for k in LEADS:
        lines.append(f"  the {_nth(k)} frame after a touch:  gap {med(f'gap_mm_after_offset_{k}')} mm, across the image {med(f'gap_px_after_offset_{k}')} px")
    lines += [f"  a press's give, at contact frames: {med('deflection_px')} px",
              f"  the pad's motion into the frame: onset {med('pad_motion_onset_px')} px, offset {med('pad_motion_offset_px')} px, "
              f"steady contact {med('pad_motion_steady_px')} px"]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", action="append", type=Path, required=True, help="a synthetic dataset; repeat to pool several")
    ap.add_argument("--split", action="append", default=None, help="measure only these splits (repeatable; default: every episode)")
    ap.add_argument("--episodes", type=int, default=None, help="only the first N episodes of each dataset's chosen splits")
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--quiet", action="store_true")
    args = ap.parse_args(sys.argv[1:] if argv is None else argv)
    from mtnet.data.format import DatasetFormatError

    try:
        result = visibility(args.data, args.split, limit=args.episodes, progress=not args.quiet)
    except DatasetFormatError as e:
        raise SystemExit(f"error: {e}") from None
    print(report(result))
    if args.json:
        from mtnet.io import atomic_write_text

        atomic_write_text(args.json, json.dumps(result, indent=1))  # makes the folder; never half-written
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
