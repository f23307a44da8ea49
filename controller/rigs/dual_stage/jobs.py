"""The jobs the dual stage's controller daemon offers a host, and how it holds the platform.

step: to a pose (x, alpha) under the supervisor, then, once it reports done, a fine step on one
axis: overshoot and 2 % settling (paper Fig. 13 at home; Fig. 15 over poses), with gain
scheduling on or off; move: a point-to-point move under the supervisor (coarse, then fine, then
done: when each switch came, the error the coarse stage alone reached, when the error stayed
within 0.1 um); identify: the fine dynamics through the bus at home (identification.py); reset.
Between jobs the last job's law holds its final reference; before the first, a supervised law
holds the measured pose.

The fine controller is synthesised once per config and loop period, when the daemon loads its
config (half a second of Riccati equations must not pause SYNC).
"""

from __future__ import annotations

import math
from typing import Any

from controller.results import common_results, write_trace_csv
from controller.rig import RESET, ContinuedLaw, Job, JobContext, JobOutcome, Parameter, identification_plan, run_identification_job
from controller.rigs.dual_stage.config import AXES, DualStageControllerConfig, load_dual_stage_controller_config
from controller.rigs.dual_stage.design import fine_controller, refuse_unstable
from controller.rigs.dual_stage.identification import IDENTIFICATION
from controller.rigs.dual_stage.law import DualStageLaw, Phase
from controller.rigs.dual_stage.metrics import circle_metrics, move_metrics, step_metrics_of

MAX_DURATION_S = 25.4  # what the step request's duration carries
SCHEDULING = ("on", "off")


def load_config(path: str, period_s: float | None) -> DualStageControllerConfig:
    config = load_dual_stage_controller_config(path, period_s=period_s)
    refuse_unstable(config)  # synthesised now, before any SYNC, kept for the jobs, and checked
    return config


def hold(config: DualStageControllerConfig, measured: dict[str, float]):
    """The supervisor at the measured pose: fine control holds it."""
    pose = {a: measured.get(a, 0.0) for a in AXES}
    return DualStageLaw(config, fine_controller(config), scheduling=True), lambda t: pose


def _constant(pose: dict[str, float]):
    return lambda _t: pose


# ---- step ----------------------------------------------------------------------------------


def _step(ctx: JobContext, p: dict[str, Any]) -> JobOutcome:
    config: DualStageControllerConfig = ctx.config
    axis = AXES.index(p["axis"])
    amplitude = p["amplitude"] or float(config.scenario.step_amplitude[axis])
    scheduling = p["scheduling"] == "on"
    law = DualStageLaw(config, fine_controller(config), scheduling=scheduling)
    pose = {"x": p["pose_x"], "y": 0.0, "alpha": p["pose_alpha"]}
    stepped = dict(pose)
    stepped[AXES[axis]] += amplitude
    scenario = config.scenario
    step_at: list[float] = []  # the instant the supervisor's done plus the scenario's wait
    start = ctx.held_reference()

    def reference(t: float) -> dict[str, float]:
        done = law.log.first(Phase.DONE)
        if done is None:
            return pose
        if not step_at:
            step_at.append(done + scenario.step_at_s)
        return stepped if t >= step_at[0] - 1e-12 else pose

    duration = p["duration"] or scenario.duration_s
    run = ctx.closed_loop(law, reference, duration)
    last_t = run.trace.last_t(config.timing.period_s)

    def report() -> tuple[bool, str, dict]:
        results = {"rig": "dual_stage", **common_results(config, ctx.pacing, run, ctx.bus), "design": law.design(),
                   "start": start, "axis": AXES[axis], "amplitude": amplitude, "pose": pose, "switches": _switches(law)}
        write_trace_csv(run.trace, ctx.out / "trace.csv")
        if not step_at or step_at[0] + scenario.step_window_s > last_t:
            return False, (f"step: the supervisor reached done at {_s(law.log.first(Phase.DONE))}; no room for the "
                           f"step and its {scenario.step_window_s:g} s window in {duration:g} s"), results
        results["metrics"] = step_metrics_of(run.trace, AXES[axis], pose, amplitude, step_at[0], scenario.step_window_s)
        m = results["metrics"]
        unit, scale = ("um", 1e6) if axis < 2 else ("deg", math.degrees(1.0))
        verdict = (f"{AXES[axis]} step {amplitude * scale:g} {unit} at x = {pose['x'] * 1e3:g} mm, alpha = "
                   f"{math.degrees(pose['alpha']):g} deg, scheduling {p['scheduling']}: overshoot "
                   f"{m['overshoot_percent']:.2f} %, 2 % settling {_s(m['settling_time_s'])}")
        return m["settling_time_s"] is not None, verdict, results

    return JobOutcome(False, "", {}, hold=(law, _constant(stepped), last_t), report=report)


# ---- move ----------------------------------------------------------------------------------


def _move(ctx: JobContext, p: dict[str, Any]) -> JobOutcome:
    config: DualStageControllerConfig = ctx.config
    start = ctx.held_reference()
    target = {"x": p["x"], "y": p["y"], "alpha": p["alpha"]}
    law = _continued(ctx, config)
    duration = p["duration"] or config.scenario.duration_s
    run = ctx.closed_loop(law, _constant(target), duration)  # point to point: each drive at its own speed
    last_t = run.trace.last_t(config.timing.period_s)
    inner = _inner(law)

    def report() -> tuple[bool, str, dict]:
        results = {"rig": "dual_stage", **common_results(config, ctx.pacing, run, ctx.bus), "design": inner.design(),
                   "start": start, "target": target, "switches": _switches(inner, law)}
        write_trace_csv(run.trace, ctx.out / "trace.csv")
        results["metrics"] = m = move_metrics(run.trace, target, config.bands, _switches(inner, law))
        done = m["done_at_s"]
        verdict = (f"move to x = {target['x'] * 1e3:g} mm, y = {target['y'] * 1e3:g} mm, alpha = "
                   f"{math.degrees(target['alpha']):g} deg: fine from {_s(m['fine_at_s'])} (coarse alone within "
                   f"{_um(m['coarse_error_at_switch'])}), done at {_s(done)}, within 0.1 um from {_s(m['within_fine_band_from_s'])}")
        return done is not None, verdict, results

    return JobOutcome(False, "", {}, hold=(law, _constant(target), last_t), report=report)


def _continued(ctx: JobContext, config: DualStageControllerConfig):
    """The holding law going on (its fine state holds the pose: no jump of the piezos), with
    the supervisor reconsidering at the next cycle; a fresh law if none held the rig."""
    held = ctx.held_law()
    if held is None or not isinstance(_inner(held[0]), DualStageLaw):
        return DualStageLaw(config, fine_controller(config), scheduling=True)
    holding, _reference, t_after = held
    t0 = t_after + config.timing.period_s + (holding.t0 if isinstance(holding, ContinuedLaw) else 0.0)
    inner = _inner(holding)
    inner.look_now(t0)
    return ContinuedLaw(inner, t0)


def _inner(law):
    return law.law if isinstance(law, ContinuedLaw) else law


def _switches(law: DualStageLaw, continued=None) -> list[tuple[float, str]]:
    """The supervisor's transitions in the job's own time."""
    t0 = continued.t0 if isinstance(continued, ContinuedLaw) else 0.0
    return [(round(t - t0, 9), phase.value) for t, phase in law.log.switches if t >= t0 - 1e-12]


def _s(value: float | None) -> str:
    return "never" if value is None else f"{value:.3f} s"


def _um(value: float | None) -> str:
    return "n/a" if value is None else f"{value * 1e6:.2f} um"


# ---- circle ----------------------------------------------------------------------------------

def _circle(ctx: JobContext, p: dict[str, Any]) -> JobOutcome:
    """Section 4.3.2: point to point to the circle's start (R, 0) at the tilt alpha under the
    supervisor, then, once it reports done, one lap of the circle about home at the feed, the
    reference moving on (the fine loop follows it while the error stays in the coarse band).
    The run lasts the scenario's duration (the budget to reach the start) plus the lap."""
    config: DualStageControllerConfig = ctx.config
    scenario = config.scenario
    radius = p["radius"] or scenario.circle_radius
    feed = p["feed"] * 1e-3 / 60.0 if p["feed"] else scenario.circle_feed
    first = {"x": radius, "y": 0.0, "alpha": p["alpha"]}
    lap_s = 2 * math.pi * radius / feed
    law = _continued(ctx, config)
    inner = _inner(law)
    switches_before = len(inner.log.switches)  # a done logged before this job does not count
    lap_from: list[float] = []

    def reference(t: float) -> dict[str, float]:
        if not lap_from:
            if Phase.DONE not in (phase for _, phase in inner.log.switches[switches_before:]):
                return first  # point to point to the start
            lap_from.append(t)
        angle = feed / radius * (t - lap_from[0])
        return {"x": radius * math.cos(angle), "y": radius * math.sin(angle), "alpha": p["alpha"]}

    run = ctx.closed_loop(law, reference, (p["duration"] or scenario.duration_s) + lap_s)
    last_t = run.trace.last_t(config.timing.period_s)

    def report() -> tuple[bool, str, dict]:
        results = {"rig": "dual_stage", **common_results(config, ctx.pacing, run, ctx.bus), "design": inner.design(),
                   "radius_m": radius, "feed_m_s": feed, "alpha_rad": p["alpha"], "switches": _switches(inner, law)}
        write_trace_csv(run.trace, ctx.out / "trace.csv")
        if not lap_from:
            return False, "circle: the supervisor never reached done at the start point", results
        results["lap_from_s"] = lap_from[0]
        results["metrics"] = m = circle_metrics(run.trace, radius, p["alpha"], lap_from[0], scenario.edge_radius)
        whole = m["lap_s"] >= 0.99 * lap_s
        verdict = (f"circle R = {radius * 1e3:g} mm at {feed * 6e4:g} mm/min, alpha = {math.degrees(p['alpha']):g} deg: "
                   f"contour error max {m['contour_error_m']['max_abs'] * 1e6:.3f} um (rms "
                   f"{m['contour_error_m']['rms'] * 1e6:.3f}), tilt at the edge max {m['tilt_error_at_edge_m']['max_abs'] * 1e6:.3f} um"
                   + ("" if whole else f"; only {m['lap_s']:.1f} of the lap's {lap_s:.1f} s"))
        return whole, verdict, results

    end = {"x": radius * math.cos(feed / radius * lap_s), "y": radius * math.sin(feed / radius * lap_s), "alpha": p["alpha"]}
    return JobOutcome(False, "", {}, hold=(law, _constant(end), last_t), report=report)


# ---- identification ------------------------------------------------------------------------


def _identify(ctx: JobContext, _p: dict[str, Any]) -> JobOutcome:
    config, plan, _ = identification_plan(ctx)
    return run_identification_job(ctx, IDENTIFICATION, plan, round(3 * plan.experiment_s / config.timing.period_s))


_DURATION = Parameter("duration", "s", 0.0, MAX_DURATION_S)
JOBS = (
    Job("step", "to a pose under the supervisor, then a fine step on one axis: overshoot, settling, trace",
        (Parameter("axis", choices=AXES), Parameter("amplitude", "m|rad", -2e-5, 2e-5),
         Parameter("scheduling", choices=SCHEDULING), Parameter("pose_x", "m", -2.5e-3, 2.5e-3),
         Parameter("pose_alpha", "rad", -0.9, 0.9), _DURATION), _step),
    Job("move", "a point-to-point move: coarse, then fine, then done; when each came, the errors",
        (Parameter("x", "m", -2.5e-3, 2.5e-3), Parameter("y", "m", -2.5e-3, 2.5e-3), Parameter("alpha", "rad", -0.9, 0.9),
         Parameter("duration", "s", 0.0, 31.5)), _move),
    Job("circle", "section 4.3.2's circle about home at a tilt: to its start under the supervisor, one lap; contour error",
        (Parameter("alpha", "rad", -0.9, 0.9), Parameter("radius", "m", 0.0, 2e-3),
         Parameter("feed", "mm/min", 0.0, 25.5), Parameter("duration", "s", 0.0, 25.4)), _circle),
    Job("identify", "the fine dynamics at home through the bus, stepped sines per piezo, checked against eq (10)",
        (), _identify),
    RESET,
)
