"""The backlash pair of paper 001: a master held by an operator, a joint on two geared slave motors."""

from __future__ import annotations

from emulator.rig import RigKind
from emulator.rigs.backlash_pair.config import load_backlash_pair_setup
from emulator.rigs.backlash_pair.rig import GEAR_TORQUES, MASTER_INPUT, MOTOR_ANGLES, QUANTITIES, SLAVE_INPUTS, BacklashPairRig

RIG = RigKind((MASTER_INPUT, *SLAVE_INPUTS), QUANTITIES, load_backlash_pair_setup, BacklashPairRig,
              optional_inputs={SLAVE_INPUTS[1]: (MOTOR_ANGLES[SLAVE_INPUTS[1]], GEAR_TORQUES[1])},
              config_keys=("plant", "environment"))
