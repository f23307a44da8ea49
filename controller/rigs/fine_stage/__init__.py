"""The fine stage of paper 000: PID by pole assignment, thrust distribution or precompensator."""

from __future__ import annotations

from controller.rig import ControllerRig
from controller.rigs.fine_stage import fidelity  # noqa: F401  (registers the rig's model check)
from controller.rigs.fine_stage.cli import main
from controller.rigs.fine_stage.identification import IDENTIFICATION

RIG = ControllerRig("fine_stage", "fine stage (paper 000)", main, IDENTIFICATION)
