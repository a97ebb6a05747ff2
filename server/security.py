"""Access: bound to loopback the server is open; with a token, every route needs it.

The token goes as ``Authorization: Bearer T`` or, where a browser cannot set
headers (a WebSocket, a link to /docs), as the query parameter ``?token=T``.
Checked in one ASGI middleware, for HTTP and WebSocket alike, so no route can
forget it. Comparison in constant time.
"""

from __future__ import annotations

import hmac
import json
import logging
import re
from urllib.parse import parse_qs

MISSING = "this server requires a token: send 'Authorization: Bearer TOKEN' (or ?token=TOKEN where headers cannot be set)"
WRONG = "the token is wrong"


def token_from_scope(scope) -> str | None:
    for name, value in scope.get("headers", []):
        if name == b"authorization":
            scheme, _, cred = value.decode("latin-1").partition(" ")
            if scheme.lower() == "bearer" and cred.strip():
                return cred.strip()
    qs = parse_qs(scope.get("query_string", b"").decode("latin-1"))
    if qs.get("token"):
        return qs["token"][0]
    return None


class TokenMiddleware:
    def __init__(self, app, token: str | None):
        self.app = app
        self.token = token

    async def __call__(self, scope, receive, send):
        if self.token is None or scope["type"] not in ("http", "websocket"):
            return await self.app(scope, receive, send)
        given = token_from_scope(scope)
        if given is not None and hmac.compare_digest(given.encode(), self.token.encode()):
            return await self.app(scope, receive, send)
        detail = MISSING if given is None else WRONG
        if scope["type"] == "http":
            body = json.dumps({"detail": detail}).encode()
            await send({
                "type": "http.response.start", "status": 401,
                "headers": [(b"content-type", b"application/json"), (b"www-authenticate", b"Bearer"),
                            (b"content-length", str(len(body)).encode())],
            })  # fmt: skip
            await send({"type": "http.response.body", "body": body})
            return
        # WebSocket: accept, say why, close with 1008 (policy violation); a browser cannot read a refused handshake
        msg = await receive()
        if msg["type"] != "websocket.connect":
            return
        await send({"type": "websocket.accept"})
        await send({"type": "websocket.send", "text": json.dumps({"type": "error", "status": 401, "detail": detail})})
        await send({"type": "websocket.close", "code": 1008, "reason": "unauthorized"})


class RedactTokenFilter(logging.Filter):
    """Keep ``?token=...`` out of the access log (uvicorn logs the full path with its query)."""

    PATTERN = re.compile(r"(token=)[^&\s]*")

    def filter(self, record: logging.LogRecord) -> bool:
        if isinstance(record.args, tuple):
            record.args = tuple(self.PATTERN.sub(r"\1***", a) if isinstance(a, str) else a for a in record.args)
        return True
