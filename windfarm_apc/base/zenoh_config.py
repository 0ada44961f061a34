"""The Zenoh configuration of a session or router, and the TCP endpoints they use.

The one place a ``zenoh.Config`` is built: services (through
``windfarm_apc.base.settings.ServiceSettings.zenoh_config``), the in-process router and the
tests all take their config from :func:`zenoh_config`. The secured farm's links (mutual TLS,
the router's access control) are :func:`tls_json5`, :func:`farm_router_json5` and
:func:`farm_client_json5`: what ``up``, the tests and ``deploy/zenoh/*-secure.json5`` hold. A farm
spread over several sites meshes one router per site (:class:`MeshPeer`,
``deploy/multisite/``, docs/deployment.md).
"""

from __future__ import annotations

import contextlib
import json
import socket
import time
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import zenoh

from windfarm_apc.base.certs import CertificateSet

Mode = Literal["client", "peer", "router"]
TLS = "transport/link/tls"


def _insert(config: zenoh.Config, key: str, value: Any) -> None:
    try:
        config.insert_json5(key, json.dumps(value))
    except zenoh.ZError as error:
        raise ValueError(f"zenoh config {key} = {value!r} rejected: {error}") from None


# The largest message a session or router takes [bytes] (``transport/link/rx/max_message_size``,
# Zenoh's default 1 GiB): the project's messages are checked against protocol.MAX_PAYLOAD_BYTES
# (64 KiB) when decoded, but only after Zenoh reassembled them; this bound refuses a larger one
# while it is reassembled, at the router and at every session. Four times the payload bound:
# the largest legitimate message (a FarmState of 200 turbines, 31 KB) keeps its margin.
MAX_MESSAGE_BYTES = 4 * 64 * 1024
_ZENOH_DEFAULT_MAX_MESSAGE_BYTES = 1 << 30
MAX_MESSAGE_KEY = "transport/link/rx/max_message_size"


def zenoh_config(
    mode: Mode | None = "client",
    connect: Sequence[str] | None = None,
    listen: Sequence[str] | None = None,
    *,
    config_file: str | Path | None = None,
    connect_timeout_ms: int | None = None,
    lease_ms: int | None = None,
    reconnect_ms: int | None = None,
    multicast_scouting: bool | None = False,
    extra_json5: Mapping[str, Any] | None = None,
) -> zenoh.Config:
    """One Zenoh config builder for every service, router and test.

    Starts from ``config_file`` (JSON5) if given, else Zenoh's defaults; then every argument
    that is not None overrides it. ``multicast_scouting=False`` (the default) keeps a session
    from finding routers and peers of other processes on the machine: it talks only to the
    endpoints it is given. ``extra_json5`` maps config paths to values (JSON-encoded here),
    e.g. ``{"transport/link/tx/keep_alive": 4}``. A bad value raises ValueError naming the key.

    ``lease_ms`` is the lease this session *announces* (``transport/link/tx/lease``): the other
    end of each link closes it after that long without a message or keep-alive (sent every
    lease / ``keep_alive`` = 4), and a router then drops the session's liveliness tokens. So
    the router's lease bounds how fast its clients notice it is gone, and each client's lease
    how fast the router (and everyone through it) notices that client is gone. A closed TCP
    connection (a killed process) is noticed at once, whatever the lease.

    ``reconnect_ms``: a client that loses its router keeps its session and every declaration
    and retries (``connect/retry``) from every ``reconnect_ms``, doubling up to four times that;
    on reconnection its subscribers and tokens are declared again by Zenoh itself.

    Every config takes messages of at most :data:`MAX_MESSAGE_BYTES` (where the file or
    ``extra_json5`` sets no other bound).
    """
    if config_file is not None:
        path = Path(config_file)
        if not path.is_file():
            raise ValueError(f"config_file {str(path)!r} does not exist")
        try:
            config = zenoh.Config.from_file(str(path))
        except zenoh.ZError as error:
            raise ValueError(
                f"config_file {str(path)!r} is not a valid Zenoh config: {error}"
            ) from None
    else:
        config = zenoh.Config()
    if mode is not None:
        if mode not in ("client", "peer", "router"):
            raise ValueError(f"mode must be 'client', 'peer' or 'router', got {mode!r}")
        _insert(config, "mode", mode)
    if connect is not None:
        _insert(config, "connect/endpoints", [str(e) for e in connect])
    if listen is not None:
        _insert(config, "listen/endpoints", [str(e) for e in listen])
    if connect_timeout_ms is not None:
        if not (isinstance(connect_timeout_ms, int) and connect_timeout_ms >= -1):
            raise ValueError(f"connect_timeout_ms must be an int >= -1, got {connect_timeout_ms!r}")
        _insert(config, "connect/timeout_ms", connect_timeout_ms)
    if lease_ms is not None:
        if not (isinstance(lease_ms, int) and lease_ms >= 100):
            raise ValueError(f"lease_ms must be an int >= 100, got {lease_ms!r}")
        _insert(config, "transport/link/tx/lease", lease_ms)
    if reconnect_ms is not None:
        if not (isinstance(reconnect_ms, int) and reconnect_ms >= 10):
            raise ValueError(f"reconnect_ms must be an int >= 10, got {reconnect_ms!r}")
        _insert(
            config,
            "connect/retry",
            {
                "period_init_ms": reconnect_ms,
                "period_max_ms": 4 * reconnect_ms,
                "period_increase_factor": 2.0,
            },
        )
    if multicast_scouting is not None:
        _insert(config, "scouting/multicast/enabled", bool(multicast_scouting))
    if json.loads(config.get_json(MAX_MESSAGE_KEY)) == _ZENOH_DEFAULT_MAX_MESSAGE_BYTES:
        _insert(config, MAX_MESSAGE_KEY, MAX_MESSAGE_BYTES)
    for key, value in (extra_json5 or {}).items():
        _insert(config, key, value)
    return config


def tls_json5(
    root_ca: str | Path, certificate: str | Path, private_key: str | Path, *, serve: bool
) -> dict[str, Any]:
    """One end of a mutual-TLS link, as config paths (``zenoh_config(extra_json5=...)``).

    TLS only (``transport/link/protocols``: a plain ``tcp/`` link is refused), the peer must
    present a certificate signed by ``root_ca``; ``serve``: the router's end (its
    ``listen_*`` certificate), else a client's (``connect_*``).
    """
    end = "listen" if serve else "connect"
    return {
        "transport/link/protocols": ["tls"],
        f"{TLS}/root_ca_certificate": str(root_ca),
        f"{TLS}/{end}_certificate": str(certificate),
        f"{TLS}/{end}_private_key": str(private_key),
        f"{TLS}/enable_mtls": True,
    }


@dataclass(frozen=True)
class MeshPeer:
    """Another site's router, meshed with this one (both ``"mode": "router"``).

    ``name``: the common name of its server certificate; when it dials, it presents the client
    certificate ``link_identity(name)``, so either direction of the link identifies it.
    ``identities``: the services at its site, the only ones whose messages and liveliness
    tokens this router accepts from it. ``endpoint``: this router dials it there (TLS); None:
    it dials this router (one side dials, the other listens).
    """

    name: str
    identities: tuple[str, ...]
    endpoint: str | None = None


def link_identity(router_name: str) -> str:
    """The client certificate a router presents when it dials another site's router."""
    return f"{router_name}-link"


def mesh_access_control(section: Mapping[str, Any], peers: Sequence[MeshPeer]) -> dict[str, Any]:
    """``section`` (``access.access_control``) with a subject and policy per peer router.

    A peer router may read and be delivered everything of the farm, as any service, and publish
    (and declare the tokens of) what the services at its site may publish: the rules
    ``publish <identity>`` / ``token <identity>`` of the section. Each router checks its own
    clients' certificates; a peer's router cannot forward another site's messages either.
    """
    section = json.loads(json.dumps(section))  # a copy
    rule_ids = {rule["id"] for rule in section["rules"]}
    subjects = {subject["id"] for subject in section["subjects"]}
    for peer in peers:
        if peer.name in subjects:
            raise ValueError(f"peer router {peer.name!r} has the name of another subject")
        unknown = [i for i in peer.identities if i not in subjects]
        if unknown or not peer.identities:
            raise ValueError(
                f"peer router {peer.name!r}: its site's identities must be services of the "
                f"farm ({', '.join(sorted(subjects))}), got {list(peer.identities)}"
            )
        own = [
            rule
            for identity in peer.identities
            for rule in (f"publish {identity}", f"token {identity}")
            if rule in rule_ids
        ]
        section["subjects"].append(
            {"id": peer.name, "cert_common_names": [peer.name, link_identity(peer.name)]}
        )
        section["policies"].append(
            {"id": peer.name, "rules": ["read", "deliver", *own], "subjects": [peer.name]}
        )
        subjects.add(peer.name)
    return section


def farm_router_json5(
    pki: CertificateSet,
    turbine_ids: Sequence[str],
    *,
    router_name: str = "router",
    peers: Sequence[MeshPeer] = (),
    farm_id: str = "*",
) -> dict[str, Any]:
    """The secured farm's router: mutual TLS with ``pki``'s router certificate and the access
    control of a farm with ``turbine_ids`` (``windfarm_apc.base.access``).

    ``farm_id``: the farm the rules cover (``*``: any farm id; ``up`` names its own).
    ``peers``: the other sites' routers it is meshed with (:class:`MeshPeer`). It dials those
    with an endpoint, presenting ``pki``'s ``link_identity(router_name)`` client certificate,
    and checks their server certificate against the CA and the address dialed, as a client
    does; a peer that dials it is checked as a client is (the CA, then its common name).
    """
    from windfarm_apc.base.access import access_control

    config = {
        **tls_json5(
            pki.ca_certificate, pki.certificate(router_name), pki.key(router_name), serve=True
        ),
        "access_control": mesh_access_control(access_control(turbine_ids, farm_id=farm_id), peers),
    }
    dials = [str(peer.endpoint) for peer in peers if peer.endpoint is not None]
    if dials:
        link = link_identity(router_name)
        config[f"{TLS}/connect_certificate"] = str(pki.certificate(link))
        config[f"{TLS}/connect_private_key"] = str(pki.key(link))
        config["connect/endpoints"] = dials
    return config


def farm_client_json5(pki: CertificateSet, identity: str) -> dict[str, Any]:
    """A client of the secured farm's router with the certificate of ``identity``."""
    return tls_json5(pki.ca_certificate, pki.certificate(identity), pki.key(identity), serve=False)


def config_json(config: zenoh.Config) -> str:
    """``config`` as JSON (valid JSON5): a file a service reads with ``--zenoh-config-file``."""
    return str(config)


def free_tcp_port(host: str = "127.0.0.1") -> int:
    """A TCP port nobody listens on right now (the OS picks it; tiny race until it is used)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind((host, 0))
        return int(sock.getsockname()[1])


def parse_tcp_endpoint(endpoint: str) -> tuple[str, int]:
    """``"tcp/127.0.0.1:7447"`` (or ``tls/...``, TLS over TCP) -> ``("127.0.0.1", 7447)``;
    ValueError for anything else."""
    protocol_name, _, address = str(endpoint).partition("/")
    address = address.split("?", 1)[0].split("#", 1)[0]
    host, _, port = address.rpartition(":")
    if protocol_name not in ("tcp", "tls") or not host or not port.isdigit():
        raise ValueError(
            f"endpoint must look like 'tcp/<host>:<port>' or 'tls/<host>:<port>', got {endpoint!r}"
        )
    return host.strip("[]"), int(port)


def wait_for_endpoint(endpoint: str, timeout_s: float = 10.0) -> None:
    """Block until something accepts TCP connections on ``endpoint``; TimeoutError if not."""
    host, port = parse_tcp_endpoint(endpoint)
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            with socket.create_connection((host, port), timeout=0.2):
                return
        except OSError:
            if time.monotonic() >= deadline:
                raise TimeoutError(f"nothing listens on {endpoint} after {timeout_s:g} s") from None
            time.sleep(0.02)


def open_session(config: zenoh.Config) -> zenoh.Session:
    try:
        return zenoh.open(config)
    except zenoh.ZError as error:
        raise ConnectionError(f"cannot open a Zenoh session: {error}") from None


@contextlib.contextmanager
def run_router(
    listen: str | Sequence[str] | None,
    *,
    config_file: str | Path | None = None,
    lease_ms: int | None = None,
    extra_json5: Mapping[str, Any] | None = None,
) -> Iterator[zenoh.Session]:
    """A Zenoh router inside this process (``"mode": "router"``), listening on ``listen``
    (None: the config file's endpoints).

    Services and tests connect to it as clients; leaving the block closes it.
    """
    endpoints = [listen] if isinstance(listen, str) else (None if listen is None else list(listen))
    config = zenoh_config(
        "router",
        listen=endpoints,
        config_file=config_file,
        lease_ms=lease_ms,
        extra_json5=extra_json5,
    )
    session = open_session(config)
    try:
        yield session
    finally:
        session.close()
