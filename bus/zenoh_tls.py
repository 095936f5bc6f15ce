"""Per-run TLS certificates for the zenoh links that leave loopback (docs/security.md).

A run whose router listens on a ``tls/ADDR:PORT`` endpoint (``shoal run --listen tls/...``)
makes, in its credentials directory (``zenoh_auth.RunAuth``), a certificate authority of its own
and two certificates it signs (EC P-256, ECDSA with SHA-256):

- ``server.pem`` / ``server.key``: the router's, with a SubjectAltName for each ``tls/`` listen
  address (an IP SAN for an IP address, a DNS SAN for a name), extended key usage serverAuth;
- ``client.pem`` / ``client.key``: the robot hosts' (``shoal robots``), clientAuth (its SAN,
  ``robot-host.shoal.invalid``, names no machine: the router checks the signature, not a name);
- ``ca.pem``: the authority's certificate, the only one the router accepts client certificates
  from (mutual TLS, ``enable_mtls``). The authority's private key is never written: it signs the
  two certificates in memory and is dropped, so nothing can be signed for the run afterwards.

Every file is mode 0600 in the run's 0700 directory and goes with it at the end of the run. The
certificates are valid from an hour before they are made (two machines' clocks differ) for
``VALID_DAYS``; a run's authority is trusted by that run's router only.

Host side only: this module imports ``cryptography``; the firmware never imports it
(``zenoh_auth`` imports it only when a run listens on ``tls/``).
"""
from __future__ import annotations

import datetime
import ipaddress
import json
import os
from dataclasses import dataclass
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

VALID_DAYS = 30              # the authority dies with the run anyway: nothing else trusts it
SKEW = datetime.timedelta(hours=1)
SCHEME = "tls/"
CLIENT_NAME = "robot-host.shoal.invalid"   # the client certificate's SAN (RFC 5280 wants one); .invalid: no server's


class TlsEndpointError(ValueError):
    """A ``tls/`` endpoint no certificate can be made for."""


def is_tls(endpoint: str) -> bool:
    return endpoint.startswith(SCHEME)


def endpoint_host(endpoint: str) -> str:
    """The address or name of ``tls/HOST:PORT`` (``tls/[::1]:7447`` -> ``::1``), as a client
    connecting to it names it (what the server certificate must cover)."""
    rest = endpoint[len(SCHEME):].split("#", 1)[0].split("?", 1)[0]
    host, sep, port = rest.rpartition(":")
    if not sep or not host or not port.isdigit():
        raise TlsEndpointError(f"listen endpoint {endpoint!r}: expected tls/ADDR:PORT")
    if host.startswith("[") and host.endswith("]"):
        host = host[1:-1]
    try:
        unspecified = ipaddress.ip_address(host).is_unspecified
    except ValueError:
        unspecified = False
    if unspecified:
        raise TlsEndpointError(f"listen endpoint {endpoint!r}: name the address (or host name) the other machines "
                               f"connect to; it goes into the run's server certificate, which {host} cannot")
    return host


def san_of(host: str) -> x509.GeneralName:
    """An IP SAN for an IP address, a DNS SAN for a name."""
    try:
        return x509.IPAddress(ipaddress.ip_address(host))
    except ValueError:
        return x509.DNSName(host)


def _name(cn: str) -> x509.Name:
    return x509.Name([x509.NameAttribute(NameOID.ORGANIZATION_NAME, "shoal"),
                      x509.NameAttribute(NameOID.COMMON_NAME, cn)])


def _pem_key(key: ec.EllipticCurvePrivateKey) -> str:
    return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                             serialization.NoEncryption()).decode()


def _pem_cert(cert: x509.Certificate) -> str:
    return cert.public_bytes(serialization.Encoding.PEM).decode()


def _write_private(path: Path, text: str) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(text)


@dataclass(frozen=True)
class RunCertificates:
    """The files of one run's TLS: ``RunCertificates.generate(directory, run_id, hosts)``;
    ``apply(conf)`` configures the router's TLS listener (mutual TLS); ``client_bundle()`` is what
    a robot host needs to connect (the authority's certificate, its own certificate and key)."""
    ca: Path
    server_certificate: Path
    server_key: Path
    client_certificate: Path
    client_key: Path
    hosts: tuple[str, ...]

    @classmethod
    def generate(cls, directory: str | os.PathLike, run_id: str, hosts: list[str] | tuple[str, ...],
                 now: datetime.datetime | None = None) -> "RunCertificates":
        if not hosts:
            raise TlsEndpointError("a server certificate needs at least one address or host name")
        d = Path(directory)
        now = now or datetime.datetime.now(datetime.timezone.utc)
        start, end = now - SKEW, now + datetime.timedelta(days=VALID_DAYS)
        ca_key = ec.generate_private_key(ec.SECP256R1())
        ca_name = _name(f"shoal run {run_id} CA")
        ca_ski = x509.SubjectKeyIdentifier.from_public_key(ca_key.public_key())
        ca = (x509.CertificateBuilder().subject_name(ca_name).issuer_name(ca_name)
              .public_key(ca_key.public_key()).serial_number(x509.random_serial_number())
              .not_valid_before(start).not_valid_after(end)
              .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
              .add_extension(x509.KeyUsage(digital_signature=False, content_commitment=False, key_encipherment=False,
                                           data_encipherment=False, key_agreement=False, key_cert_sign=True,
                                           crl_sign=True, encipher_only=False, decipher_only=False), critical=True)
              .add_extension(ca_ski, critical=False)
              .sign(ca_key, hashes.SHA256()))

        def leaf(cn: str, usage, sans: list[x509.GeneralName]):
            key = ec.generate_private_key(ec.SECP256R1())
            b = (x509.CertificateBuilder().subject_name(_name(cn)).issuer_name(ca_name)
                 .public_key(key.public_key()).serial_number(x509.random_serial_number())
                 .not_valid_before(start).not_valid_after(end)
                 .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
                 .add_extension(x509.KeyUsage(digital_signature=True, content_commitment=False, key_encipherment=False,
                                              data_encipherment=False, key_agreement=False, key_cert_sign=False,
                                              crl_sign=False, encipher_only=False, decipher_only=False), critical=True)
                 .add_extension(x509.ExtendedKeyUsage([usage]), critical=False)
                 .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
                 .add_extension(x509.AuthorityKeyIdentifier.from_issuer_subject_key_identifier(ca_ski), critical=False)
                 .add_extension(x509.SubjectAlternativeName(sans), critical=False))
            return key, b.sign(ca_key, hashes.SHA256())

        hosts = tuple(dict.fromkeys(hosts))                    # each once, in order
        server_key, server = leaf(f"shoal run {run_id} router", ExtendedKeyUsageOID.SERVER_AUTH,
                                  [san_of(h) for h in hosts])
        client_key, client = leaf(f"shoal run {run_id} robot host", ExtendedKeyUsageOID.CLIENT_AUTH,
                                  [x509.DNSName(CLIENT_NAME)])
        out = cls(d / "ca.pem", d / "server.pem", d / "server.key", d / "client.pem", d / "client.key", hosts)
        for path, text in ((out.ca, _pem_cert(ca)), (out.server_certificate, _pem_cert(server)),
                           (out.server_key, _pem_key(server_key)), (out.client_certificate, _pem_cert(client)),
                           (out.client_key, _pem_key(client_key))):
            _write_private(path, text)
        return out

    def apply(self, conf) -> None:
        """The router's TLS listener: its certificate and key, and client certificates required,
        signed by the run's authority (zenoh's mTLS is TLS 1.3 only)."""
        tls = "transport/link/tls/"
        conf.insert_json5(tls + "root_ca_certificate", json.dumps(str(self.ca)))
        conf.insert_json5(tls + "listen_certificate", json.dumps(str(self.server_certificate)))
        conf.insert_json5(tls + "listen_private_key", json.dumps(str(self.server_key)))
        conf.insert_json5(tls + "enable_mtls", "true")

    def client_bundle(self) -> dict:
        """What a robot host's credentials file carries (``zenoh_auth.TlsClient``): PEM text."""
        return {"ca": self.ca.read_text(), "certificate": self.client_certificate.read_text(),
                "private_key": self.client_key.read_text()}


__all__ = ["RunCertificates", "TlsEndpointError", "VALID_DAYS", "endpoint_host", "is_tls", "san_of"]
