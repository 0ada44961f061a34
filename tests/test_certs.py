"""The farm's certificates (``windfarm_apc.base.certs``): a server profile for the router, a
client profile for the services, reuse of a folder made before, and a folder someone else made
checked before use. Real openssl, real Zenoh links on loopback."""

from __future__ import annotations

import builtins
import os
import subprocess
from pathlib import Path

import pytest
import zenoh

from windfarm_apc.base import access
from windfarm_apc.base.certs import check_certs, ensure_certs, make_certs
from windfarm_apc.base.zenoh_config import (
    farm_client_json5,
    free_tcp_port,
    run_router,
    tls_json5,
    wait_for_endpoint,
    zenoh_config,
)

TURBINES = ("T1", "T2")


def _text(certificate: Path) -> str:
    return subprocess.run(
        ["openssl", "x509", "-in", str(certificate), "-noout", "-text"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout


def _fingerprint(certificate: Path) -> str:
    return subprocess.run(
        ["openssl", "x509", "-in", str(certificate), "-noout", "-fingerprint", "-sha256"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout


@pytest.fixture(scope="module")
def pki(tmp_path_factory):
    return make_certs(tmp_path_factory.mktemp("pki"), access.identities(TURBINES), days=2)


def test_the_router_gets_a_server_certificate_and_each_service_a_client_one(pki) -> None:
    router = _text(pki.certificate("router"))
    assert "TLS Web Server Authentication" in router
    assert "TLS Web Client Authentication" not in router
    assert "IP Address:127.0.0.1" in router and "DNS:localhost" in router
    for name in ("plant", "turbine-T1", "monitor"):
        text = _text(pki.certificate(name))
        assert "TLS Web Client Authentication" in text, name
        assert "TLS Web Server Authentication" not in text, name
        assert "Subject Alternative Name" not in text, name
    assert oct(pki.directory.stat().st_mode & 0o777) == "0o700"
    assert oct(pki.ca_key.stat().st_mode & 0o777) == "0o600"


def _signed(pki, name: str, extensions: str) -> tuple[Path, Path]:
    """A certificate of the farm's CA with the given extensions (not a profile of ours)."""
    work = pki.directory / "extra"
    work.mkdir(exist_ok=True)
    key, csr, pem, ext = (work / f"{name}.{e}" for e in ("key", "csr", "pem", "ext"))
    ext.write_text(extensions)
    for args in (
        ["req", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:P-256", "-nodes"]
        + ["-keyout", str(key), "-out", str(csr), "-subj", f"/CN={name}"],
        ["x509", "-req", "-in", str(csr), "-CA", str(pki.ca_certificate)]
        + ["-CAkey", str(pki.ca_key), "-CAcreateserial", "-CAserial", str(work / "ca.srl")]
        + ["-out", str(pem), "-days", "2", "-extfile", str(ext)],
    ):
        subprocess.run(["openssl", *args], check=True, capture_output=True)
    return pem, key


def _connects(pki, server: tuple[Path, Path], client: str | tuple[Path, Path]) -> bool:
    endpoint = f"tls/127.0.0.1:{free_tcp_port()}"
    link = tls_json5(pki.ca_certificate, *server, serve=True)
    with run_router(endpoint, extra_json5=link):
        wait_for_endpoint(endpoint)
        if isinstance(client, str):
            tls = farm_client_json5(pki, client)
        else:
            tls = tls_json5(pki.ca_certificate, *client, serve=False)
        config = zenoh_config("client", [endpoint], connect_timeout_ms=800, extra_json5=tls)
        try:
            zenoh.open(config).close()
        except zenoh.ZError:
            return False
        return True


def test_a_service_certificate_cannot_serve_as_the_router(pki) -> None:
    """rustls checks the extended key usage: a client certificate (clientAuth) is refused as
    the router's even with the router's addresses as SANs, and the router's certificate
    (serverAuth) is refused as a client's."""
    router = (pki.certificate("router"), pki.key("router"))
    assert _connects(pki, router, "plant")  # the control: the farm's own pair works
    assert not _connects(pki, (pki.certificate("plant"), pki.key("plant")), "monitor")
    sans = "subjectAltName=IP:127.0.0.1,DNS:localhost\n"
    basic = "basicConstraints=critical,CA:FALSE\nkeyUsage=critical,digitalSignature\n"
    client_with_sans = _signed(pki, "client-sans", basic + "extendedKeyUsage=clientAuth\n" + sans)
    assert not _connects(pki, client_with_sans, "monitor")  # the EKU alone refuses it
    both = _signed(pki, "both", basic + "extendedKeyUsage=serverAuth,clientAuth\n" + sans)
    assert _connects(pki, both, "monitor")  # the same certificate with serverAuth serves
    assert not _connects(pki, router, router)  # the router's key cannot be a service


def test_ensure_certs_reuses_a_folder_and_makes_only_what_is_missing(tmp_path) -> None:
    folder = tmp_path / "state" / "certs"
    first = ensure_certs(folder, access.identities(TURBINES))
    assert set(first.made) == {"router", *access.identities(TURBINES)}
    prints = {p.name: _fingerprint(p) for p in folder.glob("*.pem")}
    again = ensure_certs(folder, access.identities(TURBINES))
    assert again.made == ()
    assert {p.name: _fingerprint(p) for p in folder.glob("*.pem")} == prints
    # a bigger farm: only the new agent's certificate, signed by the same CA
    bigger = ensure_certs(folder, access.identities((*TURBINES, "T3")))
    assert bigger.made == ("turbine-T3",)
    assert _fingerprint(folder / "ca.pem") == prints["ca.pem"]
    # a lost key: that identity again, with a new key
    (folder / "plant.key").unlink()
    assert ensure_certs(folder, access.identities(TURBINES)).made == ("plant",)
    assert oct((folder / "plant.key").stat().st_mode & 0o777) == "0o600"


def _sign_for_both_roles(folder: Path, name: str) -> None:
    """``<name>.pem`` signed by the folder's CA for server and client use alike, as a folder
    made before the two profiles were split holds."""
    key, csr, ext = (folder / f"{name}.key"), folder / f"{name}.csr", folder / "both.ext"
    ext.write_text("extendedKeyUsage=serverAuth,clientAuth\n")
    subprocess.run(["openssl", "genrsa", "-out", str(key), "2048"], check=True, capture_output=True)
    subprocess.run(
        ["openssl", "req", "-new", "-key", str(key), "-subj", f"/CN={name}", "-out", str(csr)],
        check=True,
        capture_output=True,
    )
    subprocess.run(
        ["openssl", "x509", "-req", "-in", str(csr), "-CA", str(folder / "ca.pem")]
        + ["-CAkey", str(folder / "ca.key"), "-CAcreateserial", "-days", "30"]
        + ["-extfile", str(ext), "-out", str(folder / f"{name}.pem")],
        check=True,
        capture_output=True,
    )
    csr.unlink()
    ext.unlink()


def test_a_reused_folder_with_a_certificate_for_both_roles_is_made_again(tmp_path) -> None:
    # Before: only the CA chain was checked, so a turbine's certificate good for serving too
    # was kept, and a client would accept that turbine's key as the router's.
    folder = tmp_path / "certs"
    ensure_certs(folder, access.identities(TURBINES))
    _sign_for_both_roles(folder, "turbine-T1")
    with pytest.raises(
        ValueError, match=r"turbine-T1\.pem: key usage .*Server.*windfarm-apc certs"
    ):
        check_certs(folder, access.identities(TURBINES))
    assert ensure_certs(folder, access.identities(TURBINES)).made == ("turbine-T1",)
    assert "TLS Web Server Authentication" not in _text(folder / "turbine-T1.pem")
    check_certs(folder, access.identities(TURBINES))  # sound again


def test_ensure_certs_renews_what_expires(tmp_path) -> None:
    folder = tmp_path / "certs"
    ensure_certs(folder, ["plant"], days=1)
    ca = _fingerprint(folder / "ca.pem")
    # valid for one day: not for two, so the CA and everything it signed are made anew
    renewed = ensure_certs(folder, ["plant"], days=30, min_valid_s=2 * 86_400)
    assert set(renewed.made) == {"router", "plant"}
    assert _fingerprint(folder / "ca.pem") != ca
    # a certificate of another CA in the folder is made again
    foreign = make_certs(tmp_path / "foreign", ["plant"], days=2)
    os.replace(foreign.certificate("plant"), folder / "plant.pem")
    os.replace(foreign.key("plant"), folder / "plant.key")
    assert ensure_certs(folder, ["plant"]).made == ("plant",)


def test_check_certs_names_what_is_wrong_with_a_folder(pki, tmp_path, monkeypatch) -> None:
    names = access.identities(TURBINES)
    assert check_certs(pki.directory, names).made == ()
    with pytest.raises(ValueError, match="does not exist"):
        check_certs(tmp_path / "nowhere", names)
    (tmp_path / "a-file").write_text("")
    with pytest.raises(ValueError, match="is not a directory"):
        check_certs(tmp_path / "a-file", names)
    with pytest.raises(ValueError, match=r"lacks turbine-T9\.pem, turbine-T9\.key"):
        check_certs(pki.directory, [*names, "turbine-T9"])
    # a client of another router needs no router certificate
    partial = tmp_path / "partial"
    partial.mkdir()
    for name in ("ca.pem", "monitor.pem", "monitor.key"):
        (partial / name).write_bytes((pki.directory / name).read_bytes())
    assert check_certs(partial, ["monitor"], router_name=None).names == ("monitor",)
    with pytest.raises(ValueError, match=r"lacks router\.pem, router\.key"):
        check_certs(partial, ["monitor"])
    # a certificate the CA did not sign
    foreign = make_certs(tmp_path / "foreign", ["monitor"], days=2)
    (partial / "monitor.pem").write_bytes(foreign.certificate("monitor").read_bytes())
    with pytest.raises(ValueError, match="monitor.pem: unable to get local issuer"):
        check_certs(partial, ["monitor"], router_name=None)
    # unreadable (root reads through mode 000, so the refusal is simulated)
    real_open = builtins.open
    plant_key = str(pki.key("plant"))

    def refusing_open(file, *args, **kwargs):
        if str(file) == plant_key:
            raise PermissionError(13, "Permission denied", plant_key)
        return real_open(file, *args, **kwargs)

    monkeypatch.setattr(builtins, "open", refusing_open)
    with pytest.raises(ValueError, match=r"cannot read .*plant\.key.*Permission denied"):
        check_certs(pki.directory, names)


def test_the_certs_command_keeps_a_folder_and_adds_a_client(tmp_path, capsys) -> None:
    from windfarm_apc.tools.cli import main

    folder = tmp_path / "certs"
    assert main(["certs", "--out", str(folder), "--turbines", "T1", "--days", "2"]) == 0
    first = capsys.readouterr().out
    assert "turbine-T1: " in first and "(made)" in first and "(kept)" not in first
    prints = {p.name: _fingerprint(p) for p in folder.glob("*.pem")}
    # a dashboard's read-only client, signed by the same CA; nothing else is touched
    assert main(["certs", "--out", str(folder), "--turbines", "T1", "--name", "monitor"]) == 0
    again = capsys.readouterr().out
    assert "monitor: " in again and again.count("(made)") == 0  # monitor is a farm identity
    assert main(["certs", "--out", str(folder), "--turbines", "T1", "--name", "dashboard"]) == 0
    added = capsys.readouterr().out
    assert added.count("(made)") == 1 and "dashboard: " in added
    assert {p.name: _fingerprint(p) for p in folder.glob("*.pem") if p.name in prints} == prints
    assert "TLS Web Client Authentication" in _text(folder / "dashboard.pem")
