"""The backlash pair of paper 001: a direct-drive master held by an operator, and a joint driven
by one or two geared slave motors through gear trains with backlash.

The master (physics.py beside this module) and the slave joint (emulator/physics/backlash.py,
its mesh contacts located inside each tick) are independent plants: only the controller couples
them, through the bus. Each tick advances both with the drives' torques held. The motor
encoders are the sensors; the output angle and the gear and wall torques are ground truth for
evaluation only (no encoder sits on a real rig's output).
"""

from __future__ import annotations

import dataclasses
import math
from typing import TYPE_CHECKING, Callable

from emulator.physics.backlash import GearedJoint
from emulator.rig import TickedRig
from emulator.rigs.backlash_pair.physics import MasterState

if TYPE_CHECKING:  # emulator.config finds rigs through the registry
    from emulator.config import EmulatorConfig
    from emulator.rigs.backlash_pair.config import BacklashPairSetup

MASTER_INPUT = "tau_master"
SLAVE_INPUTS = ("tau_slave_1", "tau_slave_2")  # the second is optional: the conventional rig has one
MOTOR_ANGLES = {MASTER_INPUT: "master_rad", "tau_slave_1": "slave_1_rad", "tau_slave_2": "slave_2_rad"}
GEAR_TORQUES = ("gear_1_torque", "gear_2_torque")  # N m each train applies to the output
OUTPUT_ANGLE, WALL_TORQUE = "output_rad", "wall_torque"
QUANTITIES = (*MOTOR_ANGLES.values(), OUTPUT_ANGLE, *GEAR_TORQUES, WALL_TORQUE)
# What a fault may change, named as in the plant file (`gear.backlash_deg`: wear; `output.inertia`:
# a payload; `operator.stiffness`: a firmer grip): (the setup's part, its field, to the field's
# unit and back, whether it must be above 0 rather than at least 0). Both slave trains alike.
_IDENTITY = (lambda v: v, lambda v: v)
PARAMETERS: dict[str, tuple[str, str, tuple[Callable[[float], float], Callable[[float], float]], bool]] = {
    "gear.backlash_deg": ("mesh", "backlash_rad", (math.radians, math.degrees), True),
    "gear.stiffness": ("mesh", "stiffness", _IDENTITY, True),
    "gear.damping": ("mesh", "damping", _IDENTITY, False),
    "output.inertia": ("load", "inertia", _IDENTITY, True),
    "output.viscous": ("load", "viscous", _IDENTITY, False),
    "output.coulomb": ("load", "coulomb", _IDENTITY, False),
    "slave_motor.inertia": ("slave_rotor", "inertia", _IDENTITY, True),
    "slave_motor.viscous": ("slave_rotor", "viscous", _IDENTITY, False),
    "master.inertia": ("master", "inertia", _IDENTITY, True),
    "master.viscous": ("master", "viscous", _IDENTITY, False),
    "operator.stiffness": ("operator", "stiffness", _IDENTITY, False),
    "operator.damping": ("operator", "damping", _IDENTITY, False),
}


def _setup_with(setup: BacklashPairSetup, name: str, value: float) -> BacklashPairSetup:
    """The setup with one parameter changed (ValueError if no such plant exists)."""
    part, field, (to_field, _), positive = PARAMETERS[name]
    if not (value > 0.0 if positive else value >= 0.0):
        raise ValueError(f"{name} must be {'positive' if positive else 'at least 0'}, got {value!r}")
    changed = dataclasses.replace(getattr(setup, part), **{field: to_field(value)})
    return dataclasses.replace(setup, **{part: changed})


class BacklashPairRig(TickedRig):
    CHANGEABLE_PARAMETERS = tuple(PARAMETERS)

    def __init__(self, config: EmulatorConfig):
        super().__init__(config)
        driven = {d.plant_input for d in config.drives}
        self.slave_inputs = tuple(i for i in SLAVE_INPUTS if i in driven)
        self._build(config.plant)
        self.joint_state = self.joint.rest_state()
        self.master_state = MasterState()

    def _build(self, setup: BacklashPairSetup) -> None:
        self.setup = setup
        n = len(self.slave_inputs)
        self.joint = GearedJoint([setup.slave_rotor] * n, [setup.mesh] * n, setup.load, setup.wall)
        self.master, self.operator = setup.master, setup.operator

    def _set_parameter(self, name: str, value: float) -> None:
        """From this tick on; the motors, trains and output go on from where they are."""
        self._build(_setup_with(self.setup, name, value))

    def parameter(self, name: str) -> float:
        part, field, (_, from_field), _ = PARAMETERS[name]
        return from_field(getattr(getattr(self.setup, part), field))

    @classmethod
    def check_parameter(cls, config: EmulatorConfig, name: str, value: float) -> None:
        _setup_with(config.plant, name, value)

    def _integrate(self, n_ticks: int, inputs: dict[str, float]) -> None:
        h, t0 = self.tick_s, self.t
        slave_torques = [inputs[i] for i in self.slave_inputs]
        for k in range(n_ticks):
            self.master_state = self.master.advance(self.master_state, inputs[MASTER_INPUT], self.operator, t0 + k * h, h)
            self.joint_state = self.joint.advance(self.joint_state, slave_torques, h).state

    def _values(self) -> dict[str, float]:
        state = self.joint_state
        values = {MOTOR_ANGLES[MASTER_INPUT]: self.master_state.angle, OUTPUT_ANGLE: state[2 * self.joint.n],
                  WALL_TORQUE: self.joint.wall_torque(state)}
        for i, plant_input in enumerate(self.slave_inputs):
            values[MOTOR_ANGLES[plant_input]] = state[i]
            values[GEAR_TORQUES[i]] = self.joint.mesh_torque(state, i)
        return values
