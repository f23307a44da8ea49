"""The backlash pair of paper 001: 4-channel bilateral control with twist control of two geared slaves."""

from __future__ import annotations

from controller.rig import ControllerRig
from controller.rigs.backlash_pair import fidelity  # noqa: F401  (registers the rig's model check)
from controller.rigs.backlash_pair.identification import IDENTIFICATION
from controller.rigs.backlash_pair.jobs import JOBS, hold, load_config

RIG = ControllerRig("backlash_pair", "backlash pair (paper 001)", load_config, JOBS, hold, IDENTIFICATION)
