"""Frequency-response identification of the XY table's axes through the bus (issue 4's second case).

Each axis Y/U = K/(s(tau s + 1)) is linear only while the axis slides one way: the friction
is then a constant force. So one experiment per axis, open loop: the excited axis gets a bias
command plus the excitation, with the bias minus the excitation's peak above the axis's stiction
(checked at start), so that it breaks away at once and never stops; the other axis gets zero
and sticks. The position then grows without bound (a ramp plus the periodic response), which
a spectrum of one period would smear over every line; the increment y[k] - y[k-1] is periodic
(the ramp becomes a constant, on the DC bin only). So G is estimated on the increments with the
shared joint input-output estimator, and G = G_increment / (1 - z^-1) exactly, at z = e^{j w T}.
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
from controller.fidelity import fidelity_case
from controller.identification.config import ExcitationPlan, load_excitation_plan
from controller.identification.estimate import Experiment, FrequencyResponse, estimate_over_windows, fill_gaps
from controller.identification.excitation import Multisine, SteppedSine
from controller.identification.report import common_report, summary, with_model_delay, write_csv
from controller.identification.run import Identified, IdentificationFailed, progress_logger
from controller.loop import ControlLoop, Outcome, Trace
from controller.rig import Identification, StopRequested
from controller.rigs.xy_table.config import AXES, XYControllerConfig, load_xy_controller_config, signal_scale
from controller.rigs.xy_table.fidelity import INPUTS, OUTPUTS, SIGNAL_UNITS

log = logging.getLogger("canrig.identify")

EXCITE = {drive: f"excite_{drive}" for drive in INPUTS}


@dataclass(frozen=True)
class AxisIdentificationConfig(ExcitationPlan):
    bias: dict[str, float]  # PWM# per drive role: keeps the excited axis sliding one way
    max_travel_m: float  # how far an axis may slide in its experiment (the stroke it may use)
    fidelity: str  # the registered model to compare with (controller/fidelity)

    def travel_m(self, config: XYControllerConfig) -> dict[str, float]:
        """How far each axis slides during its experiment, at the velocity its bias holds."""
        return {axis: config.axes[axis].gain * (self.bias[drive] - config.axes[axis].friction.coulomb_positive)
                * self.experiment_s for axis, (_, drive) in AXES.items()}


def load_axis_identification_config(
    path: str | Path, controller: XYControllerConfig, **overrides: object
) -> AxisIdentificationConfig:
    """Read [identification] of an XY identification config; overrides: periods, settle_periods."""
    s = load_toml(path).section("identification")
    bias = s.section("bias")
    config = AxisIdentificationConfig(
        **load_excitation_plan(s, controller.timing.period_s, INPUTS, overrides),
        bias={drive: bias.positive(drive) for drive in INPUTS},
        max_travel_m=s.positive("max_travel_m"),
        fidelity=s.get("fidelity", str),
    )
    _check_sliding(s, config, controller)
    return config


def _check_sliding(s: Section, config: AxisIdentificationConfig, controller: XYControllerConfig) -> None:
    """The command must stay above the stiction (the axis slides throughout) and within the
    drive's limit, and the slide within the stroke the experiment may use."""
    for axis, (_, drive) in AXES.items():
        peak = config.excitation(drive).peak(controller.timing.period_s)
        bias, stiction = config.bias[drive], controller.axes[axis].friction.stiction_positive
        if bias - peak <= stiction:
            raise s.error(f"bias.{drive}", f"{bias:g} minus the excitation's peak {peak:.4g} must exceed the "
                                           f"stiction {stiction:g} PWM#, or the axis stops and the model does not hold")
        if bias + peak > controller.command_limit:
            raise s.error(f"bias.{drive}", f"{bias:g} plus the excitation's peak {peak:.4g} exceeds the "
                                           f"command limit {controller.command_limit:g} PWM#")
    for axis, metres in config.travel_m(controller).items():
        if metres > config.max_travel_m:
            raise s.error("max_travel_m", f"axis {axis} would slide {metres * 1e3:.0f} mm in its "
                                          f"{config.experiment_s:g} s experiment, over {config.max_travel_m * 1e3:g} mm")


class SlidingExcitationLaw:
    """Open loop: the excited drive at its bias plus the excitation, rounded to the setpoint's
    step on the bus (so the trace holds what the drive received); the other drive at zero."""

    def __init__(self, excited_drive: str, bias: float, command_step: float):
        self.excited_drive = excited_drive
        self.bias = bias
        self.command_step = command_step

    def reset(self) -> None:
        pass

    def update(self, t: float, references: dict[str, float], measurements: dict[str, float]) -> dict[str, float]:
        command = round((self.bias + references[EXCITE[self.excited_drive]]) / self.command_step) * self.command_step
        return {drive: (command if drive == self.excited_drive else 0.0) for drive in INPUTS}


def excitation_reference(excited_drive: str, excitation: Multisine | SteppedSine) -> Callable[[float], dict[str, float]]:
    def reference(t: float) -> dict[str, float]:
        return {EXCITE[drive]: (excitation(t) if drive == excited_drive else 0.0) for drive in INPUTS}

    return reference


def identify_axes(
    config: XYControllerConfig,
    ident: AxisIdentificationConfig,
    bus: ControllerBus,
    pacing: Pacing,
    should_stop: Callable[[], bool] = lambda: False,
) -> Identified:
    period = config.timing.period_s
    run_config = replace(config, scenario=replace(config.scenario, duration_s=ident.experiment_s))
    runs = []
    for axis, (_, drive) in AXES.items():
        command = config.drives[drive]
        law = SlidingExcitationLaw(drive, ident.bias[drive], signal_scale(config, command.command_message, command.setpoint_signal))
        loop = ControlLoop(run_config, bus, law, excitation_reference(drive, ident.excitation(drive)), pacing,
                           should_stop=should_stop, progress=progress_logger(ident, f"axis {axis}, exciting {drive}"))
        run = loop.run()
        if run.outcome is not Outcome.COMPLETED:
            raise IdentificationFailed(run.outcome, run.reason)
        runs.append(run)
    increments, gaps = estimate_over_windows(
        lambda window: [experiment_from_trace(run.trace, drive, window) for run, drive in zip(runs, INPUTS)],
        ident.windows(period), period, round(ident.multisine_period_s / period),
    )
    return Identified(0.0, positions_from_increments(increments, period), runs, gaps)


def experiment_from_trace(trace: Trace, excited_drive: str, window: slice) -> tuple[Experiment, int]:
    """One analysed window: excitation, commands sent, and the position increments (the sample
    before the window is kept, so that the first increment is inside it)."""
    inputs = {drive: np.asarray(trace.commands[drive], dtype=float)[window] for drive in INPUTS}
    outputs, missing = {}, 0
    for position in OUTPUTS:
        filled, gaps = fill_gaps(np.asarray(trace.measured[position], dtype=float)[window.start - 1:window.stop])
        outputs[position] = np.diff(filled)
        missing += gaps
    excitation = np.asarray(trace.references[EXCITE[excited_drive]], dtype=float)[window]
    if excitation.size != window.stop - window.start:
        raise IdentificationFailed(Outcome.COMPLETED, f"trace holds {excitation.size} samples of the window, "
                                                      f"expected {window.stop - window.start}")
    return Experiment(excited_drive, excitation, inputs, outputs), missing


def positions_from_increments(increments: FrequencyResponse, period_s: float) -> FrequencyResponse:
    """Y = (Y[k] - Y[k-1]) / (1 - z^-1): exact for sampled sequences, no approximation of s."""
    z = np.exp(2j * np.pi * increments.freqs_hz * period_s)
    return replace(increments, G=increments.G / (1.0 - 1.0 / z)[:, None, None])


# ---- the rig's hooks for canrig-identify-controller ----------------------------------------


def add_arguments(parser: argparse.ArgumentParser) -> tuple[str, ...]:
    return ()  # the XY table's experiment is all in its identify.toml


def load(args: argparse.Namespace) -> tuple[XYControllerConfig, AxisIdentificationConfig]:
    config = with_model_delay(load_xy_controller_config(args.config, period_s=args.period), args.model_delay)
    ident = load_axis_identification_config(args.config, config, periods=args.periods, settle_periods=args.settle_periods)
    fidelity_case(ident.fidelity, config, 0.0)
    return config, ident


def describe(config: XYControllerConfig, ident: AxisIdentificationConfig) -> str:
    travel = ", ".join(f"{axis} {1e3 * metres:.0f} mm" for axis, metres in ident.travel_m(config).items())
    return f"each axis slides in its experiment: {travel}"


def run_all(
    config: XYControllerConfig, ident: AxisIdentificationConfig, bus: ControllerBus, pacing: Pacing,
    should_stop: StopRequested,
) -> list[Identified]:
    return [identify_axes(config, ident, bus, pacing, should_stop=should_stop)]


def write_outputs(
    args: argparse.Namespace, config: XYControllerConfig, ident: AxisIdentificationConfig, pacing: Pacing,
    identified: list[Identified], cbus: ControllerBus,
) -> dict:
    """One CSV and one Bode plot of both axes."""
    out = Path(args.out)
    (item,) = identified
    case = fidelity_case(ident.fidelity, config, item.operating_point)
    entry = summary(item.response, case, item.gaps_filled, bias_pwm=ident.bias)
    write_csv(entry, out / "frf_axes.csv")
    if not args.no_plots:
        from controller.identification.plot import plot_bode  # matplotlib only when plots are asked for

        bias = ", ".join(f"{drive} {value:g}" for drive, value in ident.bias.items())
        plot_bode(entry, case, f"XY table axes through the bus, sliding at bias {bias} PWM# ({pacing.value})",
                  out / "bode_axes.png", units=SIGNAL_UNITS)
    report = {
        **common_report(config, ident, pacing, identified, cbus),
        "bias_pwm": ident.bias,
        "travel_m": ident.travel_m(config),
        "fidelity": entry["fidelity"],
        "passed": entry["fidelity"]["passed"],
    }
    write_json(out / "identification.json", {**report, "runs": [entry]})
    return report


IDENTIFICATION = Identification(add_arguments, load, describe, run_all, write_outputs)
