"""The emulated rigs: each is its plant and its drives, advanced in simulated time.

`build_rig` picks the rig class for a config's `rig` kind; the kinds, with the plant inputs
their drives may drive and the quantities their sensors may report, are in emulator.config.
"""

from __future__ import annotations

from emulator.config import EmulatorConfig
from emulator.rigs.base import PlantSample, TickedRig
from emulator.rigs.fine_stage import FineStageRig
from emulator.rigs.xy_table import XYTableRig

RIG_CLASSES: dict[str, type[TickedRig]] = {"fine_stage": FineStageRig, "xy_table": XYTableRig}

__all__ = ["PlantSample", "TickedRig", "build_rig"]


def build_rig(config: EmulatorConfig) -> TickedRig:
    return RIG_CLASSES[config.rig](config)
