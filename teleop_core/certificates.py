"""X.509 certificates made here, for TLS within reach of this machine: the server's own
self-signed one for the headset, and the simulated robot's CA and server certificate. One
builder, so the key type, the clock skew allowed and the extensions are the same for both."""

from __future__ import annotations

import datetime
import ipaddress
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import NameOID

from teleop_core.private_files import write_private

SKEW = datetime.timedelta(minutes=5)  # valid from a little before now: clocks differ


def new_key() -> ec.EllipticCurvePrivateKey:
    return ec.generate_private_key(ec.SECP256R1())


def name(common_name: str, organisation: str | None = None) -> x509.Name:
    parts = [x509.NameAttribute(NameOID.COMMON_NAME, common_name)]
    if organisation is not None:
        parts.append(x509.NameAttribute(NameOID.ORGANIZATION_NAME, organisation))
    return x509.Name(parts)


def alt_names(dns: list[str] | tuple[str, ...] = (), ips: list[str] | tuple[str, ...] = ()) -> list[x509.GeneralName]:
    return [x509.DNSName(d) for d in dns] + [x509.IPAddress(ipaddress.ip_address(a)) for a in ips]


def issue(
    subject: x509.Name,
    key: ec.EllipticCurvePrivateKey,
    days: int,
    *,
    issuer: x509.Name | None = None,
    issuer_key: ec.EllipticCurvePrivateKey | None = None,
    sans: list[x509.GeneralName] | None = None,
    ca: bool = False,
    server_auth: bool = False,
) -> x509.Certificate:
    """A certificate for `key`, signed by `issuer_key` (itself when None: self-signed)."""
    now = datetime.datetime.now(datetime.UTC)
    builder = (
        x509.CertificateBuilder()
        .subject_name(subject)
        .issuer_name(issuer or subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - SKEW)
        .not_valid_after(now + datetime.timedelta(days=days))
    )
    if sans:
        builder = builder.add_extension(x509.SubjectAlternativeName(sans), critical=False)
    if ca:
        builder = builder.add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
    elif server_auth:
        builder = builder.add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        builder = builder.add_extension(
            x509.ExtendedKeyUsage([x509.oid.ExtendedKeyUsageOID.SERVER_AUTH]), critical=False
        )
    return builder.sign(issuer_key or key, hashes.SHA256())


def write_pem(cert: x509.Certificate, cert_path: Path, key: ec.EllipticCurvePrivateKey | None = None, key_path=None):
    """The certificate as PEM, and its key (readable by this user only) when given."""
    cert_path.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    if key is not None and key_path is not None:
        pem = key.private_bytes(
            serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()
        )
        write_private(key_path, pem)


def fingerprint(cert: x509.Certificate) -> str:
    return ":".join(f"{b:02X}" for b in cert.fingerprint(hashes.SHA256()))
