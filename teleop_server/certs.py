"""A self-signed certificate for this machine's addresses, made once, so the headset
gets a secure context (WebXR requires one) without any outside service.

The certificate is reused while it covers the same names; a new LAN address makes a
new one. The headset must trust it once (open the URL, accept the warning), or the
page is reached over USB through `adb reverse` at https://localhost.
"""

from __future__ import annotations

import datetime
import ipaddress
import json
import socket
from pathlib import Path

import ifaddr
from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import NameOID

from teleop_core.private_files import write_private

VALID_DAYS = 825  # the longest validity Apple/Android browsers accept for a leaf


def lan_addresses() -> list[str]:
    """IPv4 addresses of this machine's interfaces, loopback first."""
    out = ["127.0.0.1"]
    for adapter in ifaddr.get_adapters():
        for ip in adapter.ips:
            if isinstance(ip.ip, str) and ip.ip not in out and not ip.ip.startswith("169.254."):
                out.append(ip.ip)
    return out


def ensure_certificate(directory: Path, addresses: list[str] | None = None) -> tuple[Path, Path, str]:
    """(cert path, key path, SHA-256 fingerprint); made if missing or not covering `addresses`."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    cert_path, key_path, names_path = directory / "cert.pem", directory / "key.pem", directory / "names.json"
    addresses = sorted(set(addresses or lan_addresses()))
    dns = sorted({"localhost", socket.gethostname()})
    names = {"ip": addresses, "dns": dns}
    if cert_path.exists() and key_path.exists() and names_path.exists():
        if json.loads(names_path.read_text()) == names:
            cert = x509.load_pem_x509_certificate(cert_path.read_bytes())
            if cert.not_valid_after_utc > datetime.datetime.now(datetime.UTC) + datetime.timedelta(days=1):
                return cert_path, key_path, fingerprint(cert)
    key = ec.generate_private_key(ec.SECP256R1())
    subject = x509.Name(
        [
            x509.NameAttribute(NameOID.COMMON_NAME, "Spot teleop"),
            x509.NameAttribute(NameOID.ORGANIZATION_NAME, "Spot immersive teleoperation"),
        ]
    )
    now = datetime.datetime.now(datetime.UTC)
    san = [x509.DNSName(d) for d in dns] + [x509.IPAddress(ipaddress.ip_address(a)) for a in addresses]
    cert = (
        x509.CertificateBuilder()
        .subject_name(subject)
        .issuer_name(subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - datetime.timedelta(minutes=5))
        .not_valid_after(now + datetime.timedelta(days=VALID_DAYS))
        .add_extension(x509.SubjectAlternativeName(san), critical=False)
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(x509.ExtendedKeyUsage([x509.oid.ExtendedKeyUsageOID.SERVER_AUTH]), critical=False)
        .sign(key, hashes.SHA256())
    )
    pem = key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption())
    write_private(key_path, pem)
    cert_path.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    names_path.write_text(json.dumps(names))
    return cert_path, key_path, fingerprint(cert)


def fingerprint(cert: x509.Certificate) -> str:
    return ":".join(f"{b:02X}" for b in cert.fingerprint(hashes.SHA256()))
