"""The lab view: the ground truth a rehearsal reads from the sim in its own process
(`teleop sim spot-api --lab-view`), over a Unix socket that admits only its key's holder."""

import os
import stat
import tempfile
from multiprocessing import AuthenticationError
from multiprocessing.connection import Client
from pathlib import Path

import numpy as np
import pytest
from helpers import wait_for

from sim.lab_view import RemoteLabView, key_path
from sim.spot_api.process import SpotApiProcess


def test_the_lab_view_answers_from_the_sim_process_and_refuses_what_it_does_not_know():
    work = Path(tempfile.mkdtemp(prefix="teleop-lab-view-"))  # private (0700), as the mission's
    api = SpotApiProcess(work, {"SPOT_USERNAME": "officer", "SPOT_PASSWORD": "pw"}, lab_view=work / "lab.sock")
    try:
        assert stat.S_IMODE(os.stat(key_path(work / "lab.sock")).st_mode) == 0o600
        lab = RemoteLabView(work / "lab.sock")
        t0 = lab.state().time
        wait_for(lambda: lab.state().time - t0 >= 0.2, 10)
        assert lab.state().time - t0 >= 0.2, "the sim runs in its own process"
        # Placing an object moves it in that process; the view reads it back.
        start = lab.body_position("bottle_1")
        lab.place_object("bottle_1", start + [0.0, 0.05, 0.002])
        assert np.linalg.norm(lab.body_position("bottle_1")[:2] - (start[:2] + [0.0, 0.05])) < 0.01
        axes = lab.body_axes("arm_tool")
        assert np.allclose(axes.T @ axes, np.eye(3), atol=1e-6)
        assert any(hx > 0.2 and hy > 0.2 for _, _, hx, hy in lab.table_tops())
        seen = lab.perceive()
        assert seen.grid.cells.size > 100 and np.allclose(seen.pose, lab.state().base_pose, atol=0.05)
        # Anything but the listed questions is refused with a clear error; the view goes on.
        with pytest.raises(RuntimeError, match="does not answer 'command_base'"):
            lab._ask("command_base", 1.0, 0.0, 0.0)
        with pytest.raises(RuntimeError, match="KeyError|ValueError"):
            lab.body_position("no_such_body")
        assert lab.tool_position().shape == (3,)
        lab.close()
        # A caller without the key is turned away.
        with pytest.raises(AuthenticationError):
            Client(str(work / "lab.sock"), family="AF_UNIX", authkey=b"not the key")
        assert RemoteLabView(work / "lab.sock").state().time > t0, "still answering the keyholder"
    finally:
        api.stop()


def _running(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"  # a zombie has stopped
    except OSError:
        return False


def test_the_sim_process_stops_when_what_started_it_is_killed(tmp_path):
    """A rehearsal killed hard (SIGKILL, a CI timeout) cannot stop its sim; left running,
    the sim would take a core from every test after it."""
    import signal
    import subprocess
    import sys

    work = Path(tempfile.mkdtemp(prefix="teleop-orphan-"))
    starter = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import sys, time\n"
            "from pathlib import Path\n"
            "from sim.spot_api.process import SpotApiProcess\n"
            f"api = SpotApiProcess(Path({str(work)!r}), {{'SPOT_USERNAME': 'u', 'SPOT_PASSWORD': 'p'}})\n"
            "print(api.proc.pid, flush=True)\n"
            "time.sleep(300)\n",  # held until the test kills it
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        sim = int(starter.stdout.readline())
        assert _running(sim)
        starter.send_signal(signal.SIGKILL)
        starter.wait(timeout=10)
        wait_for(lambda: not _running(sim), 20)
        gone = not _running(sim)
        if not gone:
            os.kill(sim, signal.SIGKILL)
        assert gone, "the sim outlived the process that started it"
        assert "the process that started this one is gone" in (work / "spot-api.log").read_text()
    finally:
        if starter.poll() is None:
            starter.kill()
