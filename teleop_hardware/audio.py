"""What the server needs of the robot's microphone and speaker.

Audio runs beside video and control, never in their way: a microphone is asked for
the next chunk of sound at the stream's own pace and answers at once (silence when it
has none); a speaker takes the operator's voice and returns at once. Either may be
missing or fail: that is reported (`fault()`), never fatal.
"""

from __future__ import annotations

import abc

import numpy as np

SAMPLE_RATE = 48_000  # Hz: Opus's own rate, so nothing is resampled on the way
CHUNK = 960  # samples: 20 ms, one Opus frame


class Microphone(abc.ABC):
    """The robot's microphone: mono 16-bit chunks of what reaches it, and where the
    loudest sound comes from (for the headset to place it)."""

    sample_rate = SAMPLE_RATE

    def start(self) -> None:  # noqa: B027 - optional
        pass

    def stop(self) -> None:  # noqa: B027 - optional
        pass

    @abc.abstractmethod
    def chunk(self, samples: int = CHUNK) -> np.ndarray:
        """The next `samples` of sound as int16, returned at once."""

    def direction(self) -> tuple[float, float, float] | None:
        """Unit vector toward the loudest source in the cameras' frame (x forward, y
        left, z up), or None when it is not known."""
        return None

    def fault(self) -> str | None:
        """What is wrong with the microphone, or None."""
        return None


class Speaker(abc.ABC):
    """The robot's speaker: plays the operator's voice."""

    sample_rate = SAMPLE_RATE

    @abc.abstractmethod
    def play(self, samples: np.ndarray) -> None:
        """Queue mono int16 samples for playing; returns at once."""

    def fault(self) -> str | None:
        return None

    def close(self) -> None:  # noqa: B027 - optional
        pass


def level_db(samples: np.ndarray) -> float:
    """RMS level in dB full scale of int16 samples (-120 for silence)."""
    if samples.size == 0:
        return -120.0
    rms = float(np.sqrt(np.mean((samples.astype(np.float64) / 32768.0) ** 2)))
    return max(-120.0, 20.0 * np.log10(rms)) if rms > 0 else -120.0


def dominant_frequency(samples: np.ndarray, sample_rate: int = SAMPLE_RATE) -> float | None:
    """The strongest frequency in `samples` (Hz), refined between FFT bins; None for silence."""
    if samples.size < 256 or not np.any(samples):
        return None
    x = samples.astype(np.float64) * np.hanning(samples.size)
    spectrum = np.abs(np.fft.rfft(x))
    spectrum[0] = 0.0
    k = int(np.argmax(spectrum))
    if 0 < k < spectrum.size - 1:  # parabolic interpolation on the log magnitude
        a, b, c = np.log(spectrum[k - 1 : k + 2] + 1e-12)
        k = k + 0.5 * (a - c) / (a - 2 * b + c)
    return float(k * sample_rate / samples.size)
