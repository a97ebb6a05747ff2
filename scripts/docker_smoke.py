"""Checks a running Mirror Touch server from outside (used by scripts/test_docker.sh).

    python scripts/docker_smoke.py URL TOKEN [--full]

- GET /v1/health with the token answers 200 with the project's version;
- without the token, and with a wrong one, every route answers 401;
- the demo pages: / and /live with ?token= (HTML, and the token cookie), their
  scripts, the vendored uPlot and the sample clips' list;
- with --full: POST /v1/predict with K = 5 frames answers a full prediction
  (1,140 taxels x 3 forces, every finger and sensor) equal to the one this
  machine's own Predictor makes of the same frames with the same shipped model,
  so the container serves the real model, not just a process that answers; and
  the first sample clip, sent back as a video job, finishes with per-finger
  forces equal to this machine's prediction of that clip.

Exit 0 when all hold; otherwise 1, with what failed.
"""

from __future__ import annotations

import argparse
import io
import sys
import tempfile
import time
from pathlib import Path

import cv2
import httpx
import numpy as np

import mtnet
from mtnet.predict import Predictor, preprocess
from mtnet.reflex import finger_max
from mtnet.video import decode_video

TOLERANCE_N = 1e-4  # same torch, same weights, same CPU: only float summation order may differ


def frames_png(k: int, height: int = 120, width: int = 160) -> list[bytes]:
    """K deterministic frames: a bright disc (a fingertip, say) moving over a textured background."""
    rng = np.random.default_rng(0)
    background = rng.integers(40, 90, (height, width, 3), dtype=np.uint8)
    out = []
    for i in range(k):
        img = background.copy()
        cv2.circle(img, (40 + 12 * i, 60), 14, (230, 190, 160), -1)
        ok, buf = cv2.imencode(".png", img)
        assert ok
        out.append(buf.tobytes())
    return out


def check(cond: bool, what: str, failures: list[str]) -> None:
    print(("ok   " if cond else "FAIL ") + what)
    if not cond:
        failures.append(what)


def check_job(api: httpx.Client, auth: dict, p: Predictor, clip: str, failures: list[str]) -> None:
    """The sample clip as a video job, and its per-finger forces against this machine's prediction."""
    video = api.get(f"/static/samples/{clip}", headers=auth).raise_for_status().content
    r = api.post("/v1/videos", files={"file": (clip, video, "video/mp4")}, headers=auth)
    check(r.status_code == 202, f"POST /v1/videos ({clip}, {len(video)} bytes): {r.status_code} {r.text[:200]}", failures)
    if r.status_code != 202:
        return
    job_id = r.json()["id"]
    deadline = time.monotonic() + 180
    while (job := api.get(f"/v1/jobs/{job_id}", headers=auth).json())["state"] not in ("done", "failed"):
        if time.monotonic() > deadline:
            break
        time.sleep(0.5)
    check(job["state"] == "done", f"job {job_id}: {job['state']} {job.get('error') or ''}", failures)
    if job["state"] != "done":
        return
    r = api.get(f"/v1/jobs/{job_id}/result", params={"format": "npz"}, headers=auth)
    with np.load(io.BytesIO(r.raise_for_status().content)) as z:
        theirs = z["finger_max"][p.k - 1 :]
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / clip
        path.write_bytes(video)
        pred = p.predict_video(decode_video(path)["frames"])
    ours = finger_max(np.linalg.norm(pred.forces, axis=-1), p.hand.taxel_finger, p.hand.n_fingers)
    same = theirs.shape == ours.shape
    diff = float(np.abs(theirs - ours).max()) if same else float("inf")
    check(same and diff < TOLERANCE_N, f"job result: {theirs.shape[0]} predicted frames, peak {theirs.max():.3f} N, "
          f"equal to this machine's (max |diff| {diff:.2e} N)", failures)  # fmt: skip


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("url")
    ap.add_argument("token")
    ap.add_argument("--full", action="store_true", help="also a prediction and a video job, against this machine's Predictor")
    args = ap.parse_args()
    failures: list[str] = []
    auth = {"Authorization": f"Bearer {args.token}"}

    with httpx.Client(base_url=args.url, timeout=60) as api:
        r = api.get("/v1/health", headers=auth)
        check(r.status_code == 200 and r.json().get("version") == mtnet.__version__,
              f"GET /v1/health with the token: {r.status_code} {r.text[:120]}", failures)  # fmt: skip
        for name, headers in (("without a token", {}), ("with a wrong token", {"Authorization": "Bearer wrong"})):
            for path in ("/v1/health", "/v1/models", "/openapi.json"):
                r = api.get(path, headers=headers)
                check(r.status_code == 401, f"GET {path} {name}: {r.status_code}", failures)

        for path in ("/", "/live"):
            r = api.get(path, params={"token": args.token})
            check(r.status_code == 200 and r.headers["content-type"].startswith("text/html") and "mtnet_token" in r.cookies,
                  f"GET {path}?token=: {r.status_code} {r.headers.get('content-type')}, cookie {sorted(r.cookies)}", failures)  # fmt: skip
        for path in ("/static/common.js", "/static/predict.js", "/static/live.js", "/static/vendor/uPlot.iife.min.js"):
            r = api.get(path, headers=auth)
            check(r.status_code == 200 and len(r.content) > 0, f"GET {path}: {r.status_code}, {len(r.content)} bytes", failures)
        r = api.get("/static/samples/samples.json", headers=auth)
        clips = r.json()["clips"] if r.status_code == 200 else []
        check(bool(clips), f"GET /static/samples/samples.json: {r.status_code}, {len(clips)} clips", failures)

        if args.full:
            p = Predictor()
            pngs = frames_png(p.k)
            files = [("frames", (f"frame{i}.png", b, "image/png")) for i, b in enumerate(pngs)]
            r = api.post("/v1/predict", files=files, headers=auth)
            check(r.status_code == 200, f"POST /v1/predict with {p.k} frames: {r.status_code} {r.text[:200]}", failures)
            if r.status_code == 200:
                body = r.json()
                forces = np.asarray(body["forces"])
                check(forces.shape == (p.hand.n_taxels, 3), f"forces shape {forces.shape}", failures)
                check(set(body["finger_max"]) == set(p.hand.fingers), f"fingers {sorted(body['finger_max'])}", failures)
                check(set(body["contact_prob"]) == set(p.hand.sensor_names), f"{len(body['contact_prob'])} sensors", failures)
                imgs = np.stack([cv2.imdecode(np.frombuffer(b, np.uint8), cv2.IMREAD_COLOR)[..., ::-1] for b in pngs])
                here = p.predict_windows(preprocess(imgs, p.height, p.width)[None])
                if forces.shape == here.forces[0].shape:
                    diff = float(np.abs(forces - here.forces[0]).max())
                    check(diff < TOLERANCE_N, f"forces equal this machine's prediction (max |diff| {diff:.2e} N)", failures)
                    print(f"     finger_max {body['finger_max']}")
            if clips:
                check_job(api, auth, p, clips[0]["file"], failures)

    if failures:
        print(f"{len(failures)} check(s) failed", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
