"""Which robot the server talks to, and why a connection to it failed.

The SDK reports every failed TLS handshake as "The robot may be offline or otherwise
unreachable", while the gRPC error it wraps says what was wrong with the certificate:
the server says that instead, with what to pass. A robot may also be pinned by its
serial number (`--robot-option serial=...`), checked before any credential is sent.
"""

from __future__ import annotations

UNKNOWN_CA = (
    "certificate signature failure",
    "certificate_verify_failed",
    "certificate verify failed",
    "unable to get local issuer certificate",
    "self signed certificate",
    "self-signed certificate",
    "unknown ca",
)
WRONG_NAME = ("hostname verification", "peer name", "no match found for server name", "not in peer certificate")
EXPIRED = ("certificate has expired", "certificate is not yet valid")


class RobotIdentityError(RuntimeError):
    """The robot is not the one the server was told to drive, or cannot be trusted."""


def wrapped_details(error: BaseException) -> str:
    """The text of the gRPC error an SDK error wraps (its details and debug string)."""
    inner = getattr(error, "error", None)
    parts = [str(error)]
    for name in ("details", "debug_error_string"):
        fn = getattr(inner, name, None)
        if callable(fn):
            try:
                parts.append(str(fn()))
            except Exception:
                pass
    return " ".join(parts)


def explain_connect_error(error: BaseException, hostname: str, ca: str) -> str | None:
    """What a certificate problem means and what to pass, or None when it is not one."""
    text = wrapped_details(error).lower()
    trusted = f"the CA in {ca}" if ca else "Boston Dynamics' root CA"
    if any(k in text for k in UNKNOWN_CA):
        return (
            f"the robot at {hostname} presented a certificate not signed by {trusted} (unknown CA): "
            "pass the robot's CA with --robot-option ca=PATH"
        )
    if any(k in text for k in WRONG_NAME):
        return (
            f"the robot at {hostname} presented a certificate for another name than the Spot API's "
            "(api.spot.robot and the other authorities): this is not a Spot API server, or its certificate "
            "was made for another name"
        )
    if any(k in text for k in EXPIRED):
        return f"the robot at {hostname} presented an expired (or not yet valid) certificate: check both clocks"
    return None


def check_serial(robot, serial: str) -> str:
    """The robot's serial number (RobotId, no credentials needed); RobotIdentityError when
    it is pinned and differs, before any credential goes to it."""
    found = robot.get_id().serial_number
    if serial and found != serial:
        raise RobotIdentityError(
            f"the robot at this address is serial {found}, not {serial} (--robot-option serial): refused, "
            "no credentials sent"
        )
    return found
