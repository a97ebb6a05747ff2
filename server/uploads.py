"""Reading request bodies with their size limit enforced while they stream in, not after."""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import AsyncIterator

from fastapi import HTTPException, Request


class TooLarge(Exception):
    pass


def _mib(n: int) -> str:
    return f"{n / 2**20:.1f} MiB"


def limit_words(limit: int, setting: str | None) -> str:
    """``limit`` in bytes and MiB, and the setting that raises it."""
    where = f"; the setting {setting}, MTNET_{setting.upper()}, raises it" if setting else ""
    return f"{limit} bytes ({_mib(limit)}), the most this server accepts{where}"


def _check_declared(request: Request, limit: int, what: str, setting: str | None) -> None:
    declared = request.headers.get("content-length")
    if declared is not None:
        try:
            n = int(declared)
        except ValueError:
            raise HTTPException(400, "Content-Length is not a number") from None
        if n > limit:
            raise HTTPException(413, f"the {what} is {n} bytes ({_mib(n)}), over {limit_words(limit, setting)}")


async def limited_stream(request: Request, limit: int, what: str = "upload", setting: str | None = None) -> AsyncIterator[bytes]:
    """The body's chunks; raises 413 as soon as more than ``limit`` bytes arrived (or are
    announced). ``setting`` names the server setting the answer points to."""
    _check_declared(request, limit, what, setting)
    n = 0
    async for chunk in request.stream():
        n += len(chunk)
        if n > limit:
            raise TooLarge(f"the {what} is over {limit_words(limit, setting)}")
        yield chunk


async def read_limited_body(request: Request, limit: int, setting: str | None = None) -> bytes:
    parts = []
    try:
        async for chunk in limited_stream(request, limit, "request body", setting):
            parts.append(chunk)
    except TooLarge as exc:
        raise HTTPException(413, str(exc)) from None
    body = b"".join(parts)
    request._body = body  # later request.form() / .json() read this instead of the consumed stream
    return body


class BodyLimitMiddleware:
    """413 for any request (but a video upload, which has its own limit) whose body is over
    ``limit`` bytes, or over its route's own limit in ``limits`` (path -> bytes): at once from
    Content-Length, or as soon as a chunked body passes it. The answer names the limit that
    applies to that route."""

    def __init__(self, app, limit: tuple[int, str], exempt: tuple[str, ...] = ("/v1/videos",), limits: dict[str, tuple[int, str]] | None = None):
        # each limit is (bytes, the setting that raises it)
        self.app, self.default_limit, self.exempt, self.limits = app, limit, exempt, dict(limits or {})

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http" or scope["path"] in self.exempt:
            return await self.app(scope, receive, send)
        limit, setting = self.limits.get(scope["path"], self.default_limit)
        for name, value in scope.get("headers", []):
            if name == b"content-length" and value.isdigit() and int(value) > limit:
                return await _too_large(send, limit, setting)
        seen = 0
        state = {"started": False, "rejected": False}

        async def counting_receive():
            nonlocal seen
            if state["rejected"]:
                return {"type": "http.disconnect"}
            msg = await receive()
            if msg["type"] == "http.request":
                seen += len(msg.get("body", b""))
                if seen > limit and not state["started"]:
                    # answer now; the app sees the client gone, and whatever it answers is dropped
                    state["rejected"] = True
                    await _too_large(send, limit, setting)
                    return {"type": "http.disconnect"}
            return msg

        async def guarded_send(msg):
            if state["rejected"]:
                return
            if msg["type"] == "http.response.start":
                state["started"] = True
            await send(msg)

        try:
            await self.app(scope, counting_receive, guarded_send)
        except asyncio.CancelledError:
            if not state["started"]:
                raise
            # A stopping server cancels the responses still open after its grace period (a page's
            # job-progress stream, which never ends by itself): end the response here, so that the
            # stop is one log line, not a traceback of every open page. The client reconnects.
            if (task := asyncio.current_task()) is not None:
                task.uncancel()
            with contextlib.suppress(Exception):
                await send({"type": "http.response.body", "body": b"", "more_body": False})
        except Exception:
            if not state["rejected"]:
                raise


async def _too_large(send, limit: int, setting: str) -> None:
    import json

    body = json.dumps({"detail": f"the request body is over {limit_words(limit, setting)}"}).encode()
    await send({"type": "http.response.start", "status": 413,
                "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode())]})  # fmt: skip
    await send({"type": "http.response.body", "body": body})
