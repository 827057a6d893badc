"""A host of the test's own: a Linux network namespace joined to this one by a veth pair
(iproute2), so a process in it reaches this machine over a real interface and an address
that is not loopback, and nothing else. Made and removed by the test; root only."""

from __future__ import annotations

import os
import shutil
import subprocess
import threading

_count = iter(range(1, 1_000_000))
_lock = threading.Lock()


def available() -> bool:
    """Whether this process may make network namespaces (root, with iproute2)."""
    return os.geteuid() == 0 and shutil.which("ip") is not None


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, text=True, timeout=10)


class NetworkNamespace:
    """`with NetworkNamespace() as ns: ns.run_prefix + [cmd...]`: a namespace `teleop-<pid>-<n>`
    with its loopback up and a veth pair, `host_ip` on this side, `inner_ip` inside (a /30 of
    10.200.0.0/16 chosen from the process id and a count, so that runs side by side differ)."""

    def __init__(self):
        with _lock:
            n = next(_count)
        self.name = f"teleop-{os.getpid()}-{n}"
        block = (os.getpid() * 7 + n) % 16384  # /30 blocks of 10.200.0.0/16
        base = block * 4
        self.host_ip = f"10.200.{base // 256}.{base % 256 + 1}"
        self.inner_ip = f"10.200.{base // 256}.{base % 256 + 2}"
        tag = f"{os.getpid() % 100000}{n}"
        self._host_if, self._inner_if = f"th{tag}"[:15], f"tn{tag}"[:15]

    @property
    def run_prefix(self) -> list[str]:
        """Put before a command to run it inside the namespace (`ip netns exec` execs it:
        its parent stays the caller, so a child that watches its parent still does)."""
        return ["ip", "netns", "exec", self.name]

    def start(self) -> NetworkNamespace:
        _ip("netns", "add", self.name)
        try:
            _ip("link", "add", self._host_if, "type", "veth", "peer", "name", self._inner_if)
            _ip("link", "set", self._inner_if, "netns", self.name)
            _ip("addr", "add", f"{self.host_ip}/30", "dev", self._host_if)
            _ip("link", "set", self._host_if, "up")
            inside = ["netns", "exec", self.name, "ip"]
            _ip(*inside, "addr", "add", f"{self.inner_ip}/30", "dev", self._inner_if)
            _ip(*inside, "link", "set", self._inner_if, "up")
            _ip(*inside, "link", "set", "lo", "up")
        except subprocess.CalledProcessError:
            self.stop()
            raise
        return self

    def stop(self) -> None:
        """Remove the namespace (its end of the pair goes with it, and so this one)."""
        subprocess.run(["ip", "link", "del", self._host_if], capture_output=True, timeout=10)
        subprocess.run(["ip", "netns", "del", self.name], capture_output=True, timeout=10)

    def __enter__(self) -> NetworkNamespace:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
