"""The XY table of paper 003: two ball-screw feed axes with stiction and Coulomb friction."""

from __future__ import annotations

from emulator.rig import RigKind
from emulator.rigs.xy_table.config import load_xy_table_setup
from emulator.rigs.xy_table.rig import AXES, XYTableRig

RIG = RigKind(tuple(AXES), tuple(quantity for _, quantity in AXES.values()), load_xy_table_setup, XYTableRig)
