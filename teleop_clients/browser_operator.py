"""Drive the real headset page from Python: headless Chromium with an emulated Quest 3.

Starts `webxr_client/driver/driver.mjs` (Node, playwright-core, IWER) and speaks its
line protocol. Tests, the latency benchmark and the scripted mission operator use it;
what reaches the server is only what a headset would send.
"""

from __future__ import annotations

import itertools
import json
import os
import shutil
import signal
import subprocess
import threading
from pathlib import Path

DRIVER = Path(__file__).resolve().parent.parent / "webxr_client" / "driver" / "driver.mjs"


class BrowserError(RuntimeError):
    """The browser driver failed or answered with an error."""

    pass


def available() -> str | None:
    """Why the browser operator cannot run here, or None when it can."""
    if shutil.which("node") is None:
        return "node is not installed"
    chromium = os.environ.get("CHROMIUM_PATH", "/usr/bin/chromium")
    if not Path(chromium).exists():
        return f"no Chromium at {chromium} (Debian package 'chromium')"
    if not (DRIVER.parent.parent / "node_modules" / "playwright-core").exists():
        return "webxr_client's npm packages are not installed (npm ci in webxr_client)"
    return None


class BrowserOperator:
    """The real page in headless Chromium with IWER's Quest 3, driven line by line over a pipe."""

    def __init__(self, log_path: Path | None = None):
        why = available()
        if why:
            raise BrowserError(why)
        self._log = open(log_path, "w") if log_path else subprocess.DEVNULL
        # Its own process group: the Chromium it starts goes with it, even when the driver
        # itself hangs and is killed (an orphaned headset page would go on rendering).
        self.proc = subprocess.Popen(
            ["node", str(DRIVER)],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=self._log,
            text=True,
            bufsize=1,
            start_new_session=True,
        )
        self._ids = itertools.count(1)
        self._lock = threading.Lock()

    def call(self, cmd: str, timeout: float = 60.0, **args) -> dict:
        """One driver command; `timeout` is how many seconds to wait for its reply."""
        return self._send(cmd, timeout, args)

    def _send(self, cmd: str, reply_within: float, args: dict) -> dict:
        with self._lock:
            i = next(self._ids)
            self.proc.stdin.write(json.dumps({"id": i, "cmd": cmd, **args}) + "\n")
            self.proc.stdin.flush()
            reply = self._read(reply_within)
        if reply.get("id") != i:
            raise BrowserError(f"out-of-order reply {reply}")
        if not reply.get("ok"):
            raise BrowserError(f"{cmd}: {reply.get('error')}")
        return reply

    def _read(self, timeout: float) -> dict:
        result: list = []
        t = threading.Thread(target=lambda: result.append(self.proc.stdout.readline()), daemon=True)
        t.start()
        t.join(timeout)
        if not result:
            self._kill()
            raise BrowserError(f"the browser driver did not answer within {timeout:.0f} s")
        if not result[0]:
            raise BrowserError(f"the browser driver exited (code {self.proc.poll()})")
        return json.loads(result[0])

    def _kill(self) -> None:
        """The driver and everything it started. SIGTERM first: Playwright starts Chromium in
        a process group of its own and closes it on that signal; then SIGKILL for what is left."""
        for sig, grace in ((signal.SIGTERM, 5.0), (signal.SIGKILL, None)):
            try:
                os.killpg(self.proc.pid, sig)
            except (ProcessLookupError, PermissionError):
                break
            try:
                self.proc.wait(timeout=grace)
                break
            except subprocess.TimeoutExpired:
                continue
        self.proc.wait()

    def __getattr__(self, cmd):
        if cmd.startswith("_"):
            raise AttributeError(cmd)
        return lambda timeout=60.0, **args: self.call(cmd, timeout=timeout, **args)

    # The driver's own waits take milliseconds as `timeout`, which the generic call above
    # would take as its seconds to wait for the reply: these pass it on to the driver.
    def wait_video(self, frames: int = 10, timeout_ms: int = 30000) -> dict:
        """Wait until the page has read `frames` frame markers from the video."""
        return self._send("wait_video", timeout_ms / 1000 + 30, {"frames": frames, "timeout": timeout_ms})

    def enter_vr(self, timeout_ms: int = 20000) -> dict:
        """Press Enter VR and wait for the emulated headset's first frames."""
        return self._send("enter_vr", timeout_ms / 1000 + 30, {"timeout": timeout_ms})

    def close(self) -> None:
        if self.proc.poll() is None:
            try:
                self.call("close", timeout=20)
            except BrowserError:
                pass
            self.proc.stdin.close()
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                pass
        self._kill()  # whatever of the browser is left
        if self._log is not subprocess.DEVNULL:
            self._log.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
