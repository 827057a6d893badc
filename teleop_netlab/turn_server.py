"""A real TURN server (Debian's coturn) on 127.0.0.1, for the tests and benchmarks.

Long-term credentials with a static user, or coturn's REST-API shared secret; relay
addresses on loopback only (`--allow-loopback-peers` is what lets two peers on this
machine reach each other's allocations). Nothing listens beyond 127.0.0.1.
"""

from __future__ import annotations

import secrets
import shutil
import socket
import subprocess
import tempfile
import time
from pathlib import Path

from teleop_core.parent_watch import signal_with_parent
from teleop_core.ports import free_port

REALM = "teleop.test"


def _free_range(count: int = 200) -> tuple[int, int]:
    """A block of ports for relay allocations, found free now (bounded, on loopback)."""
    for _ in range(50):
        start = 20000 + secrets.randbelow(30000)
        ok = True
        for port in range(start, start + count, 37):
            try:
                with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                    s.bind(("127.0.0.1", port))
            except OSError:
                ok = False
                break
        if ok:
            return start, start + count - 1
    raise RuntimeError("no free port range for the TURN server's relays")


class TurnServer:
    """coturn in its own process; `url` for ICE, `user`/`password` or `secret` for auth."""

    def __init__(self, user: str = "teleop", password: str | None = None, secret: str | None = None):
        self.binary = shutil.which("turnserver")
        if self.binary is None:
            raise RuntimeError("coturn's turnserver is not installed (Debian package coturn)")
        self.user = user
        self.password = password or secrets.token_urlsafe(12)
        self.secret = secret
        self.port = 0
        self.proc: subprocess.Popen | None = None
        self._dir: tempfile.TemporaryDirectory | None = None
        self.log_path: Path | None = None

    @property
    def url(self) -> str:
        return f"turn:127.0.0.1:{self.port}?transport=udp"

    def start(self, timeout: float = 10.0) -> TurnServer:
        self._dir = tempfile.TemporaryDirectory(prefix="teleop-turn-")
        folder = Path(self._dir.name)
        self.log_path = folder / "turnserver.log"
        self.port = free_port(socket.SOCK_DGRAM)
        low, high = _free_range()
        cmd = [
            self.binary,
            "-n",
            "--listening-ip=127.0.0.1",
            "--relay-ip=127.0.0.1",
            f"--listening-port={self.port}",
            f"--min-port={low}",
            f"--max-port={high}",
            f"--realm={REALM}",
            "--no-tls",
            "--no-dtls",
            "--no-tcp",
            "--no-cli",
            "--allow-loopback-peers",
            "--fingerprint",
            f"--userdb={folder / 'turndb'}",
            f"--pidfile={folder / 'turnserver.pid'}",
            f"--log-file={self.log_path}",
            "--simple-log",
            "--no-stdout-log",
        ]
        if self.secret:
            cmd += ["--use-auth-secret", f"--static-auth-secret={self.secret}"]
        else:
            cmd += ["--lt-cred-mech", f"--user={self.user}:{self.password}"]
        self.proc = subprocess.Popen(
            cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, preexec_fn=signal_with_parent()
        )
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"turnserver exited with {self.proc.returncode}: {self.log_tail()}")
            if self._answers():
                return self
            time.sleep(0.1)
        self.stop()
        raise RuntimeError(f"turnserver did not answer on 127.0.0.1:{self.port}: {self.log_tail()}")

    def _answers(self) -> bool:
        """A STUN binding request answered: the server is up."""
        request = b"\x00\x01\x00\x00\x21\x12\xa4\x42" + secrets.token_bytes(12)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.settimeout(0.2)
            try:
                s.sendto(request, ("127.0.0.1", self.port))
                data, _ = s.recvfrom(2048)
            except OSError:
                return False
        return data[:2] == b"\x01\x01" and data[8:20] == request[8:20]

    def log_tail(self, lines: int = 20) -> str:
        if self.log_path is None:
            return ""
        for candidate in sorted(self.log_path.parent.glob("turnserver*.log")):
            return "\n".join(candidate.read_text(errors="replace").splitlines()[-lines:])
        return ""

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        if self._dir is not None:
            self._dir.cleanup()
            self._dir = None

    def __enter__(self) -> TurnServer:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
