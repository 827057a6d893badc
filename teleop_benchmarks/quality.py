"""How close a decoded picture is to the frame that was sent: PSNR and SSIM on the luma,
inside the eyes' image circles (the black outside them costs nothing to send and would
flatter every figure).

SSIM is Wang et al.'s (2004): an 11 x 11 Gaussian window of sigma 1.5, K1 = 0.01,
K2 = 0.03, on 8-bit values; the map's mean over the windows wholly inside the mask."""

from __future__ import annotations

import math

import cv2
import numpy as np

PEAK = 255.0
C1, C2 = (0.01 * PEAK) ** 2, (0.03 * PEAK) ** 2


def eye_circles(width: int, height: int) -> np.ndarray:
    """True inside each eye's image circle of a side-by-side frame (left | right)."""
    eye = width // 2
    yy, xx = np.mgrid[0:height, 0:width]
    cx = np.where(xx < eye, eye / 2.0, eye + eye / 2.0)
    r = min(eye, height) / 2.0
    return (xx + 0.5 - cx) ** 2 + (yy + 0.5 - height / 2.0) ** 2 <= r * r


def psnr(sent: np.ndarray, decoded: np.ndarray, mask: np.ndarray | None = None) -> float:
    """Peak signal-to-noise ratio in dB (inf for identical pictures)."""
    a, b = _pair(sent, decoded)
    diff = (a - b) ** 2
    mse = float(diff[mask].mean() if mask is not None else diff.mean())
    return math.inf if mse == 0 else 10.0 * math.log10(PEAK * PEAK / mse)


def ssim(sent: np.ndarray, decoded: np.ndarray, mask: np.ndarray | None = None) -> float:
    """Structural similarity, 1 for identical pictures."""
    a, b = _pair(sent, decoded)
    blur = lambda x: cv2.GaussianBlur(x, (11, 11), 1.5, borderType=cv2.BORDER_REFLECT)  # noqa: E731
    mu_a, mu_b = blur(a), blur(b)
    var_a = blur(a * a) - mu_a * mu_a
    var_b = blur(b * b) - mu_b * mu_b
    cov = blur(a * b) - mu_a * mu_b
    smap = ((2 * mu_a * mu_b + C1) * (2 * cov + C2)) / ((mu_a**2 + mu_b**2 + C1) * (var_a + var_b + C2))
    if mask is None:
        return float(smap.mean())
    inside = cv2.erode(mask.astype(np.uint8), np.ones((11, 11), np.uint8)).astype(bool)  # whole windows only
    return float(smap[inside].mean())


def _pair(sent: np.ndarray, decoded: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    if sent.shape != decoded.shape:
        raise ValueError(f"the pictures differ in size: {sent.shape} and {decoded.shape}")
    return sent.astype(np.float64), decoded.astype(np.float64)
