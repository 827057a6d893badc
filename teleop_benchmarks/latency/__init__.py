"""`teleop bench latency`: glass-to-glass, its stages, control, motion-to-photon, pedal
and data-channel latency of the whole stack, with the simulator running.

Each run starts the teleop server on the sim (its own process) at one codec, size and
rate, connects a client (a Python aiortc client, or the real page in headless
Chromium with IWER), drives scripted controller steps with the grip held and a pedal
profile through the pty emulator, and collects the server's raw timings: every
timestamp is on this machine's wall clock, so no clock sync is assumed. A comparison
run with plain aiortc (its pacing, RGB frames, default encoder) sits beside ours.
"""

from teleop_benchmarks.latency.runner import run

__all__ = ["run"]
