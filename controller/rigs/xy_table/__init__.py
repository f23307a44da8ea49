"""The XY table of paper 003: P servo, friction compensation and Koren-Lo cross-coupling."""

from __future__ import annotations

from controller.rig import ControllerRig
from controller.rigs.xy_table import fidelity  # noqa: F401  (registers the rig's model check)
from controller.rigs.xy_table.identification import IDENTIFICATION
from controller.rigs.xy_table.jobs import JOBS, hold, load_config

RIG = ControllerRig("xy_table", "XY table (paper 003)", load_config, JOBS, hold, IDENTIFICATION)
