"""Identification of the fine stage's G(s) through the bus (issue 4).

Per virtual actuation point L_fx, one experiment per plant input (f_x, then tau_y): a
ControlLoop run (connect, CiA 402 enable, the excitation for settle + analysed periods,
disable) whose trace gives the excitation, the commanded plant inputs and the measured outputs.
The identification law adds the excitation at the plant inputs, optionally around the
stabilising PIDs, then the same decoupler the step scenario uses; the excitation arrives
through the Reference protocol (keys `excite_<input>`), so the trace records it beside the
measurements, and the law stays pure.
"""

from __future__ import annotations

import argparse
import logging
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable

import numpy as np

from canwire.config import Section, load_toml
from canwire.daemon import write_json
from canwire.pacing import Pacing
from controller.bus_io import ControllerBus
from controller.identification.config import ExcitationPlan, load_excitation_plan, override
from controller.identification.estimate import Experiment, estimate_over_windows, fill_gaps
from controller.identification.excitation import Multisine, SteppedSine
from controller.fidelity import fidelity_case
from controller.identification.report import common_report, summary, with_model_delay, write_csv
from controller.identification.run import Identified, IdentificationFailed, applied_setpoints, on_slot_grid, progress_logger
from controller.rig import Identification, StopRequested
from controller.laws.decoupling import Decoupler
from controller.laws.pid import DiscretePid
from controller.loop import ControlLoop, Outcome, Trace
from controller.rigs.fine_stage.config import ControllerConfig, load_controller_config
from controller.rigs.fine_stage.law import FineStageLaw, build_decoupler, design_gains

log = logging.getLogger("canrig.identify")

INPUTS = ("f_x", "tau_y")  # the plant inputs of G(s): total x force, pitch torque
OUTPUTS = ("x_m", "theta_y")
SIGNAL_UNITS = {"f_x": "N", "tau_y": "N m", "x_m": "m", "theta_y": "rad"}  # for the Bode plots' axes


@dataclass(frozen=True)
class IdentificationConfig(ExcitationPlan):
    """The fine stage's: its operating points L_fx, open or closed loop."""

    closed_loop: bool  # excite around the stabilising PIDs (indirect method) or open loop
    L_fx: tuple[float, ...]  # virtual actuation points to identify
    fidelity: str  # the registered model to compare with (controller/fidelity)


def load_identification_config(path: str | Path, controller: ControllerConfig, **overrides: object) -> IdentificationConfig:
    """Read [identification]; overrides (periods, settle_periods, L_fx, closed_loop) replace keys."""
    s = load_toml(path).section("identification")
    config = IdentificationConfig(
        **load_excitation_plan(s, controller.timing.period_s, INPUTS, overrides),
        closed_loop=override(overrides, "closed_loop", lambda: s.get("closed_loop", bool)),
        L_fx=tuple(override(overrides, "L_fx", lambda: _float_list(s, "L_fx"))),
        fidelity=s.get("fidelity", str),
    )
    _check_limits(s, config, controller)
    return config


def _float_list(s: Section, key: str) -> list[float]:
    values = s.get(key, list)
    if not values or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values):
        raise s.error(key, f"expected a non-empty list of numbers, got {values!r}")
    return [float(v) for v in values]


def _check_limits(s: Section, config: IdentificationConfig, controller: ControllerConfig) -> None:
    """The multisine's peak must fit the command limits, or the drives clip and the estimate lies."""
    period = controller.timing.period_s
    limits = {"f_x": controller.loop_x.limit, "tau_y": controller.loop_theta.limit}
    for name in INPUTS:
        peak = config.excitation(name).peak(period)
        if peak > limits[name]:
            raise s.error(
                f"amplitude.{name}",
                f"{config.kind.replace('_', ' ')} peak {peak:.4g} over {config.freqs_hz.size} lines exceeds the command limit {limits[name]}",
            )
EXCITE = {name: f"excite_{name}" for name in INPUTS}


class IdentificationLaw:
    def __init__(self, decoupler: Decoupler, stabiliser: FineStageLaw | None = None):
        self.decoupler = decoupler
        self.stabiliser = stabiliser

    def reset(self) -> None:
        if self.stabiliser is not None:
            self.stabiliser.reset()

    def update(self, t: float, references: dict[str, float], measurements: dict[str, float]) -> dict[str, float]:
        f_x, tau_y = (0.0, 0.0) if self.stabiliser is None else self.stabiliser.efforts(t, references, measurements)
        f_x1, f_x2, tau_cmd = self.decoupler.apply(f_x + references[EXCITE["f_x"]], tau_y + references[EXCITE["tau_y"]])
        return {"f_x1": f_x1, "f_x2": f_x2, "tau_y": tau_cmd}


def excitation_reference(excited: str, excitation: Multisine | SteppedSine) -> Callable[[float], dict[str, float]]:
    """Zero references for the stabiliser; the excitation on one input, zero on the others."""

    def reference(t: float) -> dict[str, float]:
        refs = {"x_m": 0.0, "theta_y": 0.0}
        refs.update({EXCITE[name]: (excitation(t) if name == excited else 0.0) for name in INPUTS})
        return refs

    return reference
def config_at(config: ControllerConfig, ident: IdentificationConfig, L_fx: float) -> ControllerConfig:
    """The controller config of one experiment: this L_fx, and the experiment's length as its duration."""
    return replace(
        config,
        actuation=replace(config.actuation, L_fx=L_fx),
        scenario=replace(config.scenario, duration_s=ident.experiment_s),
    )


def stabiliser(config: ControllerConfig, decoupler: Decoupler) -> FineStageLaw:
    gains_x, gains_theta = design_gains(config)
    period = config.timing.period_s
    return FineStageLaw(
        DiscretePid(gains_x, period, -config.loop_x.limit, config.loop_x.limit),
        DiscretePid(gains_theta, period, -config.loop_theta.limit, config.loop_theta.limit),
        decoupler,
    )


def identify(
    config: ControllerConfig,
    ident: IdentificationConfig,
    bus: ControllerBus,
    pacing: Pacing,
    L_fx: float,
    should_stop: Callable[[], bool] = lambda: False,
) -> Identified:
    cfg = config_at(config, ident, L_fx)
    decoupler = build_decoupler(cfg)
    period = cfg.timing.period_s
    runs, traces = [], []
    for excited in INPUTS:
        law = IdentificationLaw(decoupler, stabiliser(cfg, decoupler) if ident.closed_loop else None)
        reference = excitation_reference(excited, ident.excitation(excited))
        loop = ControlLoop(
            cfg, bus, law, reference, pacing,
            should_stop=should_stop, progress=progress_logger(ident, f"L_fx = {L_fx:.3f} m, exciting {excited}"),
        )
        run = loop.run()
        if run.outcome is not Outcome.COMPLETED:
            raise IdentificationFailed(run.outcome, run.reason)
        runs.append(run)
        traces.append(on_slot_grid(run.trace, period, round(ident.experiment_s / period), reference))
    response, gaps = estimate_over_windows(
        lambda window: [experiment_from_trace(trace, excited, decoupler, window) for trace, excited in zip(traces, INPUTS)],
        ident.windows(period), period, round(ident.multisine_period_s / period),
    )
    return Identified(L_fx, response, runs, gaps)


def experiment_from_trace(trace: Trace, excited: str, decoupler: Decoupler, window: slice) -> tuple[Experiment, int]:
    """One analysed window of a run: excitation, plant inputs (the setpoints as the drives applied
    them), outputs; and the samples filled in (missing outputs, actual values the command stood in for)."""
    c, missing = applied_setpoints(trace, window)
    f_x, tau_y = decoupler.efforts(c["f_x1"], c["f_x2"], c["tau_y"])
    outputs = {}
    for name in OUTPUTS:
        outputs[name], gaps = fill_gaps(np.asarray(trace.measured[name], dtype=float)[window])
        missing += gaps
    excitation = np.asarray(trace.references[EXCITE[excited]], dtype=float)[window]
    if excitation.size != window.stop - window.start:
        raise IdentificationFailed(Outcome.COMPLETED, f"trace holds {excitation.size} samples of the window, "
                                                      f"expected {window.stop - window.start}")
    return Experiment(excited, excitation, {"f_x": f_x, "tau_y": tau_y}, outputs), missing




# ---- the rig's hooks for canrig-identify-controller ----------------------------------------


def add_arguments(parser: argparse.ArgumentParser) -> tuple[str, ...]:
    group = parser.add_argument_group("fine stage only")
    group.add_argument("--L-fx", dest="L_fx", type=float, nargs="+", help="actuation points to identify (overrides the config)")
    loop = group.add_mutually_exclusive_group()
    loop.add_argument("--closed-loop", dest="closed_loop", action="store_true", default=None, help="excite around the stabilising PIDs")
    loop.add_argument("--open-loop", dest="closed_loop", action="store_false", help="excite the plant directly")
    return ("L_fx", "closed_loop")


def load(args: argparse.Namespace) -> tuple[ControllerConfig, IdentificationConfig]:
    config = with_model_delay(load_controller_config(args.config, period_s=args.period), args.model_delay)
    ident = load_identification_config(
        args.config, config, periods=args.periods, settle_periods=args.settle_periods,
        L_fx=args.L_fx, closed_loop=args.closed_loop,
    )
    for L_fx in ident.L_fx:  # an unreachable actuation point fails now, not mid-sweep
        build_decoupler(config_at(config, ident, L_fx))
    fidelity_case(ident.fidelity, config, ident.L_fx[0])
    return config, ident


def describe(config: ControllerConfig, ident: IdentificationConfig) -> str:
    points = ", ".join(f"{v:g}" for v in ident.L_fx)
    return f"{'closed loop' if ident.closed_loop else 'open loop'}, L_fx = {points}"


def run_all(
    config: ControllerConfig, ident: IdentificationConfig, bus: ControllerBus, pacing: Pacing, should_stop: StopRequested
) -> list[Identified]:
    return [identify(config, ident, bus, pacing, L_fx, should_stop=should_stop) for L_fx in ident.L_fx]


def write_outputs(
    args: argparse.Namespace, config: ControllerConfig, ident: IdentificationConfig, pacing: Pacing,
    identified: list[Identified], cbus: ControllerBus,
) -> dict:
    """Per L_fx a CSV and a Bode plot, and Fig. 13 over all of them."""
    out = Path(args.out)
    entries, models = [], {}
    for item in identified:
        L_fx = item.operating_point
        case = fidelity_case(ident.fidelity, config, L_fx)
        entry = summary(item.response, case, item.gaps_filled, L_fx=L_fx)
        entries.append(entry)
        models[L_fx] = case.response
        write_csv(entry, out / f"frf_L_fx_{L_fx:.3f}.csv")
        if not args.no_plots:
            from controller.identification.plot import plot_bode  # matplotlib only when plots are asked for

            plot_bode(entry, case, f"fine stage through the bus, L_fx = {L_fx:g} m ({pacing.value})",
                      out / f"bode_L_fx_{L_fx:.3f}.png", units=SIGNAL_UNITS)
    if not args.no_plots and len(entries) > 1:
        from controller.identification.plot import plot_fig13

        plot_fig13(entries, models, out / "fig13_g21.png", units=SIGNAL_UNITS, tolerance=case.tolerance)
    report = {
        **common_report(config, ident, pacing, identified, cbus),
        "closed_loop": ident.closed_loop,
        "fidelity": {f"{e['L_fx']:g}": e["fidelity"] for e in entries},
        "passed": all(e["fidelity"]["passed"] for e in entries),
    }
    write_json(out / "identification.json", {**report, "runs": entries})
    return report


IDENTIFICATION = Identification(add_arguments, load, describe, run_all, write_outputs)
