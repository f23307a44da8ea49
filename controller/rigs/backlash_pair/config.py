"""The backlash pair's controller config (paper 001): the bus map, the nominal motors the
observers assume, the bilateral and twist gains, and the teleoperation scenario.

The configuration follows from the drives the config maps: the master and one slave motor is
the paper's conventional method; a second slave motor makes it the proposed one, with twist
control (its [twist] table is then required, and refused without the second motor).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from canwire.config import Section, load_toml
from controller.config import BusMap, bus_map_fields, check_bus_map_against_dbc
from controller.laws.bilateral import BilateralGains
from controller.laws.observers import NominalMotor
from controller.laws.twist import TwistGains

MASTER, SLAVE_1, SLAVE_2 = "master", "slave_1", "slave_2"  # the drive roles
ANGLE_OF = {MASTER: "master_rad", SLAVE_1: "slave_1_rad", SLAVE_2: "slave_2_rad"}  # each drive's encoder role
OUTPUT, GEAR_TORQUES, WALL_TORQUE = "output_rad", ("gear_1_torque", "gear_2_torque"), "wall_torque"
EVALUATION_ROLES = (OUTPUT, *GEAR_TORQUES, WALL_TORQUE)  # the emulator's truth frames, for evaluation only
CONFIGURATIONS = ("conventional", "proposed")

RIG_KEYS = ("twist", "bilateral", "limits", "observers", "scenario")  # the rig's own top-level tables in its controller config


@dataclass(frozen=True)
class TeleoperationScenario:
    duration_s: float  # a teleoperate job's length when its request gives 0
    steady_window_s: float  # the metrics cover the run's last this many seconds (an operator cycle)


@dataclass(frozen=True)
class BacklashControllerConfig(BusMap):
    ratio: float  # the gear's N
    backlash_rad: float  # the play at the output, for reports (the error in units of the play)
    master_nominal: NominalMotor
    slave_nominal: NominalMotor  # each slave motor with the output's inertia seen through its gear
    slave_rotor: NominalMotor  # one slave motor alone (its rotor and first gear, viscous friction)
    output: NominalMotor  # the common output at the output side (inertia, viscous friction, Coulomb)
    observer_cutoff_rad_s: float
    observer_input_delay_periods: int  # periods from a command to its effect (the bus's)
    velocity_window: int
    bilateral: BilateralGains
    twist: TwistGains | None  # None: the conventional configuration
    command_limit: float  # N m, every drive

    @property
    def slave_roles(self) -> tuple[str, ...]:
        return (SLAVE_1, SLAVE_2) if self.twist is not None else (SLAVE_1,)

    @property
    def configuration(self) -> str:
        return CONFIGURATIONS[self.twist is not None]


def load_backlash_controller_config(path: str | Path, **overrides: Any) -> BacklashControllerConfig:
    """Overrides: period_s."""
    top = load_toml(path)
    two_motors = SLAVE_2 in top.section("drives").values
    drives = (MASTER, SLAVE_1, SLAVE_2) if two_motors else (MASTER, SLAVE_1)
    evaluation = EVALUATION_ROLES if two_motors else (OUTPUT, GEAR_TORQUES[0], WALL_TORQUE)
    plant = load_toml(top.path_to("plant"))
    gear = plant.section("gear")
    ratio, output_table, slave = gear.positive("ratio"), plant.section("output"), plant.section("slave_motor")
    output = NominalMotor(output_table.positive("inertia"), output_table.non_negative("viscous"),
                          output_table.non_negative("coulomb"))
    rotor = NominalMotor(slave.positive("inertia"), slave.non_negative("viscous"))
    # As seen from one slave motor: its rotor and the whole output through its gear (each motor of
    # the pair may have to carry the output alone, when the other's train is at its stop).
    slave_nominal = NominalMotor(rotor.inertia + output.inertia / ratio**2, viscous=rotor.viscous)
    observers = top.section("observers").only("cutoff_rad_s", "velocity_window", "input_delay_periods")
    bilateral = top.section("bilateral").only("position_gain", "velocity_gain", "force_gain")
    limits = top.section("limits").only("command_limit")
    config = BacklashControllerConfig(
        **bus_map_fields(top, drives, tuple(ANGLE_OF[d] for d in drives), overrides, evaluation, rig_keys=RIG_KEYS),
        scenario=_scenario(top.section("scenario")),
        ratio=ratio,
        backlash_rad=math.radians(gear.positive("backlash_deg")),
        master_nominal=NominalMotor(plant.section("master").positive("inertia")),
        slave_nominal=slave_nominal,
        slave_rotor=rotor,
        output=output,
        observer_cutoff_rad_s=observers.positive("cutoff_rad_s"),
        observer_input_delay_periods=_periods(observers, "input_delay_periods"),
        velocity_window=observers.positive("velocity_window", int),
        bilateral=BilateralGains(bilateral.positive("position_gain"), bilateral.positive("velocity_gain"),
                                 bilateral.positive("force_gain") / slave_nominal.inertia),
        twist=_twist(top, two_motors, slave_nominal),
        command_limit=limits.positive("command_limit"),
    )
    check_bus_map_against_dbc(config, top, {role: config.command_limit for role in drives})
    return config


def _twist(top: Section, two_motors: bool, slave_nominal: NominalMotor) -> TwistGains | None:
    if "twist" not in top.values:
        if two_motors:
            raise top.error("twist", "missing table: two slave motors (drives.slave_2) need twist control")
        return None
    if not two_motors:
        raise top.error("twist", "twist control needs the second slave motor (drives.slave_2)")
    twist = top.section("twist").only("force_gain", "load_share", "command_nm")
    return TwistGains(twist.positive("force_gain") / slave_nominal.inertia, twist.non_negative("load_share"),
                      twist.positive("command_nm"))


def _periods(s: Section, key: str) -> int:
    value = s.get(key, int)
    if value < 0:
        raise s.error(key, f"must be a whole number of periods >= 0, got {value}")
    return value


def _scenario(s: Section) -> TeleoperationScenario:
    s.only("duration_s", "steady_window_s")
    scenario = TeleoperationScenario(s.positive("duration_s"), s.positive("steady_window_s"))
    if scenario.steady_window_s >= scenario.duration_s:
        raise s.error("steady_window_s", f"must be shorter than duration_s ({scenario.duration_s:g} s)")
    return scenario
