"""The registry of controller-side rigs: the one place on the controller's side that names them.

Each rig is a folder here (its config, law, model, analysis, the jobs it offers) whose package
exports `RIG`, a `controller.rig.ControllerRig`. The spine finds a rig only through this module;
a rig imports the spine, never another rig.
"""

from __future__ import annotations

from pathlib import Path

from canwire.config import load_toml
from controller.rig import ControllerRig
from controller.rigs import backlash_pair, dual_stage, fine_stage, xy_table

RIGS: dict[str, ControllerRig] = {"fine_stage": fine_stage.RIG, "xy_table": xy_table.RIG, "backlash_pair": backlash_pair.RIG,
                               "dual_stage": dual_stage.RIG}
DEFAULT_RIG = "fine_stage"  # a controller config without a `rig` key is the fine stage's


def config_rig(path: str | Path) -> str:
    """Which rig a controller config (or one that extends it) is for: its `rig`, else DEFAULT_RIG."""
    return load_toml(path).choice("rig", tuple(RIGS), DEFAULT_RIG)
