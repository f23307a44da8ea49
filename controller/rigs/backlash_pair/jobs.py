"""The jobs the backlash pair's controller daemon offers a host, and how it holds the rig.

teleoperate: bilateral teleoperation for a duration while the operator moves the master (the
emulator's hand model), the metrics over the last steady operator cycle, the plot and the
trace; identify: the slave motors' frequency response with the gear locked
(identification.py); reset. The bilateral law is also what holds the rig between jobs (the operator never
lets go): before the first job a fresh one, after a job that job's law, going on.
"""

from __future__ import annotations

from typing import Any

from controller.results import common_results, write_trace_csv
from controller.rig import RESET, Job, JobContext, JobOutcome, Parameter, identification_plan, run_identification_job
from controller.rigs.backlash_pair.analysis import refuse_unstable
from controller.rigs.backlash_pair.config import BacklashControllerConfig, load_backlash_controller_config
from controller.rigs.backlash_pair.identification import IDENTIFICATION
from controller.rigs.backlash_pair.law import BilateralLaw
from controller.rigs.backlash_pair.metrics import teleoperation_metrics

MAX_DURATION_S = 25.0  # the request's duration signal carries 0-25.5 s


def load_config(path: str, period_s: float | None) -> BacklashControllerConfig:
    config = load_backlash_controller_config(path, period_s=period_s)
    refuse_unstable(config)
    return config


def _no_reference(_t: float) -> dict[str, float]:
    return {}  # the operator, on the emulator's side, is the reference


def hold(config: BacklashControllerConfig, _measured: dict[str, float]):
    """Bilateral control: the slave follows wherever the operator holds the master."""
    return BilateralLaw(config), _no_reference


def _teleoperate(ctx: JobContext, p: dict[str, Any]) -> JobOutcome:
    config: BacklashControllerConfig = ctx.config
    duration = p["duration"] or config.scenario.duration_s
    law = BilateralLaw(config)
    run = ctx.closed_loop(law, _no_reference, duration)
    last_t = run.trace.last_t(config.timing.period_s)

    def report() -> tuple[bool, str, dict]:
        results = {"rig": "backlash_pair", "configuration": config.configuration,
                   **common_results(config, ctx.pacing, run, ctx.bus), "design": law.design(), "duration_s": duration}
        write_trace_csv(run.trace, ctx.out / "trace.csv")
        try:
            results["metrics"] = teleoperation_metrics(config, run.trace, law.log)
        except (ValueError, KeyError) as exc:  # a run cut short, or no truth frames
            return False, f"teleoperation: no metrics ({exc})", results
        from controller.rigs.backlash_pair.plot import plot_teleoperation  # matplotlib only here

        plot_teleoperation(run.trace, law.log, results, config, ctx.out / "plot.png")
        return True, verdict(results), results

    return JobOutcome(False, "", {}, hold=(law, _no_reference, last_t), report=report)


def _identify(ctx: JobContext, _p: dict[str, Any]) -> JobOutcome:
    config, plan, _ = identification_plan(ctx)
    experiments = len(config.slave_roles)
    return run_identification_job(ctx, IDENTIFICATION, plan, round(experiments * plan.experiment_s / config.timing.period_s))


def _check_duration(config: BacklashControllerConfig, p: dict[str, Any]) -> str | None:
    duration = p["duration"] or config.scenario.duration_s
    if duration <= config.scenario.steady_window_s:
        return f"duration {duration:g} s must exceed the steady window of the metrics, {config.scenario.steady_window_s:g} s"
    return None


def verdict(results: dict) -> str:
    m = results["metrics"]
    engaged = ", ".join(f"{name.replace('_', ' ')} {'engaged' if g['engaged_throughout'] else 'free ' + format(g['free_fraction'], '.0%')}"
                        for name, g in m["gears"].items())
    return (f"{results['configuration']}: backlash error peak {m['backlash_error_rad']['peak']:.3f} rad "
            f"(rms {m['backlash_error_rad']['rms']:.3f}), tracking peak {m['tracking_error_rad']['peak']:.3f} rad, "
            f"action-reaction residual rms {m['action_reaction_residual_in_band_nm']['rms'] * 1e3:.2f} mN m in band "
            f"(operator {m['master_reaction_nm']['rms'] * 1e3:.2f}); {engaged}")


JOBS = (
    Job("teleoperate", "bilateral teleoperation while the operator moves the master: backlash error, gear torques, plot, trace",
        (Parameter("duration", "s", 0.0, MAX_DURATION_S),), _teleoperate, check=_check_duration),
    Job("identify", "each slave motor's frequency response with its gear locked, through the bus, checked against the model",
        (), _identify),
    RESET,
)
