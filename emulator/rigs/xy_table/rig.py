"""The XY table of paper 003: two feed-drive axes with stiction and Coulomb friction.

The axes are independent plants (the paper's two type-one axes); each is solved exactly from
friction event to friction event (physics.py beside this module), so one call covers any
number of ticks with the command held.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from emulator.rig import TickedRig
from emulator.rigs.xy_table.physics import AxisState, advance

if TYPE_CHECKING:  # emulator.config finds rigs through the registry
    from emulator.config import EmulatorConfig

AXES = {"u_x": ("x", "x_m"), "u_y": ("y", "y_m")}  # plant input -> (axis, the quantity it moves)


class XYTableRig(TickedRig):
    def __init__(self, config: EmulatorConfig):
        super().__init__(config)
        self.axes = config.plant.axes  # axis name -> AxisParams
        self.states = {axis: AxisState() for axis, _ in AXES.values()}

    def _integrate(self, n_ticks: int, inputs: dict[str, float]) -> None:
        duration = n_ticks * self.tick_s
        for plant_input, (axis, _) in AXES.items():
            self.states[axis] = advance(self.axes[axis], self.states[axis], inputs[plant_input], duration)

    def _values(self) -> dict[str, float]:
        return {quantity: self.states[axis].position_m for axis, quantity in AXES.values()}
