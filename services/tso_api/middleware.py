"""ASGI middleware of the TSO API: the request body size limit (413), the bound on requests in
flight (503), the Host header check (400) and the tokens (401): the read token of the GETs, the
write token of every other method.

The tokens are checked before a request takes a slot or its body is read, and the slots are
pooled by kind (writes, reads, liveness probes): a crowd of clients without the write token,
or of readers, cannot hold the slots the TSO's writes need.

Each takes what it needs from the settings through a callable, read when a request comes (the
settings are a dependency the node and the tests replace after the app is made)."""

from __future__ import annotations

import json
from collections.abc import Awaitable, Callable, Sequence

from starlette.middleware.trustedhost import TrustedHostMiddleware
from starlette.routing import BaseRoute, Match

__all__ = ["BodySizeLimit", "ConcurrencyLimit", "HostCheck", "TokenCheck"]

RETRY_AFTER_S = 1  # what a 503 for too many requests tells the client to wait
# the GETs anyone may make even with a read token set: liveness probes carry no token
OPEN_READS = frozenset({"/healthz"})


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


# the methods that change something: they need the write token (any other method is a 405)
WRITE_METHODS = frozenset({"POST", "PUT", "PATCH", "DELETE"})


def _is_write(scope: dict) -> bool:
    return scope.get("method") in WRITE_METHODS


def request_pool(scope: dict) -> str:
    """The pool of slots a request takes: ``write`` (:data:`WRITE_METHODS`, its token already
    checked), ``probe`` (:data:`OPEN_READS`) or ``read`` (every other)."""
    if _is_write(scope):
        return "write"
    return "probe" if scope.get("path") in OPEN_READS else "read"


class ConcurrencyLimit:
    """ASGI middleware: at most ``max_requests()`` HTTP requests in flight in each pool
    (:func:`request_pool`; from the head read to the response's end, an event stream
    included); the next of a full pool is answered 503 with Retry-After at once, without
    reaching the app."""

    def __init__(
        self, app: Callable[..., Awaitable[None]], max_requests: Callable[[], int]
    ) -> None:
        self.app = app
        self.max_requests = max_requests
        # per pool; the event loop's thread only: no lock
        self.in_flight: dict[str, int] = {"write": 0, "read": 0, "probe": 0}

    async def __call__(self, scope: dict, receive: Callable, send: Callable) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        limit = self.max_requests()
        pool = request_pool(scope)
        if self.in_flight[pool] >= limit:
            await _plain_error(
                send,
                503,
                f"more than {limit} {pool} requests in flight: retry in {RETRY_AFTER_S} s",
                retry_after_s=RETRY_AFTER_S,
            )
            return
        self.in_flight[pool] += 1
        try:
            await self.app(scope, receive, send)
        finally:
            self.in_flight[pool] -= 1


class HostCheck:
    """ASGI middleware: a request whose Host header is not in ``allowed_hosts()`` is a 400
    (starlette's TrustedHostMiddleware, made at the first request from the settings then)."""

    def __init__(
        self, app: Callable[..., Awaitable[None]], allowed_hosts: Callable[[], Sequence[str]]
    ) -> None:
        self.app = app
        self.allowed_hosts = allowed_hosts
        self._check: TrustedHostMiddleware | None = None

    async def __call__(self, scope: dict, receive: Callable, send: Callable) -> None:
        if self._check is None:
            self._check = TrustedHostMiddleware(
                self.app, allowed_hosts=list(self.allowed_hosts()), www_redirect=False
            )
        await self._check(scope, receive, send)


class TokenCheck:
    """ASGI middleware: a request whose token does not open it is a 401 before it takes a slot
    or its body is read, and ``on_refused`` is called (the auth-failure counter).

    ``read_allowed(authorization)`` and ``write_allowed(authorization)`` get the Authorization
    header (None: none): the first judges a GET (or HEAD) other than :data:`OPEN_READS`, the
    second :data:`WRITE_METHODS` (it returns why a write is refused, None: allowed). The routes
    that write keep their own check too (``security.require_token``). ``routes()``: the app's
    routes, so that a refused request is counted under its route template.
    """

    def __init__(
        self,
        app: Callable[..., Awaitable[None]],
        read_allowed: Callable[[str | None], bool],
        write_allowed: Callable[[str | None], str | None],
        on_refused: Callable[[], None],
        routes: Callable[[], Sequence[BaseRoute]] = tuple,
    ) -> None:
        self.app = app
        self.read_allowed = read_allowed
        self.write_allowed = write_allowed
        self.on_refused = on_refused
        self.routes = routes

    def _label_route(self, scope: dict) -> None:
        for route in self.routes():
            match, _ = route.matches(scope)
            if match == Match.FULL:
                scope["route"] = route
                return

    async def __call__(self, scope: dict, receive: Callable, send: Callable) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        header = dict(scope.get("headers") or []).get(b"authorization")
        authorization = header.decode("latin-1") if header is not None else None
        if _is_write(scope):
            refusal = self.write_allowed(authorization)
            if refusal is not None:
                self._label_route(scope)
                self.on_refused()
                await _plain_error(
                    send, 401, refusal, extra_headers=[(b"www-authenticate", b"Bearer")]
                )
                return
        elif scope.get("method") in ("GET", "HEAD") and scope.get("path") not in OPEN_READS:
            if not self.read_allowed(authorization):
                self.on_refused()
                await _plain_error(
                    send,
                    401,
                    "reads need the read token (WINDFARM_APC_API_READ_TOKEN) or the write "
                    "token as a bearer token",
                    extra_headers=[(b"www-authenticate", b"Bearer")],
                )
                return
        await self.app(scope, receive, send)


async def _plain_error(
    send: Callable,
    status_code: int,
    detail: str,
    *,
    retry_after_s: int | None = None,
    extra_headers: Sequence[tuple[bytes, bytes]] = (),
) -> None:
    body = json.dumps({"detail": detail}).encode()
    headers = [
        (b"content-type", b"application/json"),
        (b"content-length", str(len(body)).encode()),
        *extra_headers,
    ]
    if retry_after_s is not None:
        headers.append((b"retry-after", str(retry_after_s).encode()))
    await send({"type": "http.response.start", "status": status_code, "headers": headers})
    await send({"type": "http.response.body", "body": body})
