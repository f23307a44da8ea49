"""The registry of emulated rigs: the one place on the emulator's side that names them.

Each rig is a folder here (its physics, its rig class over the shared `TickedRig`, the part of
the config it reads) whose package exports `RIG`, a `RigKind`. The spine (config, service, cli)
finds a rig only through `RIGS`; a rig imports the spine, never another rig.
"""

from __future__ import annotations

from emulator.rig import RigKind
from emulator.rigs import backlash_pair, dual_stage, fine_stage, xy_table

RIGS: dict[str, RigKind] = {"fine_stage": fine_stage.RIG, "xy_table": xy_table.RIG, "backlash_pair": backlash_pair.RIG,
                          "dual_stage": dual_stage.RIG}
