"""Excitations on a frequency grid: a periodic multisine, or a stepped sine.

The multisine (the default): one period holds every line of the grid. With an integer number
of periods in the analysis window every line falls exactly on a DFT bin, so there is no
leakage and no window to choose, and all lines are measured at once. Schroeder's phases keep
the crest factor low, so the peak command stays within the drive limits for a given amplitude
per line.

The stepped sine: one line at a time, each for its own settling and analysed segments of the
same length as the multisine's period (so each line is on a bin of its segments too). It takes
as many times longer as there are lines, but all of the command's range goes to one line (the
peak is the amplitude) and a nonlinear plant answers each frequency separately, which is what a
describing function, or a paper's sine-by-sine measurement, is.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


def log_frequency_grid(f_min_hz: float, f_max_hz: float, lines_per_decade: int, resolution_hz: float) -> np.ndarray:
    """f_min 10^(k / lines_per_decade) up to f_max (so whole decades of f_min are on it), and f_max,
    rounded to multiples of the resolution (1 / multisine period), unique."""
    if not 0 < f_min_hz < f_max_hz:
        raise ValueError(f"frequency grid needs 0 < f_min < f_max, got {f_min_hz}, {f_max_hz}")
    steps = math.floor(math.log10(f_max_hz / f_min_hz) * lines_per_decade + 1e-9)
    raw = np.append(f_min_hz * 10.0 ** (np.arange(steps + 1) / lines_per_decade), f_max_hz)
    bins = np.unique(np.maximum(np.round(raw / resolution_hz), 1.0))
    return bins * resolution_hz


def schroeder_phases(n_lines: int) -> np.ndarray:
    """Schroeder's phases for equal-amplitude lines: phi_k = -pi k (k - 1) / n."""
    k = np.arange(1, n_lines + 1)
    return -math.pi * k * (k - 1) / n_lines


@dataclass(frozen=True)
class Multisine:
    """u(t) = sum_k amplitude sin(2 pi f_k t + phi_k), periodic with period_s."""

    freqs_hz: np.ndarray
    amplitude: float  # per line, in the input's SI unit
    period_s: float

    @property
    def phases(self) -> np.ndarray:
        return schroeder_phases(self.freqs_hz.size)

    def __call__(self, t: float) -> float:
        return float(self.amplitude * np.sum(np.sin(2.0 * math.pi * self.freqs_hz * t + self.phases)))

    def peak(self, sample_period_s: float) -> float:
        """The largest |u| over one period at the loop's sampling instants."""
        t = np.arange(round(self.period_s / sample_period_s)) * sample_period_s
        u = self.amplitude * np.sin(2.0 * math.pi * np.outer(t, self.freqs_hz) + self.phases).sum(axis=1)
        return float(np.max(np.abs(u)))


@dataclass(frozen=True)
class SteppedSine:
    """u(t) = amplitude sin(2 pi f_k (t - t_k)) during line k's dwell [t_k, t_k + dwell_s)."""

    freqs_hz: np.ndarray
    amplitude: float
    dwell_s: float  # per line: its settling and analysed segments

    def line_at(self, t: float) -> int:
        return min(int(t // self.dwell_s), self.freqs_hz.size - 1)

    def __call__(self, t: float) -> float:
        k = self.line_at(t)
        return float(self.amplitude * math.sin(2.0 * math.pi * self.freqs_hz[k] * (t - k * self.dwell_s)))

    def peak(self, sample_period_s: float) -> float:
        """The largest |u| at the loop's sampling instants."""
        t = np.arange(round(self.freqs_hz.size * self.dwell_s / sample_period_s)) * sample_period_s
        k = np.minimum(t // self.dwell_s, self.freqs_hz.size - 1).astype(int)
        return float(np.max(np.abs(self.amplitude * np.sin(2.0 * math.pi * self.freqs_hz[k] * (t - k * self.dwell_s)))))
