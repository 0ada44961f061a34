"""Certificates for the farm's Zenoh links: a private CA, the router's certificate and one
client certificate per service, made with the ``openssl`` command line tool.

Zenoh's TLS (rustls) wants X.509 v3 certificates with a subject alternative name for the
address a client dials (``tls/127.0.0.1:7447`` checks ``IP:127.0.0.1``, ``tls/router:7447``
checks ``DNS:router``); the access control (``windfarm_apc.base.access``) identifies a service by
the common name (CN) of the client certificate it presents with mutual TLS, so each service
gets its own certificate, named by its identity (``plant``, ``farm-controller``, ``tso-api``,
``telemetry``, ``turbine-T1`` ...).

    windfarm-apc certs --out certs/ --turbines T1 T2 T3 [--host router]

writes ``ca.pem`` (give it to every party), ``ca.key`` (keep it off the machines: it signs new
identities), and ``<name>.pem`` / ``<name>.key`` for the router and every service. Keys are
ECDSA P-256, written with mode 0600. Tests use :func:`make_certs` with a temporary folder.
"""

from __future__ import annotations

import ipaddress
import os
import shutil
import subprocess
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

__all__ = [
    "DEFAULT_HOSTS",
    "CertificateSet",
    "make_certs",
    "service_identities",
]

# The router's certificate names these (the addresses clients dial); add a deployment's own
# with ``hosts`` (``router`` for the docker-compose service name).
DEFAULT_HOSTS = ("127.0.0.1", "localhost")
DEFAULT_DAYS = 825  # the longest validity common TLS stacks accept for a leaf certificate
_NAME_CHARS = set("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789-_.")


@dataclass(frozen=True)
class CertificateSet:
    """Where :func:`make_certs` put the files."""

    directory: Path
    names: tuple[str, ...]  # router first, then the services

    @property
    def ca_certificate(self) -> Path:
        return self.directory / "ca.pem"

    @property
    def ca_key(self) -> Path:
        return self.directory / "ca.key"

    def certificate(self, name: str) -> Path:
        self._check(name)
        return self.directory / f"{name}.pem"

    def key(self, name: str) -> Path:
        self._check(name)
        return self.directory / f"{name}.key"

    def _check(self, name: str) -> None:
        if name not in self.names:
            raise ValueError(f"name must be one of {', '.join(self.names)}, got {name!r}")


def service_identities(turbine_ids: Sequence[str]) -> tuple[str, ...]:
    """The identities (certificate CNs, or usernames) of the farm's services."""
    from windfarm_apc.base.access import identities

    return identities(turbine_ids)


def _openssl() -> str:
    found = shutil.which("openssl")
    if found is None:
        raise RuntimeError(
            "the openssl command is needed to make certificates (apt-get install openssl)"
        )
    return found


def _run(args: Sequence[str]) -> None:
    result = subprocess.run([_openssl(), *args], capture_output=True, text=True)
    if result.returncode != 0:
        raise RuntimeError(f"openssl {' '.join(args[:2])} failed: {result.stderr.strip()}")


def _subject_alt_names(hosts: Sequence[str]) -> str:
    names = []
    for host in hosts:
        try:
            ipaddress.ip_address(host)
            names.append(f"IP:{host}")
        except ValueError:
            names.append(f"DNS:{host}")
    return ",".join(names)


def _check_name(name: str, what: str) -> str:
    if not name or not set(name) <= _NAME_CHARS:
        raise ValueError(f"{what} must be letters, digits, '-', '_' or '.', got {name!r}")
    return name


def make_certs(
    directory: str | Path,
    names: Sequence[str],
    *,
    router_name: str = "router",
    hosts: Sequence[str] = DEFAULT_HOSTS,
    days: int = DEFAULT_DAYS,
    ca_name: str = "windfarm-apc farm CA",
) -> CertificateSet:
    """A new CA in ``directory`` and certificates for ``router_name`` and each of ``names``.

    Every certificate carries ``hosts`` as subject alternative names (so a service can also
    listen, e.g. as a peer) and may serve both ends of a TLS link; its CN is its name.
    Existing files of the same names are replaced.
    """
    if not (isinstance(days, int) and days > 0):
        raise ValueError(f"days must be a positive int, got {days!r}")
    if not hosts:
        raise ValueError("hosts must name at least one address")
    _check_name(router_name, "router_name")
    for name in names:
        _check_name(name, "every name")
    all_names = (router_name, *[n for n in names if n != router_name])
    if len(set(all_names)) != len(all_names):
        raise ValueError(f"names must be unique, got {list(names)}")
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    ca_pem, ca_key = out / "ca.pem", out / "ca.key"
    _run(
        [
            "req",
            "-x509",
            "-newkey",
            "ec",
            "-pkeyopt",
            "ec_paramgen_curve:P-256",
            "-nodes",
            "-keyout",
            str(ca_key),
            "-out",
            str(ca_pem),
            "-days",
            str(days),
            "-subj",
            f"/CN={ca_name}",
            "-addext",
            "basicConstraints=critical,CA:TRUE",
            "-addext",
            "keyUsage=critical,keyCertSign,cRLSign",
        ]
    )
    extensions = (
        "basicConstraints=critical,CA:FALSE\n"
        "keyUsage=critical,digitalSignature,keyEncipherment\n"
        "extendedKeyUsage=serverAuth,clientAuth\n"
        f"subjectAltName={_subject_alt_names(hosts)}\n"
    )
    with tempfile.TemporaryDirectory(prefix="windfarm-certs-") as work:
        ext_file = Path(work) / "leaf.ext"
        ext_file.write_text(extensions)
        for name in all_names:
            key, csr, pem = out / f"{name}.key", Path(work) / f"{name}.csr", out / f"{name}.pem"
            _run(
                [
                    "req",
                    "-newkey",
                    "ec",
                    "-pkeyopt",
                    "ec_paramgen_curve:P-256",
                    "-nodes",
                    "-keyout",
                    str(key),
                    "-out",
                    str(csr),
                    "-subj",
                    f"/CN={name}",
                ]
            )
            _run(
                [
                    "x509",
                    "-req",
                    "-in",
                    str(csr),
                    "-CA",
                    str(ca_pem),
                    "-CAkey",
                    str(ca_key),
                    "-CAcreateserial",
                    "-CAserial",
                    str(Path(work) / "ca.srl"),
                    "-out",
                    str(pem),
                    "-days",
                    str(days),
                    "-extfile",
                    str(ext_file),
                ]
            )
    for key in [ca_key, *(out / f"{name}.key" for name in all_names)]:
        os.chmod(key, 0o600)
    return CertificateSet(out, all_names)
