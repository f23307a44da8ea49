"""The backlash pair of paper 001: a direct-drive master held by an operator, and a joint driven
by one or two geared slave motors through gear trains with backlash.

The master (physics.py beside this module) and the slave joint (emulator/physics/backlash.py,
its mesh contacts located inside each tick) are independent plants: only the controller couples
them, through the bus. Each tick advances both with the drives' torques held. The motor
encoders are the sensors; the output angle and the gear and wall torques are ground truth for
evaluation only (no encoder sits on a real rig's output).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from emulator.physics.backlash import GearedJoint
from emulator.rig import TickedRig
from emulator.rigs.backlash_pair.physics import MasterState

if TYPE_CHECKING:  # emulator.config finds rigs through the registry
    from emulator.config import EmulatorConfig

MASTER_INPUT = "tau_master"
SLAVE_INPUTS = ("tau_slave_1", "tau_slave_2")  # the second is optional: the conventional rig has one
MOTOR_ANGLES = {MASTER_INPUT: "master_rad", "tau_slave_1": "slave_1_rad", "tau_slave_2": "slave_2_rad"}
GEAR_TORQUES = ("gear_1_torque", "gear_2_torque")  # N m each train applies to the output
OUTPUT_ANGLE, WALL_TORQUE = "output_rad", "wall_torque"
QUANTITIES = (*MOTOR_ANGLES.values(), OUTPUT_ANGLE, *GEAR_TORQUES, WALL_TORQUE)


class BacklashPairRig(TickedRig):
    def __init__(self, config: EmulatorConfig):
        super().__init__(config)
        setup = config.plant
        driven = {d.plant_input for d in config.drives}
        self.slave_inputs = tuple(i for i in SLAVE_INPUTS if i in driven)
        n = len(self.slave_inputs)
        self.joint = GearedJoint([setup.slave_rotor] * n, [setup.mesh] * n, setup.load, setup.wall)
        self.joint_state = self.joint.rest_state()
        self.master, self.operator = setup.master, setup.operator
        self.master_state = MasterState()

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
