"""The fine stage's step results: x's overshoot and settling, theta_y's peak and settling, the design."""

from __future__ import annotations

from controller.bus_io import ControllerBus
from controller.evaluation.metrics import regulation_metrics, step_metrics
from controller.loop import Pacing, RunResult, Trace
from controller.results import common_results
from controller.rigs.fine_stage.config import ControllerConfig

def build_results(
    config: ControllerConfig, pacing: Pacing, run: RunResult, bus: ControllerBus, design: dict
) -> dict:
    return {
        "rig": "fine_stage",
        **common_results(config, pacing, run, bus),
        "decoupling": config.actuation.decoupling,
        "L_fx": config.actuation.L_fx,
        "metrics": {
            "measured": _step_response(config, run.trace, run.trace.measured),
            "true": _step_response(config, run.trace, run.trace.true) if run.trace.true else None,
        },
        "design": design,
    }


def _step_response(config: ControllerConfig, trace: Trace, values: dict[str, list[float]]) -> dict:
    scenario = config.scenario
    if not trace.t or "x_m" not in values:
        return {"x": None, "theta_y": None}
    x = step_metrics(trace.t, values["x_m"], scenario.step_m, scenario.step_at_s, scenario.x_settle_band)
    theta = regulation_metrics(trace.t, values["theta_y"], scenario.step_at_s, scenario.theta_settle_band_rad)
    return {
        "x": {**x, "settle_band_m": scenario.x_settle_band * scenario.step_m},
        "theta_y": {
            "peak_rad": theta["peak"],
            "peak_time_s": theta["peak_time_s"],
            "settling_time_s": theta["settling_time_s"],
            "settle_band_rad": scenario.theta_settle_band_rad,
        },
    }


