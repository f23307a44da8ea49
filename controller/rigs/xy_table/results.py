"""The XY table's contour results: the actual contour error's IAE, ITAE and maximum from the
emulator's true positions, the contour error against the angle, the law's design."""

from __future__ import annotations

import numpy as np

from controller.bus_io import ControllerBus
from controller.loop import Pacing, RunResult
from controller.results import common_results
from controller.rigs.xy_table.config import XYControllerConfig
from controller.rigs.xy_table.law import ContouringLaw
from controller.rigs.xy_table.metrics import contour_error, contour_metrics


def build_contour_results(
    config: XYControllerConfig, pacing: Pacing, run: RunResult, bus: ControllerBus, law: ContouringLaw
) -> dict:
    trace, scenario = run.trace, config.scenario
    t = np.asarray(trace.t)
    results = {
        "rig": "xy_table",
        **common_results(config, pacing, run, bus),
        "scenario": vars(scenario),
        "design": law.design(),
    }
    if trace.true and t.size:
        x, y = np.asarray(trace.true["x_m"], dtype=float), np.asarray(trace.true["y_m"], dtype=float)
        results["metrics"] = contour_metrics(t, x, y, scenario, config.timing.period_s)
        # The contour error against the reference's angle, for plots of the quadrant glitches.
        angle = np.degrees(np.minimum(t, scenario.duration_s) * scenario.feedrate_m_s / scenario.radius_m)
        results["contour_error_m"] = contour_error(x, y, scenario).tolist()
        results["angle_deg"] = angle.tolist()
    return results
