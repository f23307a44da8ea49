"""Identification of the dual stage's fine dynamics at home through the bus, as the paper did it
(section 3.3.2: sinusoids of several frequencies, one piezo at a time, "to ignore the nonlinear
properties like backlash"): a stepped sine on each amplifier in turn, open loop, the coarse
drives holding the carriages at home and the other amplifiers at the bias; the scales measure
x, y and alpha. Checked against eq (10) (fidelity.py).

The experiment runs through the shared open-loop machinery of controller/identification/sliding.py
with no bias: the pose stays near home, and estimating on the increments then summing them
back (G = G_increment / (1 - z^-1)) is exact for any sampled sequence, bounded or not.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path

from canwire.config import load_toml
from canwire.pacing import Pacing
from controller.bus_io import ControllerBus
from controller.identification.config import ExcitationPlan, load_excitation_plan
from controller.identification.report import load_configs
from controller.identification.run import Identified
from controller.identification.sliding import SlidingExperiment, identify_sliding, write_sliding_report
from controller.rig import Identification, StopRequested
from controller.rigs.dual_stage.config import AXES, FINE, DualStageControllerConfig, load_dual_stage_controller_config


@dataclass(frozen=True)
class FineIdentificationConfig(ExcitationPlan):
    fidelity: str  # the registered model to compare with


def load_fine_identification_config(path: str | Path, controller: DualStageControllerConfig,
                                    **overrides: object) -> FineIdentificationConfig:
    s = load_toml(path).section("identification")
    s.only("fidelity", "excitation", "multisine_period_s", "f_min_hz", "f_max_hz", "lines_per_decade",
           "settle_periods", "periods", "amplitude")
    s.section("amplitude").only(*FINE)
    config = FineIdentificationConfig(**load_excitation_plan(s, controller.timing.period_s, FINE, overrides),
                                      fidelity=s.get("fidelity", str))
    for drive in FINE:
        peak = config.excitation(drive).peak(controller.timing.period_s)
        if peak > controller.voltage_limit:
            raise s.error(f"amplitude.{drive}", f"the excitation's peak {peak:.3g} V exceeds the amplifiers' "
                                                f"+-{controller.voltage_limit:g} V")
    return config


def experiment(config: DualStageControllerConfig) -> SlidingExperiment:
    return SlidingExperiment(FINE, AXES, {drive: 0.0 for drive in FINE},
                             {drive: config.setpoint_step(drive) for drive in FINE},
                             label=lambda drive: f"exciting {drive} (stepped sine)")


def add_arguments(parser: argparse.ArgumentParser) -> tuple[str, ...]:
    return ()  # the experiment is all in its identify.toml


def load(args: argparse.Namespace) -> tuple[DualStageControllerConfig, FineIdentificationConfig]:
    return load_configs(args, load_dual_stage_controller_config, load_fine_identification_config)


def describe(_config: DualStageControllerConfig, ident: FineIdentificationConfig) -> str:
    return (f"each piezo in turn, {ident.kind.replace('_', ' ')} over {ident.freqs_hz.size} lines "
            f"{ident.freqs_hz[0]:g}-{ident.freqs_hz[-1]:g} Hz, the carriages held at home")


def run_all(config: DualStageControllerConfig, ident: FineIdentificationConfig, bus: ControllerBus, pacing: Pacing,
            should_stop: StopRequested) -> list[Identified]:
    return [identify_sliding(config, ident, experiment(config), bus, pacing, should_stop)]


def write_outputs(args: argparse.Namespace, config: DualStageControllerConfig, ident: FineIdentificationConfig,
                  pacing: Pacing, identified: list[Identified], cbus: ControllerBus) -> dict:
    units = {**{d: "V" for d in FINE}, "x": "m", "y": "m", "alpha": "rad"}
    return write_sliding_report(args, config, ident, pacing, identified, cbus, ident.fidelity, "fine",
                                "dual stage, fine dynamics at home", units)


IDENTIFICATION = Identification(add_arguments, load, describe, run_all, write_outputs)
