"""The simulated Spot's TLS: a CA of its own and a certificate for the Spot authorities.

The SDK checks each channel's certificate against the CA it trusts and the authority's
name, as on the robot; a test that wants a certificate from another CA, or for other
names, makes one here and hands the folder to `teleop sim spot-api --tls`.
"""

from __future__ import annotations

from pathlib import Path

#: The names the SDK checks on its TLS channels: the fixed authorities, and ours for the rest.
AUTHORITIES = ("auth.spot.robot", "api.spot.robot", "id.spot.robot")
API_AUTHORITY = "api.spot.robot"
SPOT_NAMES = (*AUTHORITIES, "*.spot.robot", "localhost")
CA_DAYS = 3650


def make_tls(folder: Path, names: tuple[str, ...] = SPOT_NAMES) -> tuple[Path, Path, Path]:
    """A CA and a server certificate for `names` (made once, kept): (ca, cert, key)."""
    from teleop_core import certificates

    folder = Path(folder)
    ca_path, cert_path, key_path = folder / "ca.pem", folder / "server.pem", folder / "server.key"
    if ca_path.exists() and cert_path.exists() and key_path.exists():
        return ca_path, cert_path, key_path
    folder.mkdir(parents=True, exist_ok=True, mode=0o700)
    ca_key, ca_name = certificates.new_key(), certificates.name("teleop sim spot-api CA")
    ca = certificates.issue(ca_name, ca_key, CA_DAYS, ca=True)
    key = certificates.new_key()
    sans = certificates.alt_names(names, ["127.0.0.1"])
    cert = certificates.issue(certificates.name(names[0]), key, CA_DAYS, issuer=ca_name, issuer_key=ca_key, sans=sans)
    certificates.write_pem(ca, ca_path)
    certificates.write_pem(cert, cert_path, key, key_path)
    return ca_path, cert_path, key_path
