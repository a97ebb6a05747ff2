"""Checks the demo server through a reverse proxy with TLS (used by scripts/test_docker.sh).

    python scripts/proxy_smoke.py HTTPS_URL TOKEN CA_FILE [--access-log FILE]

Over HTTPS, trusting only CA_FILE (the proxy's certificate authority):
- a page opened with ?token= answers and sets the token cookie; without a token: 401;
- server-sent events arrive as they happen, not buffered until the end: the first
  progress event of a video job comes well before its end (the server runs with
  MTNET_JOB_THROTTLE_S so that a job takes a few seconds);
- the live stream WebSocket (/v1/stream, wss://) says hello and answers frames;
- the 3D view's WebSocket (/viewer/s/ID) is relayed with viser's subprotocol;
- with --access-log: the proxy's access log does not hold the token.

Exit 0 when all hold; otherwise 1, with what failed.
"""

from __future__ import annotations

import argparse
import json
import ssl
import sys
import time
from pathlib import Path

import cv2
import httpx
import numpy as np
import viser
from websockets.sync.client import connect


def check(cond: bool, what: str, failures: list[str]) -> None:
    print(("ok   " if cond else "FAIL ") + what)
    if not cond:
        failures.append(what)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("url")
    ap.add_argument("token")
    ap.add_argument("cafile")
    ap.add_argument("--access-log", type=Path)
    args = ap.parse_args()
    tls = ssl.create_default_context(cafile=args.cafile)
    auth = {"Authorization": f"Bearer {args.token}"}
    failures: list[str] = []

    with httpx.Client(base_url=args.url, verify=tls, timeout=60) as api:
        r = api.get("/v1/health")  # before the client holds the cookie
        check(r.status_code == 401, f"GET /v1/health without a token: {r.status_code}", failures)
        r = api.get("/", params={"token": args.token})
        check(r.status_code == 200 and "mtnet_token" in r.cookies, f"GET /?token= over TLS: {r.status_code}, cookie {sorted(r.cookies)}", failures)
        r = api.get("/v1/health")
        check(r.status_code == 200, f"GET /v1/health with the cookie alone: {r.status_code}", failures)

        clips = api.get("/static/samples/samples.json", headers=auth).raise_for_status().json()["clips"]
        video = api.get(f"/static/samples/{clips[0]['file']}", headers=auth).raise_for_status().content
        job = api.post("/v1/videos", files={"file": (clips[0]["file"], video, "video/mp4")}, headers=auth).raise_for_status().json()
        seen: list[tuple[float, str]] = []
        t0 = time.monotonic()
        with api.stream("GET", f"/v1/jobs/{job['id']}/events", headers=auth, timeout=120) as events:
            for line in events.iter_lines():
                if line.startswith("event: "):
                    seen.append((time.monotonic() - t0, line[7:]))
        kinds = [k for _, k in seen]
        first_progress = next((t for t, k in seen if k == "progress"), None)
        end = seen[-1][0] if seen else 0.0
        check(bool(kinds) and kinds[-1] == "done", f"job events through the proxy: {kinds[:3]} ... {kinds[-1:]} ({len(kinds)})", failures)
        check(first_progress is not None and end - first_progress > 1.0,
              f"events arrive as they happen: the first progress at {first_progress or -1:.2f} s, the end at {end:.2f} s", failures)  # fmt: skip

    wss = args.url.replace("https://", "wss://", 1)
    with connect(f"{wss}/v1/stream", ssl=tls, additional_headers=auth, open_timeout=30) as ws:
        hello = json.loads(ws.recv(timeout=30))
        check(hello.get("type") == "hello", f"wss /v1/stream: {hello.get('type')}, K={hello.get('k')}", failures)
        rng = np.random.default_rng(0)
        answers = []
        for _ in range(hello.get("k", 5)):
            _, buf = cv2.imencode(".png", rng.integers(0, 255, (120, 160, 3), dtype=np.uint8))
            ws.send(buf.tobytes())
            answers.append(json.loads(ws.recv(timeout=30)))
        check(answers[-1].get("type") == "prediction" and answers[-1].get("ready") is True,
              f"wss /v1/stream: {len(answers)} frames in, the last answer ready={answers[-1].get('ready')}", failures)  # fmt: skip

    protocol = f"viser-v{viser.__version__}"
    with connect(f"{wss}/viewer/s/proxytest01", ssl=tls, additional_headers={"Cookie": f"mtnet_token={args.token}"},
                 subprotocols=[protocol], max_size=None, open_timeout=30) as ws:  # fmt: skip
        first = ws.recv(timeout=30)
        check(ws.subprotocol == protocol and len(first) > 0, f"wss /viewer/s/ID: subprotocol {ws.subprotocol}, first message {len(first)} bytes", failures)

    if args.access_log:
        time.sleep(1.0)  # let the proxy write its log
        text = args.access_log.read_text() if args.access_log.exists() else ""
        check(bool(text) and args.token not in text, f"access log {args.access_log.name}: {len(text.splitlines())} lines, token not in it", failures)

    if failures:
        print(f"{len(failures)} check(s) failed", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
