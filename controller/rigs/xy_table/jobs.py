"""The jobs the XY table's controller daemon offers a host, and how it holds the table.

circle: paper 003's circle at a feedrate with friction compensation alpha (0 = off) and the
cross-coupling gains times a factor (0 = off), from where the table is held, with its contour
metrics, plot and trace; move: to a position with the servo alone; friction_id: stiction and
Coulomb levels per axis and direction (controller/rigs/xy_table/friction_id.py); identify: the
axes' frequency response (controller/rigs/xy_table/identification.py); reset. Between jobs the
last job's law holds its final reference; before the first, the servo holds the measured position.
"""

from __future__ import annotations

import copy
import math
from dataclasses import asdict, replace
from typing import Any

from controller.loop import Trace
from controller.results import write_trace_csv
from controller.rig import RESET, Job, JobContext, JobFailed, JobOutcome, Parameter, identification_plan, run_identification_job
from canwire.config import load_toml
from controller.laws.cross_coupling import CrossCouplingGains
from controller.rigs.xy_table.config import XYControllerConfig, load_xy_controller_config
from controller.rigs.xy_table.friction_id import FrictionExperiment, identify_all, model_levels
from controller.rigs.xy_table.identification import IDENTIFICATION
from controller.rigs.xy_table.law import ContouringLaw, refuse_unstable
from controller.rigs.xy_table.reference import ANGLE, RADIUS, circle_reference
from controller.rigs.xy_table.results import build_contour_results

POSITION_M = 0.03  # CHOSEN: +-30 mm for a move (the request's range is +-32 mm; the paper gives no stroke)
MAX_DURATION_S = 25.0
MOVE_DURATION_S = 1.0  # a move's observation time when the request gives 0 (10 time constants)


def load_config(path: str, period_s: float | None) -> XYControllerConfig:
    config = load_xy_controller_config(path, period_s=period_s)
    refuse_unstable(config)
    return config


def servo_only(config: XYControllerConfig) -> XYControllerConfig:
    return replace(config, friction_alpha=0.0, cross_coupling=None)


def hold(config: XYControllerConfig, measured: dict[str, float]):
    """The P servo alone at the measured position."""
    target = {"x_m": measured.get("x_m", 0.0), "y_m": measured.get("y_m", 0.0), ANGLE: 0.0, RADIUS: math.inf}
    return ContouringLaw(servo_only(config)), lambda t: target


def _shifted(trace: Trace, origin: dict[str, float]) -> Trace:
    """The trace with positions from `origin`, for metrics of a circle that starts there."""
    if not any(origin.values()):
        return trace
    shifted = copy.copy(trace)
    for name in ("measured", "true", "references"):
        values = dict(getattr(trace, name))
        for role, x0 in origin.items():
            if role in values:
                values[role] = [v - x0 for v in values[role]]
        setattr(shifted, name, values)
    return shifted


# ---- circle --------------------------------------------------------------------------------


def _prepare_circle(config: XYControllerConfig, p: dict[str, Any]) -> XYControllerConfig:
    """The config with the job's modules (cheap: the cross-coupling gains are read from the
    config file's TOML, not the whole config with its DBC)."""
    cc = load_toml(config.path).section("cross_coupling")
    gains = CrossCouplingGains(cc.get("W_P", float), cc.get("W_I", float), cc.get("W_D", float))
    scenario = config.scenario
    if p["feedrate"]:
        feedrate = p["feedrate"] / 60.0
        duration = scenario.revolutions * 2 * math.pi * scenario.radius_m / feedrate
        scenario = replace(scenario, feedrate_m_s=feedrate, duration_s=duration)
    return replace(config, scenario=scenario, friction_alpha=p["alpha"],
                   cross_coupling=gains.scaled(p["cross_coupling"]) if p["cross_coupling"] else None)


def _circle(ctx: JobContext, p: dict[str, Any]) -> JobOutcome:
    cfg: XYControllerConfig = ctx.prepared
    held = ctx.held_reference()
    origin = {"x_m": held.get("x_m", 0.0), "y_m": held.get("y_m", 0.0)}
    circle = circle_reference(cfg.scenario)

    def reference(t: float) -> dict[str, float]:
        r = circle(t)
        return {**r, "x_m": r["x_m"] + origin["x_m"], "y_m": r["y_m"] + origin["y_m"]}

    law = ContouringLaw(cfg)
    run = ctx.closed_loop(law, reference, cfg.scenario.duration_s)
    end = reference(cfg.scenario.duration_s)
    last_t = run.trace.last_t(cfg.timing.period_s)

    def report() -> tuple[bool, str, dict]:
        results = build_contour_results(cfg, ctx.pacing, replace(run, trace=_shifted(run.trace, origin)), ctx.bus, law)
        results["origin_m"] = origin
        write_trace_csv(run.trace, ctx.out / "trace.csv")
        if "metrics" in results:
            from controller.rigs.xy_table.plot import plot_contour_error  # matplotlib only here

            plot_contour_error(results, ctx.out / "plot.png")
        m = results.get("metrics", {})
        cc = f"cross-coupling x{p['cross_coupling']:g}" if p["cross_coupling"] else "no cross-coupling"
        verdict = (f"circle r = {cfg.scenario.radius_m * 1e3:g} mm at {cfg.scenario.feedrate_m_s * 60:g} m/min, "
                   f"alpha {p['alpha']:g}, {cc}: IAE {m.get('iae_m_s', math.nan) * 1e3:.3f} mm s, "
                   f"ITAE {m.get('itae_m_s2', math.nan) * 1e3:.3f} mm s^2, max contour error "
                   f"{m.get('max_m', math.nan) * 1e3:.3f} mm")
        return "metrics" in results, verdict, results

    return JobOutcome(False, "", {}, hold=(law, lambda t: end, last_t), report=report)


# ---- move ----------------------------------------------------------------------------------


def _move(ctx: JobContext, p: dict[str, Any]) -> JobOutcome:
    cfg = servo_only(ctx.config)
    target = {"x_m": p["x"], "y_m": p["y"], ANGLE: 0.0, RADIUS: math.inf}
    law = ContouringLaw(cfg)
    duration = p["duration"] or MOVE_DURATION_S
    run = ctx.closed_loop(law, lambda t: target, duration)
    write_trace_csv(run.trace, ctx.out / "trace.csv")
    final = ctx.measured()
    errors = {role: final.get(role, math.nan) - target[role] for role in ("x_m", "y_m")}
    from controller.results import common_results

    results = {"rig": "xy_table", **common_results(cfg, ctx.pacing, run, ctx.bus), "target_m": {"x": p["x"], "y": p["y"]},
               "final_error_m": errors}
    verdict = (f"move to ({p['x'] * 1e3:g}, {p['y'] * 1e3:g}) mm: final error x {errors['x_m'] * 1e6:.0f} um, "
               f"y {errors['y_m'] * 1e6:.0f} um (measured)")
    last_t = run.trace.last_t(cfg.timing.period_s)
    return JobOutcome(True, verdict, results, hold=(law, lambda t: target, last_t))


# ---- friction identification and frequency response ---------------------------------------


def _friction_id(ctx: JobContext, _p: dict[str, Any]) -> JobOutcome:
    experiment = FrictionExperiment()
    try:
        identified = identify_all(ctx.config, ctx.bus, ctx.pacing, ctx.should_stop, experiment)
    except RuntimeError as exc:
        raise JobFailed("job_failed", str(exc)) from None
    results = {"pacing": ctx.pacing.value, "identified": identified, "model": model_levels(ctx.config),
               "experiment": asdict(experiment)}  # the commands the velocities were measured at
    from controller.rigs.xy_table.plot import plot_friction_id  # matplotlib only here

    plot_friction_id(results, ctx.out / "plot.png")
    levels = "; ".join(f"{r['axis']} {'+' if r['direction'] > 0 else '-'}: stiction {r['stiction']:.2f}, "
                       f"Coulomb {r['coulomb']:.2f} PWM#" for r in identified)
    return JobOutcome(True, f"friction identified: {levels}", results, reenable=True)


def _identify(ctx: JobContext, _p: dict[str, Any]) -> JobOutcome:
    config, plan, _ = identification_plan(ctx)
    return run_identification_job(ctx, IDENTIFICATION, plan, round(2 * plan.experiment_s / config.timing.period_s))


_DURATION = Parameter("duration", "s", 0.0, MAX_DURATION_S)
JOBS = (
    Job("circle", "the circle with the chosen modules from the held position: contour metrics, plot, trace",
        (Parameter("feedrate", "m/min", 0.0, 4.0), Parameter("alpha", "", 0.0, 1.0), Parameter("cross_coupling", "", 0.0, 2.5)),
        _circle, prepare=_prepare_circle),
    Job("move", "to a position with the servo alone",
        (Parameter("x", "m", -POSITION_M, POSITION_M), Parameter("y", "m", -POSITION_M, POSITION_M), _DURATION), _move),
    Job("friction_id", "stiction and Coulomb friction per axis and direction, from encoder motion", (), _friction_id),
    Job("identify", "the axes' frequency response through the bus, checked against the model", (), _identify),
    RESET,
)
