"""The TSO API under property-based fuzzing (schemathesis, from the API's own OpenAPI schema),
over real HTTP to the API process, with a farm loop on the other side of Zenoh.

- With the valid token: no request, schema-valid or not (schemathesis' positive and negative
  modes), gets a 5xx; a write publishes exactly one command to the farm when it is answered
  2xx and none otherwise; schemathesis' response checks hold.
- Without it (no header, a wrong token, another scheme): no write gets a 2xx, none publishes
  anything, and the reference in force at the farm never changes.
- Bodies are size-limited however they come: declared, or chunked (no Content-Length) over a
  raw socket.

Bounded: a fixed number of examples, derandomised (the same cases every run), no deadline.
"""

from __future__ import annotations

import re
import socket
import time
import uuid
from collections import Counter
from collections.abc import Iterator

import httpx
import pytest
import schemathesis
from conftest import Processes
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st
from schemathesis import GenerationMode
from schemathesis.checks import positive_data_acceptance

from tests.support import LoopFarm
from windfarm_apc.base.quantities import MW
from windfarm_apc.base.zenoh_config import free_tcp_port
from windfarm_apc_services.tso_api.app import create_app

CAPACITY_MW = 30.0
DT_S = 0.05
MAX_BODY_BYTES = 4096
TOKEN = "fuzz-" + uuid.uuid4().hex
WRITES = {"POST", "PUT", "DELETE"}
BAD_AUTH = [
    {},
    {"Authorization": "Bearer wrong"},
    {"Authorization": f"Bearer {TOKEN[:-1]}"},
    {"Authorization": f"Bearer {TOKEN}x"},
    {"Authorization": f"bearer{TOKEN}"},
    {"Authorization": f"Basic {TOKEN}"},
    {"Authorization": "Bearer "},
    {"X-Api-Token": TOKEN},
]
# The event stream never ends without ?limit: tested in test_tso_api, not fuzzed.
SCHEMA = schemathesis.openapi.from_dict(create_app().openapi()).exclude(path="/v1/farm/stream")
WRITE_SCHEMA = SCHEMA.include(method=sorted(WRITES))


def _well_formed_writes() -> list[tuple[str, str, dict | None]]:
    """Every write of the API with the body of its first OpenAPI example (None: no body)."""
    writes = []
    for path, operations in create_app().openapi()["paths"].items():
        for method, operation in operations.items():
            if method.upper() in WRITES:
                content = operation.get("requestBody", {}).get("content", {})
                examples = content.get("application/json", {}).get("examples") or {}
                body = next(iter(examples.values()))["value"] if examples else None
                writes.append((method.upper(), path, body))
    return writes


WELL_FORMED_WRITES = _well_formed_writes()
# A body over the size limit is refused with 413 before it is parsed: a rejection too.
_rejection = SCHEMA.config.checks.negative_data_rejection
_rejection.expected_statuses = [*_rejection.expected_statuses, "413"]
FUZZ = settings(
    max_examples=150,
    deadline=None,
    derandomize=True,
    database=None,
    phases=[Phase.explicit, Phase.generate],
    suppress_health_check=list(HealthCheck),
)


# status codes met, per fuzz test and operation: the ``seen`` fixture checks, once the module's
# tests are done, that each fuzz test that ran was not vacuous (whatever order they ran in)
SEEN: dict[str, Counter[tuple[str, int]]] = {"no token": Counter(), "token": Counter()}


def _cases(schema) -> st.SearchStrategy:
    return st.one_of(
        schema.as_strategy(generation_mode=GenerationMode.POSITIVE),
        schema.as_strategy(generation_mode=GenerationMode.NEGATIVE),
    )


class Api:
    def __init__(self, url: str, farm: LoopFarm) -> None:
        self.url = url
        self.farm = farm
        self.http = httpx.Client(base_url=url, timeout=10.0)

    def published(self) -> int:
        """Messages the API published to the farm (its /metrics): each comes from a write
        (the API sends no heartbeat of its own)."""
        text = self.http.get("/metrics").text
        pattern = r'^windfarm_apc_api_commands_published_total\{type="(\w+)"\} ([0-9.e+]+)$'
        return sum(int(float(n)) for _, n in re.findall(pattern, text, re.MULTILINE))


@pytest.fixture(scope="module")
def api(zenoh_router) -> Iterator[Api]:
    farm_id = "fuzz" + uuid.uuid4().hex[:10]
    port = free_tcp_port()
    tracker = Processes()
    with LoopFarm(zenoh_router.endpoint, farm_id, capacity_w=CAPACITY_MW * MW, dt_s=DT_S) as farm:
        try:
            process = tracker.python_module(
                "windfarm_apc_services.tso_api",
                "--zenoh-connect",
                zenoh_router.endpoint,
                "--farm-id",
                farm_id,
                "--installed-capacity-mw",
                str(CAPACITY_MW),
                "--api-port",
                str(port),
                "--ack-timeout-s",
                "0",
                "--max-body-bytes",
                str(MAX_BODY_BYTES),
                "--no-access-log",
                "--log-level",
                "WARNING",
                env={"WINDFARM_APC_API_TOKEN": TOKEN},
            )
            tracker.reader(process).wait_for_event("ready", 30.0)
            api = Api(f"http://127.0.0.1:{port}", farm)
            deadline = time.monotonic() + 10.0
            while api.http.get("/v1/farm").status_code != 200:
                assert time.monotonic() < deadline, "the API never saw the farm state"
                time.sleep(0.05)
            yield api
            _check_not_vacuous(api)
            api.http.close()
        finally:
            codes = tracker.stop_all()
    assert codes == [0], codes


def _quiet(api: Api) -> tuple[int, int]:
    """Wait until what an earlier test sent has reached the farm (the API's published count and
    the farm's handled count stand still); both counts then."""
    before = (api.published(), api.farm.commands())
    while True:
        time.sleep(6 * DT_S)
        now = (api.published(), api.farm.commands())
        if now == before:
            return now
        before = now


@pytest.fixture
def quiet_farm(api) -> Api:
    """The API with nothing of an earlier test still on its way to the farm."""
    _quiet(api)
    return api


@FUZZ
@given(case=_cases(WRITE_SCHEMA), auth=st.sampled_from(BAD_AUTH))
def test_without_the_token_no_write_gets_through(quiet_farm, case, auth) -> None:
    api = quiet_farm
    before_published, before_applied = api.published(), api.farm.commands()
    response = case.call(base_url=api.url, headers=auth, timeout=10)
    SEEN["no token"][(f"{case.method.upper()} {case.path}", response.status_code)] += 1
    # refused: 401, or already 400/413/422 for a body that cannot be read at all
    assert 400 <= response.status_code < 500, (case.as_curl_command(), response.status_code)
    assert api.published() == before_published
    assert api.farm.commands() == before_applied


def test_without_the_token_nothing_reaches_the_farm(api) -> None:
    """A well-formed write of every kind without the token: refused, nothing published, nothing
    applied by the farm (the fuzz test above checks the same for each of its examples)."""
    before = _quiet(api)
    for method, path, body in WELL_FORMED_WRITES:
        for auth in BAD_AUTH:
            if any(value != value.strip() for value in auth.values()):
                continue  # httpx refuses to send it (the fuzz test sends it raw)
            response = api.http.request(method, path, json=body, headers=auth)
            assert response.status_code == 401, (method, path, auth, response.text)
    time.sleep(3 * DT_S)
    assert (api.published(), api.farm.commands()) == before


@FUZZ
@given(case=_cases(SCHEMA))
def test_with_the_token_no_5xx_and_only_accepted_writes_publish(api, case) -> None:
    before = api.published()
    response = case.call(base_url=api.url, headers={"Authorization": f"Bearer {TOKEN}"}, timeout=10)
    SEEN["token"][(f"{case.method.upper()} {case.path}", response.status_code)] += 1
    assert response.status_code < 500, (case.as_curl_command(), response.text)
    published = api.published() - before
    accepted = case.method.upper() in WRITES and response.status_code in (200, 202)
    assert published == (1 if accepted else 0), (
        case.as_curl_command(),
        response.status_code,
        published,
    )
    # schemathesis' checks (documented status codes, response schemas, content types, negative
    # data rejected), but for positive_data_acceptance: limits that depend on the installed
    # capacity (a setting) are not in the static schema, so a schema-valid 31 MW is a 422
    case.validate_response(response, excluded_checks=[positive_data_acceptance])


def _check_not_vacuous(api: Api) -> None:
    """Each fuzz run that ran covered most writes (which ones depends on the examples drawn;
    every write without the token is sent by test_without_the_token_nothing_reaches_the_farm);
    the authorised one got writes accepted (and applied by the farm) and writes refused, and the
    other was refused for the token."""
    for name, seen in SEEN.items():
        if not seen:
            continue  # not selected in this session
        writes = {op for op, _ in seen if op.split(" ")[0] in WRITES}
        assert len(writes) >= len(WELL_FORMED_WRITES) // 2, (name, sorted(writes))
    if SEEN["token"]:
        accepted = sum(
            n for (op, code), n in SEEN["token"].items() if code in (200, 202) and op[0] in "PD"
        )
        refused = sum(n for (_, code), n in SEEN["token"].items() if code in (400, 413, 422))
        assert accepted >= 20 and refused >= 20, SEEN["token"]
        assert api.farm.commands() >= 10  # what was accepted did reach the farm
    if SEEN["no token"]:
        refused = sum(n for (_, code), n in SEEN["no token"].items() if code == 401)
        assert refused >= 50, SEEN["no token"]
    print("\nfuzzing statuses:", {k: dict(v) for k, v in SEEN.items()})


# ---------------------------------------------------------------------------- body size


def _raw_request(port: int, head: str, chunks: list[bytes]) -> str:
    """Send a request head and body chunks over a socket; the status line of the answer."""
    with socket.create_connection(("127.0.0.1", port), timeout=5.0) as sock:
        sock.sendall(head.encode())
        try:
            for chunk in chunks:
                sock.sendall(chunk)
        except (BrokenPipeError, ConnectionResetError):
            pass  # the server answered and closed before the whole body was sent
        answer = b""
        while b"\r\n" not in answer:
            data = sock.recv(4096)
            if not data:
                break
            answer += data
    return answer.split(b"\r\n", 1)[0].decode()


def _chunked(body: bytes, size: int = 1000) -> list[bytes]:
    parts = [body[i : i + size] for i in range(0, len(body), size)]
    return [b"%x\r\n%s\r\n" % (len(p), p) for p in parts] + [b"0\r\n\r\n"]


def test_bodies_are_size_limited_declared_or_chunked(api) -> None:
    port = int(api.url.rsplit(":", 1)[1])
    points = ",".join(f'{{"offset_s": {i}, "power_mw": 5.0}}' for i in range(300))
    big = f'{{"kind": "points", "points": [{points}]}}'.encode()
    small = b'{"kind": "points", "points": [{"offset_s": 0, "power_mw": 5.0}]}'
    assert len(big) > MAX_BODY_BYTES > len(small)
    head = (
        "POST /v1/schedule HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/json\r\n"
        f"Authorization: Bearer {TOKEN}\r\nConnection: close\r\n"
    )
    before = api.published()
    # chunked (no Content-Length): refused while it streams in
    assert (
        _raw_request(port, head + "Transfer-Encoding: chunked\r\n\r\n", _chunked(big))
        == "HTTP/1.1 413 Request Entity Too Large"
    )
    # a declared length over the limit: refused before the body is read
    assert (
        _raw_request(port, head + f"Content-Length: {len(big)}\r\n\r\n", [big])
        == "HTTP/1.1 413 Request Entity Too Large"
    )
    # an endless chunked body is cut off too (the server does not wait for the end)
    endless = [b"%x\r\n%s\r\n" % (1000, b" " * 1000)] * 1000
    assert _raw_request(port, head + "Transfer-Encoding: chunked\r\n\r\n", endless).endswith(
        "413 Request Entity Too Large"
    )
    assert api.published() == before
    # the same request under the limit, chunked, goes through
    assert (
        _raw_request(port, head + "Transfer-Encoding: chunked\r\n\r\n", _chunked(small, 16))
        == "HTTP/1.1 202 Accepted"
    )
    assert api.published() == before + 1
    # and the server still serves
    assert api.http.get("/healthz").status_code == 200
