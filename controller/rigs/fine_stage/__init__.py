"""The fine stage of paper 000: PID by pole assignment, thrust distribution or precompensator."""

from __future__ import annotations

from controller.rig import ControllerRig
from controller.rigs.fine_stage import fidelity  # noqa: F401  (registers the rig's model check)
from controller.rigs.fine_stage.identification import IDENTIFICATION
from controller.rigs.fine_stage.jobs import JOBS, hold, load_config

RIG = ControllerRig("fine_stage", "fine stage (paper 000)", load_config, JOBS, hold, IDENTIFICATION)
