"""The physics thread keeps the robot's clock running and state is readable meanwhile."""

import time

import numpy as np
from helpers import wait_for

from sim.camera import SimStereoCamera
from sim.robot import SimRobot
from teleop_core.realtime import RealTimeLoop


def test_loop_ticks_on_absolute_deadlines():
    ticks = []
    loop = RealTimeLoop(lambda: ticks.append(time.perf_counter()), 0.01, "test")
    loop.start()
    time.sleep(0.5)  # the loop runs for real: its ticks over this time are what is measured
    loop.stop()
    assert 35 <= len(ticks) <= 55  # about 50 ticks: a loose bound, this is no benchmark


def test_a_loop_asks_for_real_time_priority_and_says_what_it_got():
    import os

    seen = []
    loop = RealTimeLoop(lambda: seen.append(os.sched_getscheduler(0)), 0.01, "test", realtime_priority=5)
    loop.start()
    time.sleep(0.1)  # a few real ticks, each reporting the scheduler it ran under
    loop.stop()
    # What the loop reports is what its thread runs at: FIFO where the OS allows it.
    assert seen and all(p == (os.SCHED_FIFO if loop.scheduling == "fifo 5" else os.SCHED_OTHER) for p in seen)
    assert loop.scheduling in ("fifo 5", "normal")
    if loop.scheduling == "fifo 5":  # one that cannot keep its rate gives the priority back
        # A tick that takes 150 ms of a 10 ms period: a loop that cannot keep its rate.
        slow_tick = lambda: (seen.append(os.sched_getscheduler(0)), time.sleep(0.15))  # noqa: E731
        slow = RealTimeLoop(slow_tick, 0.01, "slow", realtime_priority=5)
        seen.clear()
        slow.start()
        time.sleep(0.5)  # long enough for the slow loop to fall 100 ms behind and give the priority back
        slow.stop()
        assert slow.scheduling == "normal (gave up fifo)" and seen[0] == os.SCHED_FIFO
        assert seen[-1] == os.SCHED_OTHER
    plain = RealTimeLoop(lambda: seen.append(os.sched_getscheduler(0)), 0.01, "test")
    seen.clear()
    plain.start()
    time.sleep(0.05)  # a few real ticks
    plain.stop()
    assert seen and set(seen) == {os.SCHED_OTHER} and plain.scheduling == "normal"


def test_a_tick_that_raises_does_not_stop_the_loop():
    calls = []

    def tick():
        calls.append(1)
        raise RuntimeError("boom")

    loop = RealTimeLoop(tick, 0.01, "test")
    loop.start()
    time.sleep(0.2)  # a failing tick, then the ones after it, for real
    loop.stop()
    assert len(calls) > 5


def test_physics_thread_advances_sim_time_and_state_reads_are_safe():
    robot = SimRobot()
    robot.start()
    try:
        t0 = robot.state().time
        robot.command_base(0.5, 0.0, 0.0, timeout=1.0)
        states = []
        end = time.time() + 1.0
        while time.time() < end:
            states.append(robot.state())
            time.sleep(0.005)  # sampling the sim as it runs in real time
        assert robot.state().time - t0 > 0.5
        times = np.array([s.time for s in states])
        assert np.all(np.diff(times) >= 0)
        assert all(np.all(np.isfinite(s.arm_q)) for s in states)
        assert robot.state().base_pose[0] > 2.05
    finally:
        robot.close()


def test_camera_thread_delivers_numbered_frames():
    robot = SimRobot()
    camera = SimStereoCamera(robot, eye_size=240, fps=15)
    heard = []
    camera.add_listener(lambda f: heard.append(f.frame_number))
    robot.start()
    camera.start()
    try:
        wait_for(lambda: camera.latest() is not None and camera.latest().frame_number >= 3, 20)
        f = camera.latest()
        assert f is not None and f.frame_number >= 3
        assert f.image.shape == (240, 480, 3)
        assert abs(f.capture_time - time.time()) < 10
        assert heard and heard == sorted(heard)
    finally:
        camera.stop()
        robot.close()
