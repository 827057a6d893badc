"""The readability probe: the lab's label board (sim.label_board) found in the left eye
where the robot stands at its start, and for each stroke width how much of its bars the
decoded picture keeps. The render must show the bars (their contrast); the decoded
picture must keep at least half of their modulation in place (the slope of decoded on
sent over the patch: blur flattens it) and look like them (the correlation: ringing,
blocks and noise do not follow the bars).
"""

from __future__ import annotations

import numpy as np

from sim import label_board
from sim.fisheye import project_direction
from teleop_hardware.camera import LensModel

#: The bars must stand out this much (Michelson, on the 5th and 95th percentiles) ...
MIN_CONTRAST = 0.25
#: ... and the decoded picture keep this share of their modulation.
KEPT_SHARE = 0.5
#: ... and look like them: what is not the bars (ringing, blocks, noise) at most a third.
MIN_CORRELATION = 0.8
INSET_X, INSET_Y = 0.03, 0.2  # the patch's edges left out (the board's white, not the bars')


def patch_boxes(lens: LensModel, eye=label_board.EYE_AT_START, rotation=np.eye(3)) -> list[tuple[float, tuple]]:
    """(stroke mm, (x0, y0, x1, y1) px in the left eye) for each patch on the board."""
    patches, _ = label_board.layout()
    out = []
    for p in patches:
        corners = [project_direction(lens, rotation.T @ (c - eye)) for c in label_board.patch_corners(p)]
        xs, ys = [c[0] for c in corners], [c[1] for c in corners]
        w, h = max(xs) - min(xs), max(ys) - min(ys)
        box = (min(xs) + INSET_X * w, min(ys) + INSET_Y * h, max(xs) - INSET_X * w, max(ys) - INSET_Y * h)
        out.append((p.stroke_mm, tuple(int(round(v)) for v in box)))
    return out


def contrast(region: np.ndarray) -> float:
    lo, hi = np.percentile(region.astype(float), [5, 95])
    return float((hi - lo) / (hi + lo)) if hi + lo > 0 else 0.0


def probe(sent: np.ndarray, decoded: np.ndarray, boxes) -> dict:
    """Each stroke's contrast as sent and as decoded; the smallest legible in each."""
    rows = []
    for stroke, (x0, y0, x1, y1) in boxes:
        if x1 - x0 < 2 or y1 - y0 < 2:
            continue
        a = sent[y0:y1, x0:x1].astype(float).ravel()
        b = decoded[y0:y1, x0:x1].astype(float).ravel()
        var = float(np.var(a))
        cov = float(np.mean((a - a.mean()) * (b - b.mean())))
        kept = cov / var if var > 0 else 0.0
        alike = cov / np.sqrt(var * np.var(b)) if var > 0 and np.var(b) > 0 else 0.0
        rows.append({"stroke_mm": stroke, "sent_contrast": contrast(a), "kept": kept, "correlation": float(alike)})
    rendered = [r["sent_contrast"] >= MIN_CONTRAST for r in rows]
    legible = [ok and r["kept"] >= KEPT_SHARE and r["correlation"] >= MIN_CORRELATION for ok, r in zip(rendered, rows)]
    return {
        "patches": rows,
        "smallest_rendered_mm": _smallest(rows, rendered),
        "smallest_legible_mm": _smallest(rows, legible),
    }


def _smallest(rows: list[dict], ok: list[bool]) -> float | None:
    """The smallest stroke from which every larger one passes too (a lucky alias of a
    small one below a failed larger one is not legibility)."""
    order = sorted(range(len(rows)), key=lambda i: -rows[i]["stroke_mm"])
    smallest = None
    for i in order:
        if not ok[i]:
            break
        smallest = rows[i]["stroke_mm"]
    return smallest


def summary(probes: list[dict]) -> dict:
    """Over a run's frames: the median smallest legible stroke, and the letter height it means."""
    legible = [p["smallest_legible_mm"] for p in probes if p["smallest_legible_mm"] is not None]
    rendered = [p["smallest_rendered_mm"] for p in probes if p["smallest_rendered_mm"] is not None]
    stroke = float(np.median(legible)) if legible else None
    return {
        "frames": len(probes),
        "smallest_legible_stroke_mm": stroke,
        "smallest_legible_letter_mm": None if stroke is None else stroke * label_board.LETTER_PER_STROKE,
        "smallest_rendered_stroke_mm": float(np.median(rendered)) if rendered else None,
        "distance_m": label_board.DISTANCE,
    }
