"""A development certificate authority for a launch file's hosts and nodes (`mot3d certs`).

One CA (`ca.pem`, its key `ca.key`), then per host and per node a key and a certificate signed
by it, named as `pipeline.security.certificate_paths` expects (`<name>.pem`, `<name>.key`). The
certificate's common name is the host or node name: it is the subject the generated access
control matches (`cert_common_names`). A host's certificate also carries its address (and name)
in the subject alternative names, which clients check when they connect to its router; a node's
carries its name only. Keys are ECDSA P-256 (PKCS#8 PEM), what rustls (zenoh's TLS) accepts.

For development and tests: the CA key sits next to the certificates, and they are valid for a
year. In the field, sign the same names with the organisation's own CA.
"""

from __future__ import annotations

import datetime
import ipaddress
import os
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from pipeline.security import CA_NAME, certificate_paths

VALID_DAYS = 365


def _key() -> ec.EllipticCurvePrivateKey:
    return ec.generate_private_key(ec.SECP256R1())


def _write_key(path: Path, key) -> None:
    data = key.private_bytes(
        serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()
    )
    path.write_bytes(data)
    os.chmod(path, 0o600)


def _name(common_name: str) -> x509.Name:
    return x509.Name(
        [
            x509.NameAttribute(NameOID.ORGANIZATION_NAME, "mot3d development"),
            x509.NameAttribute(NameOID.COMMON_NAME, common_name),
        ]
    )


def _san(names: list[str]) -> list[x509.GeneralName]:
    out: list[x509.GeneralName] = []
    for name in names:
        try:
            out.append(x509.IPAddress(ipaddress.ip_address(name)))
        except ValueError:
            out.append(x509.DNSName(name))
    return out


def make_ca(out: Path, now: datetime.datetime | None = None):
    """Write ca.pem / ca.key; return (certificate, key)."""
    now = now or datetime.datetime.now(datetime.timezone.utc)
    key = _key()
    cert = (
        x509.CertificateBuilder()
        .subject_name(_name("mot3d development CA"))
        .issuer_name(_name("mot3d development CA"))
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - datetime.timedelta(minutes=5))
        .not_valid_after(now + datetime.timedelta(days=VALID_DAYS))
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(
            x509.KeyUsage(False, False, False, False, False, True, True, False, False), critical=True
        )  # key_cert_sign, crl_sign
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
        .sign(key, hashes.SHA256())
    )
    cert_path, key_path = certificate_paths(out, CA_NAME)
    cert_path.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    _write_key(key_path, key)
    return cert, key


def make_certificate(
    out: Path, common_name: str, alt_names: list[str], ca, now: datetime.datetime | None = None
) -> Path:
    """Write <common_name>.pem / .key signed by `ca` (certificate, key); returns the .pem path."""
    now = now or datetime.datetime.now(datetime.timezone.utc)
    ca_cert, ca_key = ca
    key = _key()
    cert = (
        x509.CertificateBuilder()
        .subject_name(_name(common_name))
        .issuer_name(ca_cert.subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - datetime.timedelta(minutes=5))
        .not_valid_after(now + datetime.timedelta(days=VALID_DAYS))
        .add_extension(x509.SubjectAlternativeName(_san(alt_names)), critical=False)
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(
            x509.KeyUsage(True, False, False, False, False, False, False, False, False), critical=True
        )  # digital_signature
        .add_extension(
            x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]), critical=False
        )
        .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_cert.public_key()), critical=False)
        .sign(ca_key, hashes.SHA256())
    )
    cert_path, key_path = certificate_paths(out, common_name)
    cert_path.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    _write_key(key_path, key)
    return cert_path


def make_certificates(out: Path, hosts: dict[str, str], clients: list[str]) -> list[Path]:
    """The CA, one certificate per host (SAN: its address and name) and one per client name
    (the nodes, the monitor, ...). Returns the certificate paths written, CA first."""
    out.mkdir(parents=True, exist_ok=True)
    ca = make_ca(out)
    written = [certificate_paths(out, CA_NAME)[0]]
    for host, address in hosts.items():
        written.append(make_certificate(out, host, [address, host], ca))
    for name in clients:
        written.append(make_certificate(out, name, [name], ca))
    return written
