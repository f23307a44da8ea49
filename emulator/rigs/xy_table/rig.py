"""The XY table of paper 003: two feed-drive axes with stiction and Coulomb friction.

The axes are independent plants (the paper's two type-one axes); each is solved exactly from
friction event to friction event (physics.py beside this module), so one call covers any
number of ticks with the command held.
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING

from emulator.rig import TickedRig
from emulator.rigs.xy_table.physics import AxisParams, AxisState, advance

if TYPE_CHECKING:  # emulator.config finds rigs through the registry
    from emulator.config import EmulatorConfig

AXES = {"u_x": ("x", "x_m"), "u_y": ("y", "y_m")}  # plant input -> (axis, the quantity it moves)
# What a fault may change on an axis (`x.coulomb_positive`, ...): its gain K [(m/s)/PWM#], its
# time constant tau [s] (a heavier load), its friction levels [PWM#] (lubrication, wear).
AXIS_OWN = ("gain", "time_constant_s")  # the rest are its friction levels
AXIS_PARAMETERS = (*AXIS_OWN, "stiction_positive", "stiction_negative", "coulomb_positive", "coulomb_negative")


def _axis_with(params: AxisParams, field: str, value: float) -> AxisParams:
    """The axis with one value changed (ValueError if no axis can have it)."""
    if field in AXIS_OWN:
        return dataclasses.replace(params, **{field: value})
    return dataclasses.replace(params, friction=dataclasses.replace(params.friction, **{field: value}))


class XYTableRig(TickedRig):
    CHANGEABLE_PARAMETERS = tuple(f"{axis}.{field}" for axis, _ in AXES.values() for field in AXIS_PARAMETERS)

    def __init__(self, config: EmulatorConfig):
        super().__init__(config)
        self.axes = dict(config.plant.axes)  # axis name -> AxisParams (a fault may change them)
        self.states = {axis: AxisState() for axis, _ in AXES.values()}

    def _set_parameter(self, name: str, value: float) -> None:
        """From this tick on; the axis's state (moving, or held by stiction) goes on as it was."""
        axis, field = name.split(".")
        self.axes[axis] = _axis_with(self.axes[axis], field, value)

    def parameter(self, name: str) -> float:
        axis, field = name.split(".")
        params = self.axes[axis]
        return getattr(params if field in AXIS_OWN else params.friction, field)

    @classmethod
    def check_parameter(cls, config: EmulatorConfig, name: str, value: float) -> None:
        axis, field = name.split(".")
        _axis_with(config.plant.axes[axis], field, value)

    def _integrate(self, n_ticks: int, inputs: dict[str, float]) -> None:
        duration = n_ticks * self.tick_s
        for plant_input, (axis, _) in AXES.items():
            self.states[axis] = advance(self.axes[axis], self.states[axis], inputs[plant_input], duration)

    def _values(self) -> dict[str, float]:
        return {quantity: self.states[axis].position_m for axis, quantity in AXES.values()}
