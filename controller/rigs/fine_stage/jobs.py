"""The jobs the fine stage's controller daemon offers a host, and how it holds the stage.

step: the paper's x step (amplitude, virtual actuation point L_fx, decoupling) from where the
stage is held, with its metrics, plot and trace; move: x to a target, theta_y held at 0;
identify: the frequency-response identification (controller/rigs/fine_stage/identification.py)
at the configured points or one L_fx, open or closed loop; reset. Between jobs the last job's
PIDs hold its final reference; before the first, the step scenario's PIDs hold the measured x.
"""

from __future__ import annotations

import copy
from dataclasses import replace
from typing import Any

from controller.loop import Trace
from controller.results import common_results, write_trace_csv
from controller.rig import RESET, ContinuedLaw, Job, JobContext, JobOutcome, Parameter, identification_plan, run_identification_job
from controller.rigs.fine_stage.config import DECOUPLING_MODES, ControllerConfig, load_controller_config
from controller.rigs.fine_stage.identification import IDENTIFICATION, stabiliser
from controller.rigs.fine_stage.law import FineStageLaw, build_decoupler, build_fine_stage_law, refuse_unstable
from controller.rigs.fine_stage.results import build_results

L_FX_RANGE = (-0.2, 0.2)  # m: what the request carries; the decoupler's reach is checked per config
MAX_STEP_M = 1e-3  # CHOSEN: a fine stage's stroke is small; the sensor's DBC range is +-10 mm
MAX_DURATION_S = 25.0


def load_config(path: str, period_s: float | None) -> ControllerConfig:
    config = load_controller_config(path, period_s=period_s)
    refuse_unstable(config)
    return config


def hold(config: ControllerConfig, measured: dict[str, float]):
    """The step scenario's PIDs at the measured x, theta_y at 0 (cheap: no margin analysis)."""
    law = stabiliser(config, build_decoupler(config))
    target = {"x_m": measured.get("x_m", 0.0), "theta_y": 0.0}
    return law, lambda t: target


# ---- step and move -------------------------------------------------------------------------


def _job_config(config: ControllerConfig, p: dict[str, Any], step_m: float | None) -> ControllerConfig:
    decoupling = config.actuation.decoupling if p.get("decoupling", "config") == "config" else p["decoupling"]
    L_fx = p.get("L_fx", config.actuation.L_fx)
    scenario = replace(config.scenario, duration_s=p.get("duration") or config.scenario.duration_s)
    if step_m is not None:
        scenario = replace(scenario, step_m=step_m)
    return replace(config, actuation=replace(config.actuation, L_fx=L_fx, decoupling=decoupling), scenario=scenario)


def _check_reach(config: ControllerConfig, p: dict[str, Any]) -> str | None:
    try:
        build_decoupler(_job_config(config, p, None))
    except ValueError as exc:
        return str(exc)
    return None


def _prepare(config: ControllerConfig, p: dict[str, Any], step_m: float | None):
    """The job's config and law (cheap: gains in closed form; the margin analysis is in the report)."""
    cfg = _job_config(config, p, step_m)
    return cfg, stabiliser(cfg, build_decoupler(cfg))


def _prepare_step(config: ControllerConfig, p: dict[str, Any]):
    return _prepare(config, p, p["amplitude"] or config.scenario.step_m)


def _prepare_move(config: ControllerConfig, p: dict[str, Any]):
    return _prepare(config, p, None)


def _shifted(trace: Trace, x0: float) -> Trace:
    """The trace with x measured from x0, for metrics of a step that starts at x0."""
    if x0 == 0.0:
        return trace
    shifted = copy.copy(trace)
    for name in ("measured", "true", "references"):
        values = dict(getattr(trace, name))
        if "x_m" in values:
            values["x_m"] = [v - x0 for v in values["x_m"]]
        setattr(shifted, name, values)
    return shifted


def _bumpless(ctx: JobContext, law: FineStageLaw, period_s: float):
    """The job's law: the holding PIDs with the job's decoupler, going on from their state (the
    gains depend on the loops, not on L_fx); the fresh law if nothing has held the stage yet."""
    held = ctx.held_law()
    if held is None:
        return law
    holding, _reference, t_after = held
    inner = holding.law if isinstance(holding, ContinuedLaw) else holding
    t0 = t_after + period_s + (holding.t0 if isinstance(holding, ContinuedLaw) else 0.0)
    if not isinstance(inner, FineStageLaw):
        return law
    return ContinuedLaw(FineStageLaw(inner.pid_x, inner.pid_theta, law.decoupler), t0)


def _run_step(ctx: JobContext, cfg: ControllerConfig, law, x0: float, step_at_s: float):
    """The closed loop of a step from x0 by cfg.scenario.step_m; (run, what holds after it)."""
    target = x0 + cfg.scenario.step_m
    law = _bumpless(ctx, law, cfg.timing.period_s)

    def reference(t: float) -> dict[str, float]:
        return {"x_m": target if t >= step_at_s else x0, "theta_y": 0.0}

    run = ctx.closed_loop(law, reference, cfg.scenario.duration_s)
    last_t = run.trace.last_t(cfg.timing.period_s)
    return run, (law, lambda t: {"x_m": target, "theta_y": 0.0}, last_t)


def _step_results(ctx: JobContext, cfg: ControllerConfig, run, x0: float, step_at_s: float, title: str) -> dict:
    """Metrics (from x0), the design with its margins, the trace and the plot."""
    metrics_cfg = replace(cfg, scenario=replace(cfg.scenario, step_at_s=step_at_s))
    design = build_fine_stage_law(cfg)[1]
    results = build_results(metrics_cfg, ctx.pacing, replace(run, trace=_shifted(run.trace, x0)), ctx.bus, design)
    results["start_x_m"] = x0
    write_trace_csv(run.trace, ctx.out / "trace.csv")
    if run.trace.t:
        from controller.evaluation.plot import plot_step  # matplotlib only here

        plot_step(_shifted(run.trace, x0), results, ctx.out / "plot.png", title=title)  # metrics from the results
    return results


def _step(ctx: JobContext, p: dict[str, Any]) -> JobOutcome:
    cfg, law = ctx.prepared
    x0 = ctx.held_reference().get("x_m", 0.0)
    run, hold_after = _run_step(ctx, cfg, law, x0, cfg.scenario.step_at_s)

    def report() -> tuple[bool, str, dict]:
        a = cfg.actuation
        title = f"fine stage: {cfg.scenario.step_m * 1e6:g} um step, {a.decoupling}, L_fx = {a.L_fx:.3f} m"
        results = _step_results(ctx, cfg, run, x0, cfg.scenario.step_at_s, title)
        m = results["metrics"]["true"] or results["metrics"]["measured"]
        x, th = m["x"], m["theta_y"]
        verdict = (f"step {cfg.scenario.step_m * 1e6:g} um at L_fx = {a.L_fx:g} m ({a.decoupling}): "
                   f"x overshoot {x['overshoot_percent']:.2f} %, settling {_s(x['settling_time_s'])}; "
                   f"theta_y peak {th['peak_rad'] * 1e6:.1f} urad, settling {_s(th['settling_time_s'])}")
        return x["settling_time_s"] is not None, verdict, results

    return JobOutcome(False, "", {}, hold=hold_after, report=report)


def _move(ctx: JobContext, p: dict[str, Any]) -> JobOutcome:
    cfg, law = ctx.prepared
    x0 = ctx.held_reference().get("x_m", 0.0)
    already = abs(p["target"] - x0) < 1e-12  # already there: hold it for the duration, report the error
    cfg = replace(cfg, scenario=replace(cfg.scenario, step_m=p["target"] - x0))
    run, hold_after = _run_step(ctx, cfg, law, x0, 0.0)
    final = ctx.measured().get("x_m")

    def report() -> tuple[bool, str, dict]:
        if already:
            results = {"rig": "fine_stage", **common_results(cfg, ctx.pacing, run, ctx.bus), "start_x_m": x0}
            write_trace_csv(run.trace, ctx.out / "trace.csv")
            how = "already there"
        else:
            title = f"fine stage: move from x = {x0 * 1e6:.3f} um to {p['target'] * 1e6:.3f} um"
            results = _step_results(ctx, cfg, run, x0, 0.0, title)
            m = results["metrics"]["true"] or results["metrics"]["measured"]
            how = f"settling {_s(m['x']['settling_time_s'])}, theta_y peak {m['theta_y']['peak_rad'] * 1e6:.1f} urad"
        results["final_error_m"] = None if final is None else final - p["target"]
        if final is None:
            return False, "move: no final measurement", results
        return True, f"move to x = {p['target'] * 1e6:g} um: final error {(final - p['target']) * 1e9:.0f} nm (measured), {how}", results

    return JobOutcome(False, "", {}, hold=hold_after, report=report)


def _s(value: float | None) -> str:
    return "never" if value is None else f"{value:.3f} s"


# ---- identification ------------------------------------------------------------------------


def _identify(ctx: JobContext, p: dict[str, Any]) -> JobOutcome:
    config, plan, _ = identification_plan(ctx)
    if p["points"] == "this_L_fx":
        plan = replace(plan, L_fx=(p["L_fx"],))
    if p["loop"] != "config":
        plan = replace(plan, closed_loop=p["loop"] == "closed_loop")
    return run_identification_job(ctx, IDENTIFICATION, plan,
                                  round(len(plan.L_fx) * 2 * plan.experiment_s / config.timing.period_s))


def _check_identify(config: ControllerConfig, p: dict[str, Any]) -> str | None:
    return _check_reach(config, {"L_fx": p["L_fx"]}) if p["points"] == "this_L_fx" else None


_DURATION = Parameter("duration", "s", 0.0, MAX_DURATION_S)
JOBS = (
    Job("step", "x step from the held position, theta_y held at 0: metrics, plot, trace",
        (Parameter("amplitude", "m", -MAX_STEP_M, MAX_STEP_M), Parameter("L_fx", "m", *L_FX_RANGE),
         Parameter("decoupling", choices=("config", *DECOUPLING_MODES)), _DURATION),
        _step, check=_check_reach, prepare=_prepare_step),
    Job("move", "x to a target (theta_y held at 0), the step scenario's PIDs",
        (Parameter("target", "m", -MAX_STEP_M, MAX_STEP_M), _DURATION), _move, prepare=_prepare_move),
    Job("identify", "frequency-response identification through the bus, checked against the model",
        (Parameter("L_fx", "m", *L_FX_RANGE), Parameter("points", choices=("configured", "this_L_fx")),
         Parameter("loop", choices=("config", "open_loop", "closed_loop"))), _identify, check=_check_identify),
    RESET,
)
