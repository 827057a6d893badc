"""The control loop's safety timing on a clock the test moves: a lost heartbeat stops the
base and holds the arm within the timeout and a tick; a held stick never drives off after
a hold; a stop holds through fresh input. No sleeping: each test runs in milliseconds and
means the same on a busy machine."""

import json

import pytest

from sim.robot import SimRobot
from teleop_core.clock import ManualClock
from teleop_server import messages
from teleop_server.config import ControlSettings
from teleop_server.control_loop import ControlLoop

TICK = 0.002  # s: the loop's 500 Hz
TIMEOUT = 0.3  # s: the heartbeat timeout


def _pose(clock: ManualClock, seq: int, stick_y: float, grip: float = 0.0) -> messages.PoseMessage:
    """A pose message made now: the left thumbstick pushed `stick_y` (negative: forward)."""
    hand = {"p": [0.1, 1.2, -0.4], "q": [0, 0, 0, 1], "trigger": 0.0, "buttons": []}
    return messages.parse_pose(
        json.dumps(
            {
                "type": "pose",
                "seq": seq,
                "t": clock.time() * 1e3,
                "source": "xr",
                "hands": {
                    "left": hand | {"grip": 0.0, "axes": [0, 0, 0.0, stick_y]},
                    "right": hand | {"grip": grip, "axes": [0, 0, 0, 0]},
                },
                "head": {"p": [0, 1.6, 0], "q": [0, 0, 0, 1]},
            }
        )
    )


@pytest.fixture
def rig():
    clock = ManualClock()
    loop = ControlLoop(SimRobot(), settings=ControlSettings(heartbeat_timeout=TIMEOUT), clock=clock)
    loop.set_holder("op")
    return clock, loop


def _run(clock, loop, seconds: float, stick_y: float | None, seq: list[int]) -> None:
    """`seconds` of ticks; the page sends a pose (with a heartbeat) every 20 ms when
    `stick_y` is given, and is silent when it is None. The server listens throughout."""
    for k in range(round(seconds / TICK)):
        loop.listening()
        if stick_y is not None and k % 10 == 0:
            seq[0] += 1
            assert loop.submit("op", _pose(clock, seq[0], stick_y)) is None
            loop.heartbeat("op")
        loop.tick(clock.monotonic())
        clock.advance(TICK)


def test_a_lost_heartbeat_stops_the_base_within_the_timeout_and_a_held_stick_never_resumes(rig):
    clock, loop = rig
    seq = [0]
    _run(clock, loop, 0.1, -0.0, seq)  # at neutral first: the base is armed
    _run(clock, loop, 0.2, -1.0, seq)  # full forward
    assert loop.base_source == "thumbstick" and loop.base_velocity[0] > 0.1
    last_heard = clock.monotonic()
    stopped_at = None
    for _ in range(round(1.0 / TICK)):  # the page goes silent
        loop.listening()
        loop.tick(clock.monotonic())
        if loop.base_source == "none" and stopped_at is None:
            stopped_at = clock.monotonic()
        clock.advance(TICK)
    assert stopped_at is not None and stopped_at - last_heard <= TIMEOUT + 0.02 + 2 * TICK
    assert loop.hold_reason == "operator link lost" and not loop.live
    assert [e["type"] for e in loop.events][-1] == "operator_lost"
    # The link comes back with the stick still held forward: nothing moves ...
    _run(clock, loop, 0.3, -1.0, seq)
    assert loop.live and loop.base_velocity == (0.0, 0.0) and loop.base_waiting == "thumbstick"
    # ... until the stick has been seen at neutral.
    _run(clock, loop, 0.05, 0.0, seq)
    _run(clock, loop, 0.1, -1.0, seq)
    assert loop.base_velocity[0] > 0.1


def test_a_stop_holds_through_fresh_input_and_its_reset_moves_nothing(rig):
    clock, loop = rig
    seq = [0]
    _run(clock, loop, 0.1, 0.0, seq)
    _run(clock, loop, 0.1, -1.0, seq)
    assert loop.base_velocity[0] > 0.1
    loop.estop(True)
    _run(clock, loop, 0.5, -1.0, seq)  # the operator pushes on
    assert loop.hold_reason == "e-stop" and loop.base_source == "none" and not loop.engaged
    loop.estop(False)
    _run(clock, loop, 0.2, -1.0, seq)
    assert loop.base_velocity == (0.0, 0.0), "a reset alone never drives off"
    _run(clock, loop, 0.05, 0.0, seq)
    _run(clock, loop, 0.1, -1.0, seq)
    assert loop.base_velocity[0] > 0.1


def test_the_tick_runs_at_the_time_it_is_given_not_the_machines(rig):
    clock, loop = rig
    seq = [0]
    _run(clock, loop, 0.1, 0.0, seq)
    assert loop.live and not loop.deaf
    later = clock.monotonic() + 2 * TIMEOUT  # a tick handed a time past the timeout ...
    loop.tick(later)
    assert loop.deaf and loop.base_source == "none" and loop.last_tick == later  # ... holds at that time
