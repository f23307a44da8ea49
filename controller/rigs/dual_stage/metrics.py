"""The dual stage's metrics from a run's trace (the scales' readings: 1 nm and 10 nrad, far
below every figure here; the bus has no room for truth frames)."""

from __future__ import annotations

import numpy as np

from controller.evaluation.metrics import settling_time, step_metrics
from controller.loop import Trace
from controller.rigs.dual_stage.config import AXES, Bands

SETTLING_BAND = 0.02  # the paper's settling time, 2 % of the step


def _columns(trace: Trace) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    return np.asarray(trace.t), {a: np.asarray(trace.measured[a], dtype=float) for a in AXES}


def step_metrics_of(trace: Trace, axis: str, pose: dict[str, float], amplitude: float, step_at: float,
                    window_s: float) -> dict:
    """Overshoot and 2 % settling of the stepped axis (from the pose, in the step's direction)
    within the window after the step, and the other axes' peak excursion meanwhile."""
    t, measured = _columns(trace)
    inside = (t >= step_at - 1e-12) & (t <= step_at + window_s + 1e-12)
    sign = 1.0 if amplitude >= 0 else -1.0
    response = sign * (measured[axis][inside] - pose[axis])
    metrics = step_metrics(t[inside], response, abs(amplitude), step_at, SETTLING_BAND)
    metrics["cross_coupling_peak"] = {a: float(np.nanmax(np.abs(measured[a][inside] - pose[a])))
                                      for a in AXES if a != axis}
    metrics["window_s"] = window_s
    return metrics


def move_metrics(trace: Trace, target: dict[str, float], bands: Bands, switches: list[tuple[float, str]]) -> dict:
    """When the supervisor switched, what the coarse stage alone had reached then, and from when
    the error stayed within the fine band to the run's end."""
    t, measured = _columns(trace)
    error = np.array([measured[a] - target[a] for a in AXES])
    done_at = next((s for s, phase in switches if phase == "done"), None)
    fines = [s for s, phase in switches if phase == "fine" and (done_at is None or s <= done_at)]
    fine_at = fines[-1] if fines else None  # the switch that led to done
    at_switch = None
    if fine_at is not None:
        k = int(np.searchsorted(t, fine_at - 1e-12))
        at_switch = float(np.max(np.abs(error[:2, k])))
    within = [settling_time(t, error[i], 0.0, bands.fine[i], 0.0) for i in range(3)]
    return {
        "fine_at_s": fine_at,
        "done_at_s": done_at,
        "coarse_error_at_switch": at_switch,  # m, the larger of x and y
        "within_fine_band_from_s": None if None in within else max(within),
        "final_error": {a: float(error[i, -1]) for i, a in enumerate(AXES)},
    }


def circle_metrics(trace: Trace, radius: float, alpha: float, start_s: float, edge_radius: float) -> dict:
    """Over the lap (from `start_s`): the contour error |p_xy| - R of the measured x, y, and the
    tilt error read at the platform's edge (edge_radius x (alpha - its reference))."""
    t, measured = _columns(trace)
    lap = t >= start_s - 1e-12
    contour = np.hypot(measured["x"][lap], measured["y"][lap]) - radius
    tilt = edge_radius * (measured["alpha"][lap] - alpha)
    return {
        "contour_error_m": {"max_abs": float(np.nanmax(np.abs(contour))), "rms": float(np.sqrt(np.nanmean(contour**2)))},
        "tilt_error_at_edge_m": {"max_abs": float(np.nanmax(np.abs(tilt))), "rms": float(np.sqrt(np.nanmean(tilt**2)))},
        "lap_s": float(t[-1] - start_s),
        "edge_radius_m": edge_radius,
    }
