"""The station's TLS: a CA of the mission's own and the station's certificate signed by
it (`teleop station --make-certificates DIR`); each robot is given the CA, so it talks
to this station and no other."""

from __future__ import annotations

from pathlib import Path

from teleop_core import certificates as c
from teleop_fleet.zenoh_config import TlsFiles


def make_station_certificates(folder: Path, hosts: tuple[str, ...] = ("localhost",), ips=("127.0.0.1",)) -> TlsFiles:
    """ca.pem (for the robots), station.pem and station.key (the station's, 0600) in `folder`."""
    folder.mkdir(parents=True, exist_ok=True)
    ca_key, key = c.new_key(), c.new_key()
    ca_name = c.name("teleop station CA", "teleop")
    ca = c.issue(ca_name, ca_key, 3650, ca=True)
    cert = c.issue(
        c.name(hosts[0] if hosts else "station", "teleop"),
        key,
        825,
        issuer=ca_name,
        issuer_key=ca_key,
        sans=c.alt_names(list(hosts), list(ips)),
        server_auth=True,
    )
    ca_path, cert_path, key_path = folder / "ca.pem", folder / "station.pem", folder / "station.key"
    c.write_pem(ca, ca_path)
    c.write_pem(cert, cert_path, key, key_path)
    return TlsFiles(ca_path, cert_path, key_path)
