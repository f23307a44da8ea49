"""Frequency-response identification of the XY table's axes through the bus (issue 4's second case).

Each axis Y/U = K/(s(tau s + 1)) is linear only while the axis slides one way: the friction
is then a constant force. So one experiment per axis, open loop, with the shared sliding
identification (controller/identification/sliding.py): the excited axis gets a bias command
plus the excitation, with the bias minus the excitation's peak above the axis's stiction
(checked at start), so that it breaks away at once and never stops; the other axis gets zero
and sticks; G from the position increments.
"""

from __future__ import annotations

import argparse
import logging
from dataclasses import dataclass
from pathlib import Path

from canwire.config import Section, load_toml
from canwire.pacing import Pacing
from controller.bus_io import ControllerBus
from controller.identification.config import ExcitationPlan, load_excitation_plan
from controller.identification.report import load_configs
from controller.identification.run import Identified
from controller.identification.sliding import SlidingExperiment, identify_sliding, write_sliding_report
from controller.rig import Identification, StopRequested
from controller.rigs.xy_table.config import AXES, XYControllerConfig, load_xy_controller_config, signal_scale
from controller.rigs.xy_table.fidelity import INPUTS, OUTPUTS, SIGNAL_UNITS

log = logging.getLogger("canrig.identify")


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


def sliding_experiment(config: XYControllerConfig, ident: AxisIdentificationConfig) -> SlidingExperiment:
    steps = {drive: signal_scale(config, config.drives[drive].command_message, config.drives[drive].setpoint_signal)
             for drive in INPUTS}
    axis_of = {drive: axis for axis, (_, drive) in AXES.items()}
    return SlidingExperiment(INPUTS, OUTPUTS, ident.bias, steps, lambda drive: f"axis {axis_of[drive]}, exciting {drive}")


# ---- the rig's hooks for canrig-identify-controller ----------------------------------------


def add_arguments(parser: argparse.ArgumentParser) -> tuple[str, ...]:
    return ()  # the XY table's experiment is all in its identify.toml


def load(args: argparse.Namespace) -> tuple[XYControllerConfig, AxisIdentificationConfig]:
    return load_configs(args, load_xy_controller_config, load_axis_identification_config)


def describe(config: XYControllerConfig, ident: AxisIdentificationConfig) -> str:
    travel = ", ".join(f"{axis} {1e3 * metres:.0f} mm" for axis, metres in ident.travel_m(config).items())
    return f"each axis slides in its experiment: {travel}"


def run_all(
    config: XYControllerConfig, ident: AxisIdentificationConfig, bus: ControllerBus, pacing: Pacing,
    should_stop: StopRequested,
) -> list[Identified]:
    return [identify_sliding(config, ident, sliding_experiment(config, ident), bus, pacing, should_stop)]


def write_outputs(
    args: argparse.Namespace, config: XYControllerConfig, ident: AxisIdentificationConfig, pacing: Pacing,
    identified: list[Identified], cbus: ControllerBus,
) -> dict:
    """One CSV and one Bode plot of both axes."""
    bias = ", ".join(f"{drive} {value:g}" for drive, value in ident.bias.items())
    return write_sliding_report(args, config, ident, pacing, identified, cbus, ident.fidelity, "axes",
                                f"XY table axes through the bus, sliding at bias {bias} PWM#", SIGNAL_UNITS,
                                bias_pwm=ident.bias, travel_m=ident.travel_m(config))


IDENTIFICATION = Identification(add_arguments, load, describe, run_all, write_outputs)
