"""Summary statistics of timing samples, the same for both daemons' reports."""

from __future__ import annotations

import math
import statistics
from typing import Sequence


def distribution(values: Sequence[float]) -> dict | None:
    """p50/p99/max of a sample (seconds), or None if empty."""
    if not values:
        return None
    ordered = sorted(values)
    return {
        "p50": statistics.median(ordered),
        "p99": ordered[min(len(ordered) - 1, math.ceil(0.99 * len(ordered)) - 1)],
        "max": ordered[-1],
        "mean": statistics.fmean(ordered),
        "count": len(ordered),
    }
