"""The sim robot's microphone: what the lab's sound sources sound like where it stands.

The lab has sound sources (the person speaks, a machine hums), each a few tones with an
amplitude at 1 m. What reaches the microphone (between the cameras) falls as 1/r with
distance, and to a quarter behind a wall or anything else in the way (one ray cast per
source, ten times a second, on a private copy of the physics state). Each chunk is
synthesised with continuous phase, its gains ramped from the last chunk's, so neither a
step nor a wall makes a click.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass

import mujoco
import numpy as np

from teleop_hardware.audio import CHUNK, SAMPLE_RATE, Microphone


@dataclass(frozen=True)
class SoundSource:
    """A source in the lab: on a body or a geom, at a height, some tones (Hz, amplitude at 1 m, of full scale)."""

    name: str
    at: str  # a body's or a geom's name
    tones: tuple[tuple[float, float], ...]
    height: float = 1.5
    syllables_hz: float = 0.0  # speech-like amplitude modulation; 0 for a steady sound


#: The person's voice is a known tone (the tests find it); the hum sits on a barrel.
LAB_SOURCES = (
    SoundSource("person_1 voice", "person_1", ((660.0, 0.25),), height=1.6, syllables_hz=3.0),
    SoundSource("machine hum", "barrel_1", ((120.0, 0.04), (240.0, 0.02)), height=0.6),
)
WALL_LOSS = 0.25  # amplitude that gets through whatever stands in the way
NEAREST = 0.3  # m: closer than this sounds as loud as this
UPDATE_PERIOD = 0.1  # s between the gains' updates
NOISE_FLOOR = 10 ** (-66 / 20)  # a quiet room's hiss, so silence is never exact


@dataclass
class SimMicrophoneConfig:
    """The sim microphone's options: which sources (all of the lab's by default)."""

    sources: tuple = ()  # names of LAB_SOURCES to keep; empty: all


class SimMicrophone(Microphone):
    """The lab's sound at the robot's cameras, from the sim's ground truth."""

    Config = SimMicrophoneConfig

    def __init__(self, robot, sources: tuple[SoundSource, ...] = LAB_SOURCES):
        self.robot = robot
        m = robot.model
        bodies = {m.body(i).name for i in range(m.nbody)}
        geoms = {m.geom(i).name for i in range(m.ngeom)}
        self.sources = tuple(s for s in sources if s.at in bodies or s.at in geoms)
        # where each is (("body" | "geom", id)) and the geoms that are its own (not in its way)
        self._where = [("body", m.body(s.at).id) if s.at in bodies else ("geom", m.geom(s.at).id) for s in self.sources]
        self._own_geoms = [
            {g for g in range(m.ngeom) if m.geom_bodyid[g] == i} if kind == "body" else {i} for kind, i in self._where
        ]
        self._data = mujoco.MjData(m)
        self._eyes = (m.site("eye_left").id, m.site("eye_right").id)
        self._gains = np.zeros(len(self.sources))
        self._last_gains = self._gains.copy()
        self._direction: tuple[float, float, float] | None = None
        self._n = 0  # samples made so far: the phase of every tone
        self._rng = np.random.default_rng(7)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._fault: str | None = None
        self.update()

    @classmethod
    def from_config(cls, config: SimMicrophoneConfig, robot=None, **_) -> SimMicrophone:
        if robot is None or not hasattr(robot, "model"):
            raise ValueError("the sim microphone listens in the sim lab: it needs the sim robot")
        keep = set(config.sources)
        return cls(robot, tuple(s for s in LAB_SOURCES if not keep or s.name in keep))

    # -- the gains -----------------------------------------------------------------------
    def start(self) -> None:
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="sim-microphone", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2)

    def _run(self) -> None:
        while not self._stop.wait(UPDATE_PERIOD):
            try:
                self.update()
                self._fault = None
            except Exception as e:  # reported, never fatal: the stream sends silence
                self._fault = f"sim microphone: {type(e).__name__}: {e}"

    def update(self) -> None:
        """The gain of each source where the microphone is now (distance, and what is in between)."""
        from sim.perception import RAY_GROUPS

        m, d = self.robot.model, self._data
        with self.robot.lock:
            d.qpos[:] = self.robot.data.qpos
        mujoco.mj_kinematics(m, d)
        mujoco.mj_collision(m, d)
        mic = (d.site_xpos[self._eyes[0]] + d.site_xpos[self._eyes[1]]) / 2.0
        yaw = float(d.qpos[m.jnt_qposadr[m.joint("base_yaw").id]])
        gains, loudest = np.zeros(len(self.sources)), (0.0, None)
        geomid = np.array([-1], np.int32)
        for i, s in enumerate(self.sources):
            kind, at = self._where[i]
            src = (d.xpos[at] if kind == "body" else d.geom_xpos[at]).copy()
            src[2] = s.height
            v = src - mic
            dist = float(np.linalg.norm(v))
            g = 1.0 / max(dist, NEAREST)
            hit = mujoco.mj_ray(m, d, mic, v / max(dist, 1e-9), RAY_GROUPS, 1, -1, geomid)
            if 0 <= hit < dist - 0.05 and int(geomid[0]) not in self._own_geoms[i]:
                g *= WALL_LOSS
            gains[i] = g
            level = g * max(a for _, a in s.tones)
            if level > loudest[0]:
                c, sn = math.cos(yaw), math.sin(yaw)
                body = (c * v[0] + sn * v[1], -sn * v[0] + c * v[1], v[2])  # world -> the cameras' frame
                n = math.sqrt(sum(x * x for x in body)) or 1.0
                loudest = (level, (body[0] / n, body[1] / n, body[2] / n))
        self._gains = gains
        self._direction = loudest[1]

    # -- the sound -----------------------------------------------------------------------
    def chunk(self, samples: int = CHUNK) -> np.ndarray:
        t = (self._n + np.arange(samples)) / SAMPLE_RATE
        ramp = np.linspace(0.0, 1.0, samples, endpoint=False)
        gains, last = self._gains, self._last_gains
        out = self._rng.normal(0.0, NOISE_FLOOR, samples)
        for i, s in enumerate(self.sources):
            g = last[i] + (gains[i] - last[i]) * ramp
            envelope = 1.0 if not s.syllables_hz else 0.65 + 0.35 * np.sin(2 * np.pi * s.syllables_hz * t)
            for hz, amplitude in s.tones:
                out += g * amplitude * envelope * np.sin(2 * np.pi * hz * t)
        self._last_gains = gains
        self._n += samples
        return (np.clip(out, -1.0, 1.0) * 32767).astype(np.int16)

    def direction(self) -> tuple[float, float, float] | None:
        return self._direction

    def fault(self) -> str | None:
        return self._fault

    def gain_of(self, name: str) -> float:
        """A source's gain at the microphone now (1/r and walls), for tests."""
        return float(self._gains[[s.name for s in self.sources].index(name)])


@dataclass
class BurstMicrophoneConfig:
    """The measuring signal: a burst of `hz` for `burst_s` every `every_s`."""

    hz: float = 1000.0
    burst_s: float = 0.05
    every_s: float = 1.0


class BurstMicrophone(Microphone):
    """A signal to measure mouth-to-ear with (microphone `test-bursts`): silence with a short
    tone burst every second; each burst's start is kept on the wall clock (when its chunk
    was handed to the stream), so a listener's onset gives the one-way latency."""

    Config = BurstMicrophoneConfig

    def __init__(self, hz: float = 1000.0, burst_s: float = 0.05, every_s: float = 1.0):
        self.hz, self.burst, self.every = hz, int(burst_s * SAMPLE_RATE), int(every_s * SAMPLE_RATE)
        self._n = 0
        self.bursts: list[float] = []  # wall-clock start of each burst

    @classmethod
    def from_config(cls, config: BurstMicrophoneConfig, **_) -> BurstMicrophone:
        return cls(config.hz, config.burst_s, config.every_s)

    def chunk(self, samples: int = CHUNK) -> np.ndarray:
        import time

        idx = self._n + np.arange(samples)
        phase = idx % self.every
        on = phase < self.burst
        now = time.time()
        self.bursts += [now + start / SAMPLE_RATE for start in np.nonzero(phase == 0)[0]]
        out = np.where(on, 0.5 * np.sin(2 * np.pi * self.hz * idx / SAMPLE_RATE), 0.0)
        self._n += samples
        return (out * 32767).astype(np.int16)
