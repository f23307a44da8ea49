"""The dual stage of paper 002: coarse ball-screw servos and piezo stacks on a 3-DOF parallel platform."""

from __future__ import annotations

from emulator.rig import RigKind
from emulator.rigs.dual_stage.config import load_dual_stage_setup
from emulator.rigs.dual_stage.rig import COARSE_INPUTS, FINE_INPUTS, QUANTITIES, DualStageRig

RIG = RigKind((*COARSE_INPUTS, *FINE_INPUTS), QUANTITIES, load_dual_stage_setup, DualStageRig,
              config_keys=("plant", "hysteresis"))
