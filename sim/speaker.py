"""The sim robot's speaker: the operator's voice, kept and measured instead of played.

A sim lab has nobody to hear it, so the voice goes to a WAV file (in the session's
record folder when there is one) and into a ring of the last seconds, from which its
level and strongest frequency are read (the HUD's "heard", the tests' tone).
"""

from __future__ import annotations

import threading
import wave
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from teleop_hardware.audio import SAMPLE_RATE, Speaker, dominant_frequency, level_db

KEEP_SECONDS = 10.0


@dataclass
class SimSpeakerConfig:
    """Where the sim speaker writes what it is given (nowhere by default)."""

    wav: str | None = None


class SimSpeaker(Speaker):
    """Keeps the last seconds of the voice (and writes it to a WAV file when asked)."""

    Config = SimSpeakerConfig

    def __init__(self, wav: Path | None = None):
        self._ring = np.zeros(int(KEEP_SECONDS * SAMPLE_RATE), np.int16)
        self._at = 0  # samples written so far
        self._lock = threading.Lock()
        self._wav = None
        self._fault: str | None = None
        if wav is not None:
            try:
                Path(wav).parent.mkdir(parents=True, exist_ok=True)
                self._wav = wave.open(str(wav), "wb")
                self._wav.setnchannels(1)
                self._wav.setsampwidth(2)
                self._wav.setframerate(SAMPLE_RATE)
            except OSError as e:
                self._fault = f"speaker file: {e}"

    @classmethod
    def from_config(cls, config: SimSpeakerConfig, **_) -> SimSpeaker:
        return cls(Path(config.wav) if config.wav else None)

    def play(self, samples: np.ndarray) -> None:
        samples = np.asarray(samples, np.int16).ravel()
        with self._lock:
            n = samples.size
            i = self._at % self._ring.size
            first = min(n, self._ring.size - i)
            self._ring[i : i + first] = samples[:first]
            self._ring[: n - first] = samples[first:]
            self._at += n
            if self._wav is not None:
                try:
                    self._wav.writeframes(samples.tobytes())
                except OSError as e:  # a full disk stops the file, not the voice
                    self._fault, self._wav = f"speaker file: {e}", None

    @property
    def samples_played(self) -> int:
        return self._at

    def last(self, seconds: float) -> np.ndarray:
        """The last `seconds` played (fewer when less has been)."""
        with self._lock:
            i = self._at % self._ring.size
            played = self._ring[: self._at] if self._at <= self._ring.size else np.roll(self._ring, -i)
            n = min(int(seconds * SAMPLE_RATE), played.size)
            return played[played.size - n :].copy()

    def level_db(self, seconds: float = 0.3) -> float:
        return level_db(self.last(seconds))

    def frequency(self, seconds: float = 1.0) -> float | None:
        return dominant_frequency(self.last(seconds))

    def fault(self) -> str | None:
        return self._fault

    def close(self) -> None:
        with self._lock:
            if self._wav is not None:
                self._wav.close()
                self._wav = None
