"""What a benchmark or rehearsal starts stops with it, even when it is killed outright:
a server, sim or TURN server left behind would take a core from whatever runs next."""

import subprocess
import sys
from pathlib import Path

import httpx
from helpers import wait_for

from teleop_server.serve import free_port

# A middle process that starts the command, says its pid and waits: the test kills it
# with SIGKILL, so it can clean nothing up.
MIDDLE = "import subprocess, sys; p = subprocess.Popen(sys.argv[1:]); print(p.pid, flush=True); p.wait()"
TURN_MIDDLE = (
    "import sys, time; from teleop_netlab.turn_server import TurnServer; t = TurnServer(secret='s').start(); "
    "print(t.proc.pid, flush=True); time.sleep(600)"  # held until the test kills it
)


def alive(pid: int) -> bool:
    """Running, not a zombie left for init to reap."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError):
        return False
    return state not in ("Z", "X")


def orphan(middle: subprocess.Popen, ready) -> int:
    """Wait until the grandchild is up, kill the middle process; the grandchild's pid."""
    pid = int(middle.stdout.readline())
    try:
        assert wait_for(lambda: ready(pid), 60, period=0.3), "the child came up"
    finally:
        middle.kill()
        middle.wait()
    return pid


def test_a_servers_parent_killed_outright_takes_the_server_with_it(tmp_path):
    port = free_port()
    serve = [sys.executable, "-m", "teleop_server.cli", "serve", "--exit-with-parent", "--http"]
    serve += ["--host", "127.0.0.1", "--port", str(port), "--token", "t", "--eye-size", "240"]
    serve += ["--state-dir", str(tmp_path)]
    middle = subprocess.Popen([sys.executable, "-c", MIDDLE, *serve], stdout=subprocess.PIPE, text=True)

    def up(_pid=None) -> bool:
        try:
            return httpx.get(f"http://127.0.0.1:{port}/api/health", timeout=1).status_code == 200
        except httpx.HTTPError:
            return False

    pid = orphan(middle, up)
    try:
        assert wait_for(lambda: not alive(pid), 30, period=0.2), "the server outlived its parent"
        assert not up()
    finally:
        if alive(pid):
            subprocess.run(["kill", "-9", str(pid)])


def test_a_turn_servers_parent_killed_outright_takes_coturn_with_it():
    middle = subprocess.Popen([sys.executable, "-c", TURN_MIDDLE], stdout=subprocess.PIPE, text=True)
    pid = orphan(middle, alive)
    try:
        assert wait_for(lambda: not alive(pid), 10, period=0.2), "coturn outlived its parent"
    finally:
        if alive(pid):
            subprocess.run(["kill", "-9", str(pid)])


PARSER_MIDDLE = """
import time
from sgraph_link.store import GraphStore
if __name__ == "__main__":
    store = GraphStore()
    store.start()
    while store.worker_pid() is None:
        time.sleep(0.05)  # the child waits for its worker (no test helpers in a child)
    print(store.worker_pid(), flush=True)
    time.sleep(600)  # held until the test kills it
"""


def test_the_s_graph_stores_worker_goes_with_a_server_killed_outright(tmp_path):
    script = tmp_path / "middle.py"
    script.write_text(PARSER_MIDDLE)
    middle = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, text=True, cwd=Path.cwd())
    pid = orphan(middle, alive)
    try:
        assert wait_for(lambda: not alive(pid), 10, period=0.2), "the S-graph store's worker outlived its server"
    finally:
        if alive(pid):
            subprocess.run(["kill", "-9", str(pid)])
