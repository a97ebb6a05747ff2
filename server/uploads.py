"""Reading request bodies with their size limit enforced while they stream in, not after."""

from __future__ import annotations

from collections.abc import AsyncIterator

from fastapi import HTTPException, Request


class TooLarge(Exception):
    pass


def _check_declared(request: Request, limit: int, what: str) -> None:
    declared = request.headers.get("content-length")
    if declared is not None:
        try:
            n = int(declared)
        except ValueError:
            raise HTTPException(400, "Content-Length is not a number") from None
        if n > limit:
            raise HTTPException(413, f"the {what} is {n} bytes; the most this server accepts is {limit} bytes")


async def limited_stream(request: Request, limit: int, what: str = "upload") -> AsyncIterator[bytes]:
    """The body's chunks; raises 413 as soon as more than ``limit`` bytes arrived (or are announced)."""
    _check_declared(request, limit, what)
    n = 0
    async for chunk in request.stream():
        n += len(chunk)
        if n > limit:
            raise TooLarge(f"the {what} is over {limit} bytes, the most this server accepts")
        yield chunk


async def read_limited_body(request: Request, limit: int) -> bytes:
    parts = []
    try:
        async for chunk in limited_stream(request, limit, "request body"):
            parts.append(chunk)
    except TooLarge as exc:
        raise HTTPException(413, str(exc)) from None
    body = b"".join(parts)
    request._body = body  # later request.form() / .json() read this instead of the consumed stream
    return body
