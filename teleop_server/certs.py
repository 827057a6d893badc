"""A self-signed certificate for this machine's addresses, made once, so the headset
gets a secure context (WebXR requires one) without any outside service.

The certificate is reused while it covers the same names; a new LAN address makes a
new one. The headset must trust it once (open the URL, accept the warning), or the
page is reached over USB through `adb reverse` at https://localhost.
"""

from __future__ import annotations

import datetime
import json
import socket
from pathlib import Path

import ifaddr
from cryptography import x509

from teleop_core import certificates
from teleop_core.certificates import fingerprint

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
    key = certificates.new_key()
    cert = certificates.issue(
        certificates.name("Spot teleop", "Spot immersive teleoperation"),
        key,
        VALID_DAYS,
        sans=certificates.alt_names(dns, addresses),
        server_auth=True,
    )
    certificates.write_pem(cert, cert_path, key, key_path)
    names_path.write_text(json.dumps(names))
    return cert_path, key_path, fingerprint(cert)
