"""Velocity from encoder positions, as a real controller must estimate it."""

from __future__ import annotations

from collections import deque


class BackwardDifference:
    """(y_k - y_{k-N}) / (N T): N = 1 is the plain difference; a wider window trades delay
    (N T / 2) for resolution (one count / (N T))."""

    def __init__(self, window: int, period_s: float) -> None:
        if window < 1:
            raise ValueError(f"velocity window must be >= 1 sample, got {window}")
        self.window = window
        self.period_s = period_s
        self.reset()

    def reset(self) -> None:
        self._positions: deque[float] = deque(maxlen=self.window + 1)

    def update(self, position: float) -> float:
        self._positions.append(position)
        span = len(self._positions) - 1
        if span == 0:
            return 0.0
        return (self._positions[-1] - self._positions[0]) / (span * self.period_s)
