#!/usr/bin/env python3
"""The container's health check: GET /v1/health on the server inside the container.

Exit 0 when it answers 200, 1 otherwise (Docker's HEALTHCHECK contract). The
server wants its token on every route, health included, so the check sends
MTNET_TOKEN, the variable the server reads, or else the token `mtnet demo`
made and keeps in DATA/demo-token. Standard library only.
"""

import os
import sys
import urllib.error
import urllib.request
from pathlib import Path

port = os.environ.get("MTNET_PORT", "8000")
token = os.environ.get("MTNET_TOKEN")
kept = Path(os.environ.get("MTNET_DATA_DIR", "/data")) / "demo-token"
if not token and kept.is_file():
    token = kept.read_text().strip()
req = urllib.request.Request(f"http://127.0.0.1:{port}/v1/health")
if token:
    req.add_header("Authorization", f"Bearer {token}")
try:
    with urllib.request.urlopen(req, timeout=4) as resp:
        status = resp.status
except urllib.error.HTTPError as exc:
    status = exc.code
except OSError as exc:  # refused, timed out: not up (yet)
    sys.exit(f"unhealthy: {exc}")
if status != 200:
    sys.exit(f"unhealthy: /v1/health answered {status}")
