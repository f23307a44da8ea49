"""Contour-error metrics of paper 003 from the true positions (the emulator's evaluation frames):
eq. (12)'s actual error |sqrt((Px-xc)^2 + (Py-yc)^2) - r|, its IAE, ITAE and maximum."""

from __future__ import annotations

import numpy as np

from controller.rigs.xy_table.config import ContourScenario
from controller.rigs.xy_table.reference import circle_centre


def contour_error(x: np.ndarray, y: np.ndarray, scenario: ContourScenario) -> np.ndarray:
    xc, yc = circle_centre(scenario)
    return np.abs(np.hypot(np.asarray(x) - xc, np.asarray(y) - yc) - scenario.radius_m)


def contour_metrics(t: np.ndarray, x: np.ndarray, y: np.ndarray, scenario: ContourScenario, period_s: float) -> dict:
    """Over the samples with a true position (NaN where a frame did not arrive)."""
    error = contour_error(x, y, scenario)
    valid = np.isfinite(error)
    if not valid.any():
        raise ValueError("no true position in the trace: the evaluation frames are missing")
    t, error = np.asarray(t)[valid], error[valid]
    return {
        "iae_m_s": float(np.sum(error) * period_s),
        "itae_m_s2": float(np.sum(t * error) * period_s),
        "max_m": float(np.max(error)),
        "samples": int(valid.sum()),
    }
