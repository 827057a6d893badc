import os

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")


@pytest.fixture
def spot_api(tmp_path):
    """`teleop sim spot-api` in its own process: (port, CA path, process), stopped after."""
    from spot_users import start_spot_api

    port, ca, proc = start_spot_api(tmp_path / "tls")
    yield port, ca, proc
    if proc.poll() is None:
        proc.terminate()
        proc.wait(timeout=10)
