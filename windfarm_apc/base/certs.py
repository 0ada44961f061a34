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
ECDSA P-256, written with mode 0600, in a folder of mode 0700. A folder that already holds a
valid CA keeps it: only missing or expiring certificates are made (:func:`ensure_certs`, which
``windfarm-apc up`` uses on its per-user folder); :func:`check_certs` checks a folder someone
else made (``up --certs DIR``) and names what is wrong. Tests use :func:`make_certs`.

Two profiles: the router's certificate is a *server* certificate (extended key usage
serverAuth, the ``hosts`` as subject alternative names); a service's is a *client* certificate
(clientAuth only, no SAN), so a service's key cannot pose as the router (rustls checks the
extended key usage of both ends).
"""

from __future__ import annotations

import ipaddress
import os
import shutil
import subprocess
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

__all__ = [
    "DEFAULT_HOSTS",
    "CertificateSet",
    "check_certs",
    "ensure_certs",
    "make_certs",
    "service_identities",
]

# The router's certificate names these (the addresses clients dial); add a deployment's own
# with ``hosts`` (``router`` for the docker-compose service name).
DEFAULT_HOSTS = ("127.0.0.1", "localhost")
DEFAULT_DAYS = 825  # the longest validity common TLS stacks accept for a leaf certificate
# a certificate expiring sooner than this is renewed by ensure_certs, refused by check_certs
MIN_VALID_S = 86_400
_NAME_CHARS = set("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789-_.")


@dataclass(frozen=True)
class CertificateSet:
    """Where :func:`make_certs` put the files."""

    directory: Path
    names: tuple[str, ...]  # router first, then the services
    made: tuple[str, ...] = ()  # what this call made (ensure_certs: empty when all reused)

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


def _make_ca(out: Path, days: int, ca_name: str) -> None:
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
            str(out / "ca.key"),
            "-out",
            str(out / "ca.pem"),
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
    os.chmod(out / "ca.key", 0o600)


def _leaf_extensions(hosts: Sequence[str] | None) -> str:
    """A server certificate (``hosts``: its SANs) or, for None, a client certificate."""
    common = "basicConstraints=critical,CA:FALSE\nkeyUsage=critical,digitalSignature\n"
    if hosts is None:
        return common + "extendedKeyUsage=clientAuth\n"
    return common + f"extendedKeyUsage=serverAuth\nsubjectAltName={_subject_alt_names(hosts)}\n"


def _make_leaves(out: Path, names: Sequence[str], hosts_of, days: int) -> None:
    """``<name>.pem``/``.key`` for each name, signed by the CA in ``out``; ``hosts_of(name)``:
    the server certificate's SANs, or None for a client certificate."""
    with tempfile.TemporaryDirectory(prefix="windfarm-certs-") as work:
        for name in names:
            ext_file = Path(work) / f"{name}.ext"
            ext_file.write_text(_leaf_extensions(hosts_of(name)))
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
            os.chmod(key, 0o600)
            _run(
                [
                    "x509",
                    "-req",
                    "-in",
                    str(csr),
                    "-CA",
                    str(out / "ca.pem"),
                    "-CAkey",
                    str(out / "ca.key"),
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


def _checked_names(names: Sequence[str], router_name: str, days: int, hosts) -> tuple[str, ...]:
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
    return all_names


def _private_folder(directory: str | Path) -> Path:
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    os.chmod(out, 0o700)
    return out


def make_certs(
    directory: str | Path,
    names: Sequence[str],
    *,
    router_name: str = "router",
    hosts: Sequence[str] = DEFAULT_HOSTS,
    days: int = DEFAULT_DAYS,
    ca_name: str = "windfarm-apc farm CA",
) -> CertificateSet:
    """A new CA in ``directory`` and certificates for ``router_name`` (a server certificate
    for ``hosts``) and each of ``names`` (client certificates); each CN is its name.
    Existing files of the same names are replaced.
    """
    all_names = _checked_names(names, router_name, days, hosts)
    out = _private_folder(directory)
    _make_ca(out, days, ca_name)
    _make_leaves(out, all_names, lambda n: hosts if n == router_name else None, days)
    return CertificateSet(out, all_names, made=all_names)


def _not_valid(directory: Path, names: Sequence[str], min_valid_s: int) -> dict[str, str]:
    """Which of ``<name>.pem`` do not verify against ``ca.pem`` (signature, validity now and
    ``min_valid_s`` from now), with openssl's reason: one openssl call per instant for all."""
    paths = {str(directory / f"{name}.pem"): name for name in names}
    bad: dict[str, str] = {}
    for at_s in (time.time(), time.time() + min_valid_s):
        if not paths:
            break
        result = subprocess.run(
            [_openssl(), "verify", "-CAfile", str(directory / "ca.pem")]
            + ["-attime", str(int(at_s)), *paths],
            capture_output=True,
            text=True,
        )
        if result.returncode == 0:
            continue
        reasons: list[str] = []  # openssl: "error 10 at 0 depth lookup: <why>", then the file
        for line in result.stderr.splitlines():
            if " depth lookup: " in line:
                reasons.append(line.split(" depth lookup: ", 1)[1])
            elif line.startswith("error ") and line.endswith(": verification failed"):
                path = line[len("error ") : -len(": verification failed")]
                if path in paths:
                    why = ", ".join(dict.fromkeys(reasons)) or "verification failed"
                    if at_s > time.time() and "expired" in why:
                        why = f"expires within {min_valid_s / 3600:g} h"
                    bad[paths.pop(path)] = why
                reasons = []
        if not bad and not any(line.endswith(": OK") for line in result.stdout.splitlines()):
            raise RuntimeError(f"openssl verify failed: {result.stderr.strip()}")
    return bad


# What each certificate may be used for (extendedKeyUsage, as openssl prints it): the router's
# serves TLS and nothing else, every other one is a client's. A folder made before the two
# profiles were split holds certificates good for both: a turbine's key would then pass as the
# router's.
_SERVER_USAGE = "TLS Web Server Authentication"
_CLIENT_USAGE = "TLS Web Client Authentication"


def _wrong_usage(directory: Path, names: Sequence[str], router_name: str | None) -> dict[str, str]:
    """Which of ``<name>.pem`` have another key usage than their role's, with what they have."""
    bad: dict[str, str] = {}
    for name in names:
        result = subprocess.run(
            [_openssl(), "x509", "-noout", "-ext", "extendedKeyUsage"]
            + ["-in", str(directory / f"{name}.pem")],
            capture_output=True,
            text=True,
        )
        lines = result.stdout.splitlines()[1:] if result.returncode == 0 else []
        usages = {u.strip() for line in lines for u in line.split(",") if u.strip()}
        wanted = _SERVER_USAGE if name == router_name else _CLIENT_USAGE
        if usages != {wanted}:
            bad[name] = (
                f"key usage {', '.join(sorted(usages)) or 'unrestricted'}, not only {wanted}"
            )
    return bad


def ensure_certs(
    directory: str | Path,
    names: Sequence[str],
    *,
    router_name: str = "router",
    hosts: Sequence[str] = DEFAULT_HOSTS,
    days: int = DEFAULT_DAYS,
    min_valid_s: int = MIN_VALID_S,
) -> CertificateSet:
    """The certificates of ``make_certs`` in ``directory``, made only where needed.

    A CA that is there (``ca.pem`` and ``ca.key``) and valid for ``min_valid_s`` more is kept,
    and so is every certificate it signed that is valid as long and made for its role (the
    router's a server's only, the others a client's only); a missing, expiring, foreign or
    wrongly used one is made again (new key). Without a usable CA, everything is made anew.
    ``made`` names what was made (empty: all reused).
    """
    all_names = _checked_names(names, router_name, days, hosts)
    out = _private_folder(directory)
    ca_ok = (
        (out / "ca.pem").is_file()
        and (out / "ca.key").is_file()
        and not _not_valid(out, ["ca"], min_valid_s)
    )
    if not ca_ok:
        return make_certs(out, names, router_name=router_name, hosts=hosts, days=days)
    present = [
        n for n in all_names if (out / f"{n}.pem").is_file() and (out / f"{n}.key").is_file()
    ]
    stale = set(_not_valid(out, present, min_valid_s))
    stale |= set(_wrong_usage(out, [n for n in present if n not in stale], router_name))
    missing = tuple(n for n in all_names if n not in present or n in stale)
    _make_leaves(out, missing, lambda n: hosts if n == router_name else None, days)
    return CertificateSet(out, all_names, made=missing)


def check_certs(
    directory: str | Path, names: Sequence[str], *, router_name: str | None = "router"
) -> CertificateSet:
    """A folder of certificates made elsewhere, checked before anything uses it: ValueError
    naming the problem (not a folder, missing or unreadable files, a certificate that does not
    verify against ``ca.pem`` or expires within a day, or one made for another role than its
    own: the router's must serve TLS only, the others be clients only). ``router_name`` None: no router's
    certificate needed (a client of another router)."""
    out = Path(directory)
    if not out.exists():
        raise ValueError(f"certificate folder {str(out)!r} does not exist")
    if not out.is_dir():
        raise ValueError(f"certificate folder {str(out)!r} is not a directory")
    all_names = tuple(([router_name] if router_name else []) + [n for n in names])
    wanted = ["ca.pem"] + [f"{n}.{ext}" for n in all_names for ext in ("pem", "key")]
    missing = [f for f in wanted if not (out / f).exists()]
    if missing:
        raise ValueError(
            f"certificate folder {str(out)!r} lacks {', '.join(missing)} (make them with "
            f"`windfarm-apc certs --out {out} --turbines ...`)"
        )
    for name in wanted:
        path = out / name
        if not path.is_file():
            raise ValueError(f"{str(path)!r} is not a file")
        try:
            with open(path, "rb") as handle:
                handle.read(1)
        except OSError as error:
            raise ValueError(f"cannot read {str(path)!r}: {error.strerror or error}") from None
    bad = _not_valid(out, ["ca", *all_names], MIN_VALID_S)
    if bad:
        raise ValueError(
            f"certificates in {str(out)!r} not valid for the next day against ca.pem: "
            + "; ".join(f"{name}.pem: {why}" for name, why in bad.items())
        )
    misused = _wrong_usage(out, all_names, router_name)
    if misused:
        raise ValueError(
            f"certificates in {str(out)!r} made for another role: "
            + "; ".join(f"{name}.pem: {why}" for name, why in misused.items())
            + f" (make them again with `windfarm-apc certs --out {out} --turbines ...`)"
        )
    return CertificateSet(out, all_names)
