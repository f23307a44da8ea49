"""Frequency-response identification of the backlash pair's slave motors through the bus.

A geared motor is linear only while its gear stays on one flank: in the play no torque passes,
and each contact is an impact. So each slave motor in turn gets a bias torque plus the
multisine, open loop (the shared sliding identification, controller/identification/sliding.py),
with the bias minus the multisine's peak above the output's Coulomb friction seen through the
gear (checked at start): its train pushes one flank throughout and drives the output, every
other slave motor is dragged along on its own train's other flank, and the model is the locked
gear train of fidelity.py. The master is not identified: the operator's hand is on it. The
output turns freely through the experiment (run it against the free emulator configs, not the
wall): several turns at the bias's speed.
"""

from __future__ import annotations

import argparse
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
from controller.rigs.backlash_pair.config import ANGLE_OF, BacklashControllerConfig, load_backlash_controller_config
from controller.rigs.backlash_pair.fidelity import locked_inertia_and_viscous


@dataclass(frozen=True)
class GearIdentificationConfig(ExcitationPlan):
    bias: dict[str, float]  # N m per slave drive role: keeps its train on its positive flank
    fidelity: str  # the registered model to compare with (controller/fidelity)

    def speed_rad_s(self, config: BacklashControllerConfig) -> dict[str, float]:
        """Each experiment's final motor speed: the bias less the output's Coulomb friction over b."""
        _, viscous = locked_inertia_and_viscous(config)
        return {drive: (bias - config.output.coulomb / config.ratio) / viscous for drive, bias in self.bias.items()}


def load_gear_identification_config(path: str | Path, controller: BacklashControllerConfig,
                                    **overrides: object) -> GearIdentificationConfig:
    """Read [identification] of a backlash-pair identification config; overrides: periods, settle_periods."""
    s = load_toml(path).section("identification")
    drives = controller.slave_roles
    bias = s.section("bias").only(*drives)
    s.section("amplitude").only(*drives)
    config = GearIdentificationConfig(
        **load_excitation_plan(s, controller.timing.period_s, drives, overrides),
        bias={drive: bias.positive(drive) for drive in drives},
        fidelity=s.get("fidelity", str),
    )
    _check_locked(s, config, controller)
    return config


def _check_locked(s: Section, config: GearIdentificationConfig, controller: BacklashControllerConfig) -> None:
    """The torque must stay above what the output's Coulomb friction takes (the train keeps
    pushing its flank, the gear stays locked) and within the drive's limit."""
    coulomb = controller.output.coulomb / controller.ratio
    for drive, bias in config.bias.items():
        peak = config.excitation(drive).peak(controller.timing.period_s)
        if bias - peak <= coulomb:
            raise s.error(f"bias.{drive}", f"{bias:g} minus the excitation's peak {peak:.4g} must exceed the output's "
                                           f"Coulomb friction at the motor, {coulomb:.4g} N m, or the gear unlocks")
        if bias + peak > controller.command_limit:
            raise s.error(f"bias.{drive}", f"{bias:g} plus the excitation's peak {peak:.4g} exceeds the "
                                           f"command limit {controller.command_limit:g} N m")


def sliding_experiment(config: BacklashControllerConfig, ident: GearIdentificationConfig) -> SlidingExperiment:
    drives = config.slave_roles
    return SlidingExperiment(drives, tuple(ANGLE_OF[d] for d in drives), ident.bias,
                             {drive: config.setpoint_step(drive) for drive in drives})


# ---- the rig's hooks for canrig identify and the identify job --------------------------------


def add_arguments(parser: argparse.ArgumentParser) -> tuple[str, ...]:
    return ()  # the experiment is all in its identify.toml


def load(args: argparse.Namespace) -> tuple[BacklashControllerConfig, GearIdentificationConfig]:
    return load_configs(args, load_backlash_controller_config, load_gear_identification_config)


def describe(config: BacklashControllerConfig, ident: GearIdentificationConfig) -> str:
    speeds = ", ".join(f"{drive} {speed:.0f} rad/s" for drive, speed in ident.speed_rad_s(config).items())
    return f"each slave motor drives the output through its locked gear, reaching at the motor: {speeds}"


def run_all(config: BacklashControllerConfig, ident: GearIdentificationConfig, bus: ControllerBus, pacing: Pacing,
            should_stop: StopRequested) -> list[Identified]:
    return [identify_sliding(config, ident, sliding_experiment(config, ident), bus, pacing, should_stop)]


def write_outputs(args: argparse.Namespace, config: BacklashControllerConfig, ident: GearIdentificationConfig,
                  pacing: Pacing, identified: list[Identified], cbus: ControllerBus) -> dict:
    """One CSV and one Bode plot of the slave motors."""
    units = {**{d: "N m" for d in config.slave_roles}, **{ANGLE_OF[d]: "rad" for d in config.slave_roles}}
    bias = ", ".join(f"{drive} {1e3 * value:g} mN m" for drive, value in ident.bias.items())
    return write_sliding_report(args, config, ident, pacing, identified, cbus, ident.fidelity, "slaves",
                                f"backlash pair, slave motors with the gear locked, bias {bias}", units,
                                configuration=config.configuration, bias_nm=ident.bias,
                                final_speed_rad_s=ident.speed_rad_s(config))


IDENTIFICATION = Identification(add_arguments, load, describe, run_all, write_outputs)
