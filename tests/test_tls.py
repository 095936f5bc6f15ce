"""TLS on the links that leave loopback (docs/security.md, docs/multi-host.md): a run listening on
``tls/ADDR:PORT`` makes its own certificate authority, a server certificate for that address and
a client certificate for its robot hosts; its router requires a client certificate from that
authority (mutual TLS) and still the robot host's password. Certificates are checked with
cryptography's own X.509 verifier; the refusals are real zenoh handshakes; the split run is a
real robot host in a network namespace (tests/test_multihost.py's helpers)."""
import datetime
import ipaddress
import json
import os
import stat
import subprocess
import sys
from pathlib import Path

import pytest
import zenoh
from cryptography import x509
from cryptography.x509.oid import ExtendedKeyUsageOID
from cryptography.x509.verification import PolicyBuilder, Store

from bus import zenoh_tls
from bus.zenoh_auth import Credentials, RunAuth, TlsClient
from bus.zenoh_bus import ZenohBus, free_tcp_endpoint, make_config
from test_multihost import credentials_of, other_host, robots_on, start_run  # noqa: F401 - other_host: a fixture

ROOT = Path(__file__).resolve().parents[1]


def load(path) -> x509.Certificate:
    return x509.load_pem_x509_certificate(Path(path).read_bytes())


def sans(cert) -> list:
    return list(cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value)


# -- the certificates -----------------------------------------------------------------------------

def test_a_tls_run_makes_private_certificates_that_go_with_it():
    with RunAuth("t1", 2, remote=frozenset({1}), listen=("tcp/10.1.0.1:7447", "tls/10.1.0.1:7448")) as auth:
        d = auth.directory
        assert stat.S_IMODE(os.stat(d).st_mode) == 0o700
        names = sorted(p.name for p in d.iterdir())
        assert {"ca.pem", "server.pem", "server.key", "client.pem", "client.key"} <= set(names)
        for p in d.iterdir():
            assert stat.S_IMODE(os.stat(p).st_mode) == 0o600, p.name
        # the authority's key is not kept: the only private keys are the server's and the client's
        keys = [p.name for p in d.iterdir() if "PRIVATE KEY" in p.read_text()]
        assert sorted(keys) == ["client.key", "observer.json", "robothost.json", "server.key"]
        host = Credentials.load(auth.remote_path)           # the robot host's file carries the client side
        assert host.tls == TlsClient(auth.tls.ca.read_text(), auth.tls.client_certificate.read_text(),
                                     auth.tls.client_key.read_text())
        assert Credentials.load(auth.path(0)).tls is None   # a robot on loopback has no use for it
        assert "PRIVATE" not in repr(host) and host.password not in repr(host)
    assert not d.exists()


def test_a_tcp_only_run_makes_no_certificates():
    with RunAuth("t2", 2, remote=frozenset({1}), listen=("tcp/10.1.0.1:7447",)) as auth:
        assert auth.tls is None
        assert not any(p.suffix in (".pem", ".key") for p in auth.directory.iterdir())
        assert Credentials.load(auth.remote_path).tls is None


def test_the_server_certificate_names_the_listen_addresses_and_the_authority_checks_both():
    listen = ("tls/10.1.0.1:7448", "tls/[fd00::5]:7448", "tls/sim.example.lan:7448")
    with RunAuth("t3", 1, remote=frozenset({0}), listen=listen) as auth:
        ca, server, client = load(auth.tls.ca), load(auth.tls.server_certificate), load(auth.tls.client_certificate)
        assert sans(server) == [x509.IPAddress(ipaddress.ip_address("10.1.0.1")),
                                x509.IPAddress(ipaddress.ip_address("fd00::5")), x509.DNSName("sim.example.lan")]
        assert ca.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
        eku = lambda c: list(c.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value)  # noqa: E731
        assert eku(server) == [ExtendedKeyUsageOID.SERVER_AUTH] and eku(client) == [ExtendedKeyUsageOID.CLIENT_AUTH]
        now = datetime.datetime.now(datetime.timezone.utc)
        for c in (ca, server, client):
            assert c.not_valid_before_utc <= now - datetime.timedelta(minutes=59)      # clock skew between machines
            assert c.not_valid_after_utc - now > datetime.timedelta(days=zenoh_tls.VALID_DAYS - 1)
            assert c.issuer == ca.subject
        verifier = PolicyBuilder().store(Store([ca])).time(now)
        for name in (x509.IPAddress(ipaddress.ip_address("10.1.0.1")), x509.DNSName("sim.example.lan")):
            verifier.build_server_verifier(name).verify(server, [])
        with pytest.raises(x509.verification.VerificationError):
            verifier.build_server_verifier(x509.IPAddress(ipaddress.ip_address("10.1.0.2"))).verify(server, [])
        verifier.build_client_verifier().verify(client, [])
        with RunAuth("t4", 1, remote=frozenset({0}), listen=listen[:1]) as other:   # another run's authority
            with pytest.raises(x509.verification.VerificationError):
                verifier.build_client_verifier().verify(load(other.tls.client_certificate), [])


@pytest.mark.parametrize("endpoint, why", [("tls/0.0.0.0:7447", "name the address"),
                                           ("tls/[::]:7447", "name the address"),
                                           ("tls/10.1.0.1", "tls/ADDR:PORT"), ("tls/:7447", "tls/ADDR:PORT")])
def test_a_tls_endpoint_no_certificate_can_name_is_refused_and_leaves_nothing(endpoint, why, tmp_path):
    with pytest.raises(zenoh_tls.TlsEndpointError, match=why):
        RunAuth("t5", 1, parent=tmp_path, listen=(endpoint,))
    assert list(tmp_path.iterdir()) == []


def test_the_firmware_never_loads_the_crypto_package(tmp_path):
    with RunAuth("t6", 2, remote=frozenset({1}), listen=("tls/10.1.0.1:7448",)) as auth:
        code = ("import sys, firmware_py.__main__; from bus.zenoh_auth import Credentials; "
                f"assert Credentials.load({str(auth.remote_path)!r}).tls; print('cryptography' in sys.modules)")
        out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert out.stdout.strip() == "False", out.stderr


# -- the router's TLS listener: real handshakes on loopback ---------------------------------------

class _NoClientCertificate:
    """A TLS client that trusts the run's authority but has no certificate to show."""

    def __init__(self, creds: Credentials) -> None:
        self.creds, self.tls = creds, self

    def apply(self, conf) -> None:
        import base64
        self.creds.apply(conf)
        conf.insert_json5("transport/link/tls/root_ca_certificate_base64",
                          json.dumps(base64.b64encode(self.creds.tls.ca.encode()).decode()))


def joins(endpoint: str, auth) -> bool:
    try:
        zenoh.open(make_config("client", endpoint, auth=auth)).close()
        return True
    except zenoh.ZError:
        return False


@pytest.fixture
def tls_router():
    """A run's router as the launcher opens it with ``--listen tls/127.0.0.1:P``."""
    port = free_tcp_endpoint().rsplit(":", 1)[1]
    tls = f"tls/127.0.0.1:{port}"
    with RunAuth("rt", 2, remote=frozenset({1}), listen=(tls,)) as auth, \
            ZenohBus("rt", mode="router", endpoint=free_tcp_endpoint(), auth=auth, listen=(tls,)):
        yield auth, tls, port


def test_the_router_admits_a_tls_client_only_with_the_runs_certificate_and_password(tls_router):
    auth, tls, port = tls_router
    host = Credentials.load(auth.remote_path)
    with RunAuth("elsewhere", 2, remote=frozenset({1}), listen=(tls,)) as other:
        theirs = Credentials.load(other.remote_path).tls
    foreign_cert = TlsClient(host.tls.ca, theirs.certificate, theirs.private_key)
    assert joins(tls, host)                                                       # the test could fail
    assert not joins(tls, Credentials(host.user, host.password, foreign_cert))    # another CA's client certificate
    assert not joins(tls, _NoClientCertificate(host))                            # no client certificate
    assert not joins(tls, Credentials(host.user, host.password, theirs))          # another run's TLS altogether
    assert not joins(tls, Credentials(host.user, "guess", host.tls))              # usrpwd stays on over TLS
    assert not joins(f"tcp/127.0.0.1:{port}", host)                              # no plain TCP on the TLS port
    with pytest.raises(ValueError, match="--credentials FILE"):                  # no TLS side: said, not tried
        make_config("client", tls, auth=Credentials(host.user, host.password))


def test_a_client_refuses_a_router_whose_certificate_names_another_address():
    port = free_tcp_endpoint().rsplit(":", 1)[1]
    tls = f"tls/127.0.0.1:{port}"
    with RunAuth("rn", 2, remote=frozenset({1}), listen=("tls/10.9.9.9:7448",)) as auth, \
            ZenohBus("rn", mode="router", endpoint=free_tcp_endpoint(), auth=auth, listen=(tls,)):
        assert not joins(tls, Credentials.load(auth.remote_path))          # verify_name_on_connect


# -- two hosts --------------------------------------------------------------------------------------

def test_a_swarm_split_over_tls_gives_the_one_host_trajectory(other_host, tmp_path, run):  # noqa: F811
    ns, addr = other_host
    port = 18500 + os.getpid() % 300
    p, lines = start_run(tmp_path, addr, port, "--duration", "3", scheme="tls")
    r = robots_on(ns, addr, port, tmp_path / "remote", lines, scheme="tls")
    try:
        out, _ = p.communicate(timeout=120)
        rout, _ = r.communicate(timeout=30)
    finally:
        p.kill()
        r.kill()
    assert p.returncode == 0 and r.returncode == 0, (lines, rout)
    assert any(f"shoal robots --connect tls/{addr}:{port}" in l for l in lines)
    assert any("TLS client certificate" in l for l in lines)
    m = json.loads((tmp_path / "o" / "metrics.json").read_text())
    one = run("polygon", robots=6, duration_s=3, out=tmp_path / "one").metrics
    assert m["trajectory_sha256"] == one["trajectory_sha256"]
    assert m["robots_joined"] == 6 and m["deadline_misses"] == 0
    assert "robots 3-5" in rout and f"linked to tls/{addr}:{port}" in rout
    assert not Path(credentials_of(lines)[1]).parent.exists()          # certificates gone with the run


def test_a_robot_host_with_another_runs_certificate_cannot_join(other_host, tmp_path):  # noqa: F811
    ns, addr = other_host
    port = 18800 + os.getpid() % 300
    p, lines = start_run(tmp_path, addr, port, "--duration", "5", scheme="tls")
    try:
        mine = json.loads(Path(credentials_of(lines)[1]).read_text())
        with RunAuth("elsewhere", 6, remote=frozenset({3}), listen=(f"tls/{addr}:{port}",)) as other:
            theirs = json.loads(other.remote_path.read_text())["tls"]
        forged = tmp_path / "forged.json"                   # the run's password, another authority's certificate
        forged.write_text(json.dumps({**mine, "tls": {**mine["tls"], "certificate": theirs["certificate"],
                                                      "private_key": theirs["private_key"]}}))
        r = robots_on(ns, addr, port, tmp_path / "remote", (), "--credentials", str(forged), "--timeout", "3",
                      scheme="tls")
        out, _ = r.communicate(timeout=60)
        assert r.returncode == 2 and "no zenoh router" in out, out          # refused at the TLS handshake
        r = robots_on(ns, addr, port, tmp_path / "remote", (), "--timeout", "3", scheme="tls")   # no credentials
        out, _ = r.communicate(timeout=60)
        assert r.returncode == 2 and "--credentials FILE" in out, out
        assert not any("handed to" in l for l in lines)
    finally:
        p.kill()
