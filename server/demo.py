"""What ``mtnet demo`` adds to ``mtnet serve``: a kept token for a remote demo, and the URLs to print."""

from __future__ import annotations

import secrets
import socket
from pathlib import Path
from urllib.parse import quote

from mtnet.io import atomic_path
from server.settings import is_loopback, url_host

TOKEN_FILE = "demo-token"


def demo_token(data_dir: Path) -> str:
    """The demo's token, made once (``secrets.token_urlsafe``) and kept in DATA/demo-token (mode 0600),
    so that a share link still works after the demo restarts. Delete the file for a new one."""
    path = Path(data_dir) / TOKEN_FILE
    kept = _kept_token(path)
    if kept:
        return kept
    Path(data_dir).mkdir(parents=True, exist_ok=True)
    token = secrets.token_urlsafe(24)
    try:
        # a secret: its owner alone may read it. Exclusive where there was none: two demos started at one
        # instant must not each print a token of their own while the file keeps only the last one written
        with atomic_path(path, mode=0o600, exclusive=kept is None) as tmp:
            tmp.write_text(token + "\n")
    except FileExistsError:  # the other demo made it first: share its token
        kept = _kept_token(path)
        if not kept:
            raise
        return kept
    return token


def _kept_token(path: Path) -> str | None:
    """The token in the file; None where there is no file, "" where it is empty."""
    try:
        return path.read_text().strip()
    except FileNotFoundError:
        return None


def _lan_address() -> str | None:
    """This machine's address on its default route (no packet is sent: a UDP socket only picks a route)."""
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.connect(("192.0.2.1", 9))  # TEST-NET-1: never routed anywhere, only used to pick the interface
            return s.getsockname()[0]
    except OSError:
        return None


def demo_urls(host: str, port: int, token: str | None, public_url: str | None = None) -> list[tuple[str, str]]:
    """[(label, url)]: the Predict page here, the Live page, and for a remote demo the share link:
    on ``public_url`` when it is set (a reverse proxy's or a container's published address),
    else on this machine's address."""
    q = f"?token={quote(token)}" if token else ""
    # a wildcard answers on 127.0.0.1; another loopback address (127.0.0.2, ::1) only on itself
    local = "127.0.0.1" if host in ("0.0.0.0", "::", "", "localhost") else url_host(host)
    urls = [("Predict", f"http://{local}:{port}/{q}"), ("Live", f"http://{local}:{port}/live{q}")]
    if public_url:
        urls.append(("Share (carries the token)" if token else "Public", f"{public_url.rstrip('/')}/{q}"))
    elif not is_loopback(host):
        shared = _lan_address() if host in ("0.0.0.0", "::", "") else host
        if shared:
            urls.append(("Share (carries the token)", f"http://{url_host(shared)}:{port}/{q}"))
    return urls
