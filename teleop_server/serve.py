"""`teleop serve`: the server on a robot, over HTTPS, until Ctrl-C.

Also `ServerThread`, the same server on a background thread, for tests and
benchmarks that drive it from the outside.
"""

from __future__ import annotations

import logging
import secrets
import ssl
import threading
import time
import urllib.request
from typing import Any

import uvicorn

from teleop_core import collector
from teleop_core.parent_watch import watch_parent
from teleop_core.ports import free_port
from teleop_server.app import create_app
from teleop_server.certs import ensure_certificate, lan_addresses
from teleop_server.config import ServerConfig

log = logging.getLogger(__name__)


TLS_CIPHERS = "ECDHE+AESGCM:ECDHE+CHACHA20"


def _uvicorn_config(config: ServerConfig, log_level: str = "warning", app=None) -> uvicorn.Config:
    app = app if app is not None else create_app(config)
    kwargs: dict[str, Any] = {}
    if not config.http:
        cert, key, _ = ensure_certificate(config.state_dir / "tls")
        # AEAD suites with forward secrecy only: TLS 1.2 clients get no CBC-SHA1.
        kwargs = {"ssl_certfile": str(cert), "ssl_keyfile": str(key), "ssl_ciphers": TLS_CIPHERS}
    return uvicorn.Config(
        app, host=config.host, port=config.port, log_level=log_level, timeout_graceful_shutdown=3, ws="none", **kwargs
    )


def banner(config: ServerConfig) -> str:
    scheme = "http" if config.http else "https"
    hosts = ["127.0.0.1"] if config.http or config.host in ("127.0.0.1", "localhost") else lan_addresses()
    if config.host not in ("0.0.0.0", "::") and config.host not in hosts:
        hosts = [config.host]
    lines = ["Spot teleop server is up.", "Open on the headset (Quest browser) and press Enter VR:"]
    lines += [f"  {scheme}://{h}:{config.port}/?token={config.token}" for h in hosts]
    lines += [
        f"Supervisor token (resets any e-stop, from the API): {config.supervisor_token}",
        f"External S-graph system's token (an autonomy's rights only): {config.sgraph_token}",
        "The supervision console, on a desktop browser:",
        f"  {scheme}://{hosts[0]}:{config.port}/console?token={config.token}",
        f"  watch only (may stop the robot, commands nothing): {scheme}://{hosts[0]}:{config.port}/console?token={config.observer_token}",
    ]
    if not config.http:
        _, _, fp = ensure_certificate(config.state_dir / "tls")
        lines += [
            "The certificate is self-signed for this machine: the first time, the headset warns;",
            "choose Advanced -> Proceed. Its SHA-256 fingerprint, to compare:",
            f"  {fp}",
            f"Over USB instead: adb reverse tcp:{config.port} tcp:{config.port}, then "
            f"https://localhost:{config.port}/?token={config.token}",
        ]
    else:
        lines.append("Plain HTTP: WebXR works only on this machine (localhost).")
    lines.append(config.ice.describe())
    if config.video.pipeline == "low-latency":
        lines.append(
            "Video follows the link: transport-wide feedback "
            + ("on (a link that slows is read within a frame)" if config.video.transport_feedback else "off")
        )
    lines.append("Ctrl-C stops the robot and the server.")
    return "\n".join(lines)


def run(config: ServerConfig, exit_with_parent: bool = False) -> int:
    """Serve until Ctrl-C or SIGTERM; with `exit_with_parent`, also once the process that
    started this one is gone (a benchmark's or rehearsal's server)."""
    config.token = config.token or secrets.token_urlsafe(12)
    app = create_app(config)
    server = uvicorn.Server(_uvicorn_config(config, log_level="info", app=app))
    if exit_with_parent:

        def parent_gone() -> None:
            print("the process that started this one is gone: stopping", flush=True)
            server.should_exit = True  # the same graceful shutdown as Ctrl-C: the robot stopped first

        watch_parent(parent_gone)
    # The banner prints once the socket listens; uvicorn's own startup log shows it too.
    threading.Thread(target=_print_when_up, args=(server, config), daemon=True).start()
    try:
        server.run()  # on Ctrl-C uvicorn shuts down (robot stopped, peers closed), then re-raises it
    except KeyboardInterrupt:
        pass
    except SystemExit:  # uvicorn's own exit when the start failed: the reason is ours to say
        if getattr(app.state, "start_error", None) is None:
            raise
    failed = getattr(app.state, "start_error", None)
    if failed:
        # The reason is the last line: everything that had started is stopped already.
        print(f"teleop server did not start, the robot stopped: {failed}", flush=True)
        return 1
    print("teleop server stopped.", flush=True)
    return 0


def _print_when_up(server: uvicorn.Server, config: ServerConfig) -> None:
    while not server.started and not server.should_exit:
        time.sleep(0.05)
    if server.started:
        # This process is the server's own: what start-up built lives as long as it does,
        # and leaves the collector's passes (a server inside another program, as in the
        # tests, leaves its host's collector alone).
        collector.settle()
        print(banner(config), flush=True)


class ServerThread:
    """The full server on a background thread: `with ServerThread(cfg) as srv: srv.url`."""

    def __init__(self, config: ServerConfig, runtime=None, startup_timeout: float = 60.0):
        self.config = config
        config.token = config.token or secrets.token_urlsafe(12)
        if not config.port:
            config.port = free_port()
        self.app = create_app(config, runtime)
        self.server = uvicorn.Server(_uvicorn_config(config, app=self.app))
        self._thread = threading.Thread(target=self.server.run, name="teleop-server", daemon=True)
        self.startup_timeout = startup_timeout

    @property
    def url(self) -> str:
        host = "127.0.0.1" if self.config.host in ("0.0.0.0", "") else self.config.host
        return f"{'http' if self.config.http else 'https'}://{host}:{self.config.port}"

    @property
    def runtime(self):
        return self.app.state.runtime

    def start(self) -> ServerThread:
        self._thread.start()
        deadline = time.time() + self.startup_timeout
        while not self.server.started:
            if not self._thread.is_alive() or time.time() > deadline:
                raise RuntimeError("the teleop server did not start")
            time.sleep(0.05)
        # Our own self-signed certificate, on this machine: nothing to verify.
        context = None if self.config.http else ssl._create_unverified_context()
        urllib.request.urlopen(f"{self.url}/api/health", timeout=5, context=context).read()
        return self

    def stop(self) -> None:
        if getattr(self.app.state, "runtime", None) is not None:
            self.app.state.runtime.console.close()  # its streams end first, so shutdown waits on none
        self.server.should_exit = True
        self._thread.join(timeout=15)

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()
