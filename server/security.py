"""Access: bound to loopback the server is open; with a token, every route needs it.

The token goes as ``Authorization: Bearer T`` or, where a browser cannot set
headers (a WebSocket, a link to /docs), as the query parameter ``?token=T``.
A page opened with the right ``?token=T`` also gets it as an HttpOnly,
SameSite=Lax cookie (``mtnet_token``), so the page's own requests, its
viser iframe and its WebSockets carry it without putting it in every URL.
Lax, not Strict: a link to ``/?job=ID`` followed from another site (a chat, a
mail) is a top-level GET and carries it; a cross-site POST, fetch or iframe
does not. A WebSocket handshake is a GET too, so a WebSocket that comes with
the cookie alone must also come from a page of this server: its ``Origin``
must name the host it was sent to (a browser always sends ``Origin`` on a
WebSocket; a program that sends none holds the token itself). Checked in one
ASGI middleware, for HTTP and WebSocket alike, so no route can forget it.
Comparison in constant time.
"""

from __future__ import annotations

import hmac
import json
import logging
import re
from urllib.parse import parse_qs, unquote_plus

COOKIE = "mtnet_token"
COOKIE_SAFE = re.compile(r"^[A-Za-z0-9._~+/=-]+$")  # a token that is a valid cookie value as it is
MISSING = "this server requires a token: send 'Authorization: Bearer TOKEN' (or ?token=TOKEN where headers cannot be set)"
WRONG = "the token is wrong"
CROSS_SITE = "a WebSocket from another site's page is refused: the cookie is this server's pages' own"


def token_from_scope(scope) -> tuple[str | None, str | None]:
    """The token a request brings and where it came from: ``header``,
    ``query`` or ``cookie``, tried in that order; (None, None) for none."""
    for name, value in scope.get("headers", []):
        if name == b"authorization":
            scheme, _, cred = value.decode("latin-1").partition(" ")
            if scheme.lower() == "bearer" and cred.strip():
                return cred.strip(), "header"
    qs = parse_qs(scope.get("query_string", b"").decode("latin-1"))
    if qs.get("token"):
        return qs["token"][0], "query"
    cookie = _cookie(scope)
    return (cookie, "cookie") if cookie is not None else (None, None)


def _cookie(scope) -> str | None:
    from http.cookies import CookieError, SimpleCookie

    for name, value in scope.get("headers", []):
        if name == b"cookie":
            try:
                jar = SimpleCookie(value.decode("latin-1"))
            except CookieError:
                continue
            if COOKIE in jar and jar[COOKIE].value:
                return jar[COOKIE].value
    return None


def _header(scope, name: bytes) -> str | None:
    for key, value in scope.get("headers", []):
        if key == name:
            return value.decode("latin-1")
    return None


def _netloc(scheme: str, netloc: str) -> str:
    """host[:port], lower case, without the scheme's default port."""
    netloc = netloc.lower()
    default = {"http": ":80", "ws": ":80", "https": ":443", "wss": ":443"}.get(scheme)
    return netloc[: -len(default)] if default and netloc.endswith(default) else netloc


def same_origin(scope) -> bool:
    """A WebSocket handshake sent by a page of this server, or by a program (no ``Origin``):
    its ``Origin`` names the host the handshake was sent to (``Host``, which a reverse proxy
    passes on: docs/deploy.md)."""
    from urllib.parse import urlsplit

    origin = _header(scope, b"origin")
    if origin is None:
        return True
    o = urlsplit(origin)
    host = _header(scope, b"host") or ""
    return bool(o.netloc) and _netloc(o.scheme, o.netloc) == _netloc(o.scheme, host)


class TokenMiddleware:
    def __init__(self, app, token: str | None, https: bool = False):
        self.app = app
        self.token = token
        self.https = https  # reached over HTTPS (its public URL says so): the cookie is then never sent in the clear

    async def __call__(self, scope, receive, send):
        if self.token is None or scope["type"] not in ("http", "websocket"):
            return await self.app(scope, receive, send)
        given, source = token_from_scope(scope)
        ok = given is not None and hmac.compare_digest(given.encode(), self.token.encode())
        # another site's page opening a socket with this browser's cookie (a WebSocket handshake is a GET: Lax lets it through)
        cross_site = ok and scope["type"] == "websocket" and source == "cookie" and not same_origin(scope)
        if ok and not cross_site:
            if scope["type"] == "http" and source == "query" and COOKIE_SAFE.match(self.token):
                return await self.app(scope, receive, self._set_cookie(send, secure=self.https or scope.get("scheme") == "https"))
            return await self.app(scope, receive, send)
        detail = CROSS_SITE if cross_site else MISSING if given is None else WRONG
        if scope["type"] == "http":
            if _wants_html(scope):  # a person at a browser: say it in words, not JSON
                body, ctype = _html(detail).encode(), b"text/html; charset=utf-8"
            else:
                body, ctype = json.dumps({"detail": detail}).encode(), b"application/json"
            await send({
                "type": "http.response.start", "status": 401,
                "headers": [(b"content-type", ctype), (b"www-authenticate", b"Bearer"),
                            (b"content-length", str(len(body)).encode())],
            })  # fmt: skip
            await send({"type": "http.response.body", "body": body})
            return
        # WebSocket: accept, say why, close with 1008 (policy violation); a browser cannot read a refused handshake
        msg = await receive()
        if msg["type"] != "websocket.connect":
            return
        await send({"type": "websocket.accept"})
        status = 403 if cross_site else 401
        await send({"type": "websocket.send", "text": json.dumps({"type": "error", "status": status, "detail": detail})})
        await send({"type": "websocket.close", "code": 1008, "reason": "unauthorized"})


    def _set_cookie(self, send, secure: bool):
        # Lax: see the module's docstring (links from other sites work; their POSTs and sockets do not)
        cookie = f"{COOKIE}={self.token}; Path=/; HttpOnly; SameSite=Lax{'; Secure' if secure else ''}".encode("latin-1")

        async def wrapped(message):
            if message["type"] == "http.response.start":
                message = {**message, "headers": [*message.get("headers", []), (b"set-cookie", cookie)]}
            await send(message)

        return wrapped


def _wants_html(scope) -> bool:
    for name, value in scope.get("headers", []):
        if name == b"accept":
            return b"text/html" in value
    return False


def _html(detail: str) -> str:
    return (
        "<!doctype html><meta charset=utf-8><meta name=viewport content='width=device-width'>"
        "<title>Mirror Touch: access token needed</title>"
        "<body style='font-family:system-ui,sans-serif;max-width:40em;margin:3em auto;padding:0 1em'>"
        "<h1>This demo needs its access token</h1>"
        f"<p>{'The token in this link is wrong.' if detail == WRONG else 'This server is shared with a token.'} "
        "Open the share link that <code>mtnet demo</code> printed (it ends in <code>?token=...</code>), "
        "or ask the person running the demo for it.</p></body>"
    )


class RedactTokenFilter(logging.Filter):
    """Keep the token out of the logs: a ``token`` query parameter, its name
    percent-encoded or not, in uvicorn's access and WebSocket lines (which hold the
    full path), and the value of an Authorization or Cookie header, which debug
    logging prints line by line. ``install`` puts it on uvicorn's handlers."""

    # a query parameter, after ? or &, or first in an ASGI scope's query_string (b'token=...')
    QUERY = re.compile(r"([?&]|b['\"])([^=&\s\"']+)=([^&\s]*?)(?=['\"]?(?:[,}\]&\s]|$))")
    # a header line as debug logging prints it ("< authorization: Bearer ..."), not free text
    HEADER_LINE = re.compile(r"(?im)^([<>] (?:authorization|cookie|set-cookie):[ \t]*)(\S.*)$")
    # a header in an ASGI scope or message at trace level: (b'authorization', b'...')
    HEADER_BYTES = re.compile(r"(?i)(b?['\"](?:authorization|cookie|set-cookie)['\"],\s*b?['\"])([^'\"]*)")
    COOKIE = re.compile(rf"({COOKIE}=)[^;\s'\"]*")

    @classmethod
    def redact(cls, text: str) -> str:
        def query(m: re.Match) -> str:
            return f"{m[1]}{m[2]}=***" if unquote_plus(m[2]).lower() == "token" else m[0]

        text = cls.HEADER_BYTES.sub(lambda m: m[1] + "***", cls.QUERY.sub(query, text))
        text = cls.COOKIE.sub(lambda m: m[1] + "***", text)
        return cls.HEADER_LINE.sub(lambda m: m[1] + "***", text)

    def filter(self, record: logging.LogRecord) -> bool:
        if record.name == "uvicorn.access" and isinstance(record.args, tuple):
            # uvicorn's access formatter unpacks the args, so they keep their shape
            record.args = tuple(self.redact(a) if isinstance(a, str) else a for a in record.args)
            return True
        try:
            message = record.getMessage()
        except (TypeError, ValueError):  # a malformed record: logging reports it as it is
            return True
        redacted = self.redact(message)
        if redacted != message:
            record.msg, record.args = redacted, ()
        return True

    @classmethod
    def install(cls) -> None:
        """On the handlers of uvicorn's loggers (and the root's), so that records
        propagating from child loggers pass it too; once."""
        for name in ("uvicorn", "uvicorn.error", "uvicorn.access", ""):
            for handler in logging.getLogger(name or None).handlers:
                if not any(isinstance(f, cls) for f in handler.filters):
                    handler.addFilter(cls())
