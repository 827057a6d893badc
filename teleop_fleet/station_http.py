"""The station with its console's HTTP side on threads of its own, for `teleop station`,
a rehearsal that runs the fleet in one process, and tests."""

from __future__ import annotations

import secrets
import threading
import time

from teleop_core.ports import free_port
from teleop_fleet.api import make_app
from teleop_fleet.station import Station


class StationServer:
    """`with StationServer(station) as srv: srv.url, srv.token`: the station started, its
    API on 127.0.0.1 (the console's, behind the token), both stopped on the way out."""

    def __init__(self, station: Station, http_port: int = 0, token: str | None = None, startup_timeout: float = 20.0):
        import uvicorn

        self.station = station
        self.token = token or secrets.token_urlsafe(16)
        self.port = http_port or free_port()
        self.server = uvicorn.Server(
            uvicorn.Config(make_app(station, self.token), host="127.0.0.1", port=self.port, log_level="warning")
        )
        self._thread = threading.Thread(target=self.server.run, name="station-http", daemon=True)
        self.startup_timeout = startup_timeout

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def start(self) -> StationServer:
        self.station.start()
        self._thread.start()
        deadline = time.monotonic() + self.startup_timeout
        while not self.server.started:  # uvicorn says when it listens; nothing to wait on but the flag
            if not self._thread.is_alive() or time.monotonic() > deadline:
                self.station.stop()
                raise RuntimeError("the station's HTTP side did not start")
            time.sleep(0.05)
        return self

    def stop(self) -> None:
        self.server.should_exit = True
        self._thread.join(timeout=5)
        self.station.stop()

    def __enter__(self) -> StationServer:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
