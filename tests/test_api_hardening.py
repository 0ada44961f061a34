"""The TSO API on a plant network: the real server (``python -m windfarm_apc_services.tso_api``,
uvicorn) over real sockets, checked against clients that misbehave.

- at most ``max_concurrent_requests`` requests in flight in each pool (writes, reads, probes);
  the next of a full pool is a 503 with Retry-After at once, and the slots come back when the
  requests end; a request without the write token is a 401 before it takes a slot or its body
  is read, so a crowd of slow clients without it cannot keep the TSO's stop out;
- at most ``max_stream_clients`` clients of ``/v1/farm/stream``; the next is a 503;
- a client that opens a connection and sends nothing, or trickles its body, is cut within
  ``request_read_timeout_s``; an idle keep-alive connection within ``keep_alive_timeout_s``;
- metrics are labelled only by known methods and route templates (else ``other``);
- a Host header not in the allowed list is a 400;
- with a read token set, every GET but ``/healthz`` needs it (or the write token), and it is in
  no log;
- ``/docs`` loads nothing from outside the server.

The limited server takes its settings from ``WINDFARM_APC_*`` environment variables.
"""

from __future__ import annotations

import re
import socket
import time
import uuid
from collections.abc import Iterator
from dataclasses import dataclass
from html.parser import HTMLParser
from urllib.parse import urljoin, urlsplit

import httpx
import pytest
from conftest import Processes

from windfarm_apc.base.zenoh_config import free_tcp_port

TOKEN = "hardening-" + uuid.uuid4().hex
READ_TOKEN = "reader-" + uuid.uuid4().hex
MAX_CONCURRENT = 4
MAX_STREAMS = 2
READ_TIMEOUT_S = 2.0
KEEP_ALIVE_S = 1
DEFAULT_READ_TIMEOUT_S = 5.0  # the setting's default


@dataclass
class Server:
    url: str
    port: int
    tracker: Processes
    process: object
    headers: dict[str, str]

    def client(self, **kwargs) -> httpx.Client:
        return httpx.Client(base_url=self.url, headers=self.headers, timeout=10.0, **kwargs)


def _start(zenoh_router, env: dict[str, str]) -> Iterator[Server]:
    port = free_tcp_port()
    tracker = Processes()
    try:
        process = tracker.python_module(
            "windfarm_apc_services.tso_api",
            "--zenoh-connect",
            zenoh_router.endpoint,
            "--farm-id",
            "harden" + uuid.uuid4().hex[:10],
            "--installed-capacity-mw",
            "30",
            "--api-port",
            str(port),
            "--ack-timeout-s",
            "0",
            "--stream-period-s",
            "0.1",
            "--log-level",
            "INFO",
            env={"WINDFARM_APC_API_TOKEN": TOKEN, **env},
        )
        tracker.reader(process).wait_for_event("ready", 30.0)
        headers = {"Authorization": f"Bearer {READ_TOKEN}"} if env else {}
        yield Server(f"http://127.0.0.1:{port}", port, tracker, process, headers)
    finally:
        codes = tracker.stop_all()
    assert codes == [0], codes
    for text in tracker.logs().values():
        assert TOKEN not in text and READ_TOKEN not in text, "a token is in the API's log"


@pytest.fixture(scope="module")
def default_api(zenoh_router) -> Iterator[Server]:
    """The API as ``up`` starts it: every new setting at its default."""
    yield from _start(zenoh_router, {})


@pytest.fixture(scope="module")
def limited_api(zenoh_router) -> Iterator[Server]:
    """Small limits and a read token, from the environment."""
    yield from _start(
        zenoh_router,
        {
            "WINDFARM_APC_MAX_CONCURRENT_REQUESTS": str(MAX_CONCURRENT),
            "WINDFARM_APC_MAX_STREAM_CLIENTS": str(MAX_STREAMS),
            "WINDFARM_APC_REQUEST_READ_TIMEOUT_S": str(READ_TIMEOUT_S),
            "WINDFARM_APC_KEEP_ALIVE_TIMEOUT_S": str(KEEP_ALIVE_S),
            "WINDFARM_APC_API_READ_TOKEN": READ_TOKEN,
        },
    )


def _connect(server: Server) -> socket.socket:
    sock = socket.create_connection(("127.0.0.1", server.port), timeout=10.0)
    return sock


def _wait_closed(sock: socket.socket, timeout_s: float) -> tuple[float, bytes]:
    """Read until the server closes the connection; (seconds it took, what it sent)."""
    start = time.monotonic()
    sock.settimeout(timeout_s)
    received = b""
    try:
        while True:
            data = sock.recv(4096)
            if not data:
                break
            received += data
    except TimeoutError:
        pytest.fail(f"the server kept the connection open for {timeout_s} s")
    except ConnectionResetError:
        pass
    return time.monotonic() - start, received


def _slow_request(server: Server, token: str | None = TOKEN) -> socket.socket:
    """A write whose body never comes in full: it stays in flight until the read timeout
    (``token`` None: it carries none)."""
    sock = _connect(server)
    authorization = f"Authorization: Bearer {token}\r\n" if token is not None else ""
    sock.sendall(
        (
            "POST /v1/setpoints HTTP/1.1\r\n"
            f"Host: 127.0.0.1:{server.port}\r\n"
            f"{authorization}"
            "Content-Type: application/json\r\n"
            "Content-Length: 100\r\n\r\n{"
        ).encode()
    )
    return sock


def _wait_for_status(client: httpx.Client, path: str, code: int, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while (status := client.get(path).status_code) != code:
        assert time.monotonic() < deadline, f"{path} still {status}"
        time.sleep(0.1)


# ---------------------------------------------------------------------------- concurrency


def _stop(client: httpx.Client) -> httpx.Response:
    return client.post("/v1/setpoints/stop", headers={"Authorization": f"Bearer {TOKEN}"}, json={})


def test_requests_beyond_the_concurrency_limit_get_503_at_once(limited_api):
    with limited_api.client() as client:
        _wait_for_status(client, "/healthz", 200, 10.0)
        slow = [_slow_request(limited_api) for _ in range(MAX_CONCURRENT)]
        try:
            time.sleep(0.3)  # every slow request is in flight
            start = time.monotonic()
            response = _stop(client)
            assert response.status_code == 503, response.text
            assert time.monotonic() - start < 1.0
            assert int(response.headers["Retry-After"]) >= 1
            # the writes' pool is full, not the others'
            assert client.get("/healthz").status_code == 200
        finally:
            for sock in slow:
                sock.close()
        # the slots are freed when the requests end
        _wait_for(lambda: _stop(client).status_code != 503, 5.0)
        metrics = client.get("/metrics").text
        assert 'status="503"' in metrics


def _wait_for(condition, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline, "not within the time"
        time.sleep(0.1)


def test_slow_clients_without_the_token_cannot_keep_the_tsos_stop_out(default_api):
    # Before: the slot was taken before the token was checked, while the body was read; 32
    # slow-body POSTs without a token made the TSO's heartbeat and /healthz answer 503.
    crowd = [_slow_request(default_api, token=None) for _ in range(64)]
    try:
        time.sleep(0.5)  # every one of them sent its head
        with default_api.client() as client:
            start = time.monotonic()
            response = _stop(client)
            elapsed_s = time.monotonic() - start
            assert response.status_code < 300, response.text
            assert elapsed_s < 1.0, elapsed_s
            assert client.post("/v1/setpoints/stop").status_code == 401  # no token
            client.request(
                "DELETE", "/v1/setpoints/stop", headers={"Authorization": f"Bearer {TOKEN}"}
            )
        for sock in crowd[:8]:  # each was answered 401 at once, its body never waited for
            sock.settimeout(2.0)
            assert sock.recv(64).startswith(b"HTTP/1.1 401"), "not refused at once"
    finally:
        for sock in crowd:
            sock.close()


def test_a_trickled_body_is_cut_within_the_read_timeout(limited_api):
    sock = _slow_request(limited_api)
    with sock:
        start = time.monotonic()
        sock.settimeout(READ_TIMEOUT_S + 5.0)
        received = b""
        try:
            while time.monotonic() - start < READ_TIMEOUT_S + 5.0:
                sock.sendall(b" ")  # one body byte a second: never done
                sock.settimeout(1.0)
                try:
                    data = sock.recv(4096)
                except TimeoutError:
                    continue
                if not data:
                    break
                received += data
        except (BrokenPipeError, ConnectionResetError):
            pass
        elapsed = time.monotonic() - start
    assert elapsed < READ_TIMEOUT_S + 2.0, elapsed
    assert received == b"" or received.startswith(b"HTTP/1.1 408"), received


def test_a_client_that_sends_nothing_is_cut_within_the_default_read_timeout(default_api):
    with _connect(default_api) as sock:
        elapsed, received = _wait_closed(sock, DEFAULT_READ_TIMEOUT_S + 5.0)
    assert elapsed < DEFAULT_READ_TIMEOUT_S + 2.0, elapsed
    assert received == b"", received  # nothing was asked: nothing answered


def test_a_half_sent_request_head_is_cut_with_408(limited_api):
    with _connect(limited_api) as sock:
        sock.sendall(b"GET /healthz HTTP/1.1\r\nHost: 127.0.0.1\r\n")  # never ends
        elapsed, received = _wait_closed(sock, READ_TIMEOUT_S + 5.0)
    assert elapsed < READ_TIMEOUT_S + 2.0, elapsed
    assert received.startswith(b"HTTP/1.1 408"), received


def test_an_idle_keep_alive_connection_is_closed(limited_api):
    with _connect(limited_api) as sock:
        sock.sendall(
            f"GET /healthz HTTP/1.1\r\nHost: 127.0.0.1:{limited_api.port}\r\n\r\n".encode()
        )
        start = time.monotonic()
        sock.settimeout(KEEP_ALIVE_S + 5.0)
        received = b""
        while True:
            data = sock.recv(4096)
            if not data:
                break
            received += data
        elapsed = time.monotonic() - start
    assert received.startswith(b"HTTP/1.1 200"), received
    assert elapsed < KEEP_ALIVE_S + 1.5, elapsed


# ---------------------------------------------------------------------------- streams


def test_stream_clients_beyond_the_cap_get_503(limited_api):
    with limited_api.client() as client:
        _wait_for_status(client, "/healthz", 200, 10.0)
        streams, lines = [], []
        try:
            for _ in range(MAX_STREAMS):
                stream = client.stream("GET", "/v1/farm/stream")
                response = stream.__enter__()
                streams.append(stream)
                assert response.status_code == 200
                # the first line: it is streaming (the iterator kept: closing it ends the stream)
                lines.append(response.iter_lines())
                assert next(lines[-1]) == "retry: 1000"
            with client.stream("GET", "/v1/farm/stream") as extra:
                assert extra.status_code == 503
                assert int(extra.headers["Retry-After"]) >= 1
            assert client.get("/healthz").status_code == 200  # other requests still served
        finally:
            for stream in streams:
                stream.__exit__(None, None, None)
        # a stream that ended gives its place back
        deadline = time.monotonic() + 5.0
        while True:
            with client.stream("GET", "/v1/farm/stream", params={"limit": 1}) as response:
                if response.status_code == 200:
                    break
            assert time.monotonic() < deadline, "the stream slots were never given back"
            time.sleep(0.1)


# ---------------------------------------------------------------------------- metrics


def test_metrics_label_only_known_methods_and_routes(default_api):
    with default_api.client() as client:
        for path in ("/random/1234", f"/random/{uuid.uuid4().hex}", "/v1/farm/x"):
            assert client.get(path).status_code == 404
        assert client.request("FOO", "/v1/farm").status_code in (400, 405, 501)
        assert client.request("FOO", "/zz/unknown").status_code in (400, 404, 405, 501)
        assert client.get("/healthz").status_code == 200
        text = client.get("/metrics").text
    labels = re.findall(
        r'^windfarm_apc_api_requests_total\{method="([^"]*)",route="([^"]*)",status="\d+"\}',
        text,
        re.MULTILINE,
    )
    assert labels, text
    methods = {m for m, _ in labels}
    routes = {r for _, r in labels}
    assert methods <= {"GET", "HEAD", "POST", "PUT", "DELETE", "OPTIONS", "PATCH", "other"}
    assert "other" in methods
    assert "/healthz" in routes and "other" in routes
    assert not any("random" in r or r.endswith("/x") or "zz" in r for r in routes), routes


# ---------------------------------------------------------------------------- host header


@pytest.mark.parametrize("host", ["evil.example", "evil.example:8000", "10.1.2.3"])
def test_a_host_not_allowed_is_400(default_api, host):
    with default_api.client() as client:
        assert client.get("/healthz", headers={"Host": host}).status_code == 400


@pytest.mark.parametrize("host", ["127.0.0.1", "localhost", "127.0.0.1:{port}", "localhost:{port}"])
def test_the_default_hosts_are_allowed(default_api, host):
    with default_api.client() as client:
        response = client.get("/healthz", headers={"Host": host.format(port=default_api.port)})
        assert response.status_code == 200


# ---------------------------------------------------------------------------- read token


@pytest.mark.parametrize("path", ["/v1/farm", "/v1/farm/stream", "/metrics", "/openapi.json"])
def test_with_a_read_token_every_get_needs_it(limited_api, path):
    with httpx.Client(base_url=limited_api.url, timeout=10.0) as anonymous:
        for headers in ({}, {"Authorization": "Bearer wrong"}, {"Authorization": READ_TOKEN}):
            with anonymous.stream("GET", path, headers=headers) as response:
                assert response.status_code == 401, (path, headers, response.status_code)
                text = response.read().decode()
            assert READ_TOKEN not in text and TOKEN not in text
        assert anonymous.get("/healthz").status_code == 200
        for token in (READ_TOKEN, TOKEN):
            headers = {"Authorization": f"Bearer {token}"}
            with anonymous.stream("GET", path, headers=headers) as response:  # the stream: endless
                assert response.status_code in (200, 503), (path, response.status_code)


def test_without_a_read_token_reads_are_open(default_api):
    with default_api.client() as client:
        assert client.get("/metrics").status_code == 200
        assert client.get("/openapi.json").status_code == 200
        assert client.get("/v1/farm").status_code == 503  # no farm: but not refused


# ---------------------------------------------------------------------------- /docs


class _Links(HTMLParser):
    def __init__(self) -> None:
        super().__init__()
        self.urls: list[str] = []

    def handle_starttag(self, tag, attrs) -> None:
        for name, value in attrs:
            if name in ("src", "href") and value:
                self.urls.append(value)


def test_docs_load_nothing_from_outside(default_api):
    with default_api.client() as client:
        page = client.get("/docs")
        assert page.status_code == 200
        parser = _Links()
        parser.feed(page.text)
        assert len(parser.urls) >= 2, parser.urls  # the script and the style sheet at least
        for url in parser.urls:
            assert not urlsplit(url).netloc, f"/docs loads {url}"
            response = client.get(urljoin(f"{default_api.url}/docs", url))
            assert response.status_code == 200, url
        assert not re.search(r"https?://", page.text.split("<script>", 1)[-1]), page.text
        assert client.get("/openapi.json").status_code == 200
