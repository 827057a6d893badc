"""Percentile summaries: the figures every benchmark and status page prints."""

from __future__ import annotations

import numpy as np


def percentiles(values, ps=(50, 95, 99)) -> dict[str, float]:
    """{"p50": .., "p95": .., "p99": ..} of `values`; NaN for each when there are none."""
    arr = np.asarray(values, dtype=float)
    if arr.size == 0:
        return {f"p{p}": float("nan") for p in ps}
    return {f"p{p}": float(np.percentile(arr, p)) for p in ps}
