"""The dual stage of paper 002: coarse PI through the kinematics, gain-scheduled H-infinity fine control, a supervisor."""

from __future__ import annotations

from controller.rig import ControllerRig
from controller.rigs.dual_stage import fidelity  # noqa: F401  (registers the rig's model check)
from controller.rigs.dual_stage.identification import IDENTIFICATION
from controller.rigs.dual_stage.jobs import JOBS, hold, load_config

RIG = ControllerRig("dual_stage", "dual stage (paper 002)", load_config, JOBS, hold, IDENTIFICATION)
