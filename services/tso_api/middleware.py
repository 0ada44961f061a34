"""ASGI middleware of the TSO API: the request body size limit (413)."""

from __future__ import annotations

import json
from collections.abc import Awaitable, Callable

__all__ = ["BodySizeLimit"]


class BodySizeLimit:
    """ASGI middleware: a request body over ``max_bytes`` (declared or streamed) is a 413.

    The body is read here in full (it is small by then) and replayed to the app, so a body
    sent without Content-Length is refused before the app sees any of it.
    """

    def __init__(self, app: Callable[..., Awaitable[None]], max_bytes: Callable[[], int]) -> None:
        self.app = app
        self.max_bytes = max_bytes

    async def __call__(self, scope: dict, receive: Callable, send: Callable) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        limit = self.max_bytes()
        declared = dict(scope.get("headers") or []).get(b"content-length")
        if declared is not None:
            try:
                too_large = int(declared) > limit
            except ValueError:
                await _plain_error(send, 400, "invalid Content-Length")
                return
            if too_large:
                await _plain_error(send, 413, f"request body larger than {limit} bytes")
                return
        chunks: list[bytes] = []
        received = 0
        while True:
            message = await receive()
            if message["type"] != "http.request":  # the client left
                return
            chunk = message.get("body", b"")
            received += len(chunk)
            if received > limit:
                await _plain_error(send, 413, f"request body larger than {limit} bytes")
                return
            chunks.append(chunk)
            if not message.get("more_body", False):
                break
        replayed = False

        async def replay() -> dict:
            nonlocal replayed
            if not replayed:
                replayed = True
                return {"type": "http.request", "body": b"".join(chunks), "more_body": False}
            return await receive()

        await self.app(scope, replay, send)


async def _plain_error(send: Callable, status_code: int, detail: str) -> None:
    body = json.dumps({"detail": detail}).encode()
    await send(
        {
            "type": "http.response.start",
            "status": status_code,
            "headers": [
                (b"content-type", b"application/json"),
                (b"content-length", str(len(body)).encode()),
            ],
        }
    )
    await send({"type": "http.response.body", "body": body})
