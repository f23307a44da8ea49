"""The fine stage of paper 000: two x VCMs and a pitch actuator on the nonlinear eqs (9)-(10)."""

from __future__ import annotations

from emulator.rig import RigKind
from emulator.rigs.fine_stage.config import load_fine_stage_setup
from emulator.rigs.fine_stage.rig import INPUTS, QUANTITIES, FineStageRig

RIG = RigKind(INPUTS, QUANTITIES, load_fine_stage_setup, FineStageRig, config_keys=("plant", "geometry"))
