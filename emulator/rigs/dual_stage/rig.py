"""The dual stage of paper 002: three coarse axes and three piezo stacks on a parallel mechanism.

Six drive nodes: three coarse servo drives in cyclic synchronous position mode (their setpoint
is the carriage's target height; their feedback reports the motor encoder) and three piezo
amplifiers (their setpoint is the voltage about the stack's bias). Three scales on the
end-effector measure x, y and alpha. A coarse drive that is not enabled holds its carriage
(a ball screw does not back-drive); a disabled amplifier puts its stack back at the bias.
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING

from emulator.drives.cia402 import DriveState
from emulator.rig import TickedRig
from emulator.rigs.dual_stage.plant import DualStagePlant

if TYPE_CHECKING:  # emulator.config finds rigs through the registry
    from emulator.config import EmulatorConfig

COARSE_INPUTS = ("coarse_1", "coarse_2", "coarse_3")  # carriage target heights, m
FINE_INPUTS = ("piezo_1", "piezo_2", "piezo_3")  # amplifier voltages about the bias, V
QUANTITIES = ("x", "y", "alpha")
# What a fault may change, on all three stacks or all three coarse axes alike: a stack's mass,
# damping, stiffness (a preload lost, a crack) or stroke per volt (depolarisation); a ball
# screw's play (wear).
PIEZO_PARAMETERS = ("mass", "damping", "stiffness", "stroke_per_volt")
COARSE_PARAMETERS = ("play",)


def _check(name: str, value: float) -> None:
    if not (value >= 0.0 if name == "coarse.play" else value > 0.0):
        raise ValueError(f"{name} must be {'at least 0' if name == 'coarse.play' else 'positive'}, got {value!r}")


class DualStageRig(TickedRig):
    CHANGEABLE_PARAMETERS = (*(f"piezo.{p}" for p in PIEZO_PARAMETERS), *(f"coarse.{p}" for p in COARSE_PARAMETERS))
    def __init__(self, config: EmulatorConfig):
        super().__init__(config)
        setup = config.plant
        self.plant = DualStagePlant(setup.geometry, setup.piezo, list(setup.coarse), setup.coupling, self.tick_s)
        self._drive_of = {d.plant_input: d.name for d in config.drives}
        self._axis_of_drive = {self._drive_of[i]: axis for i, axis in zip(COARSE_INPUTS, self.plant.axes)}

    def _set_parameter(self, name: str, value: float) -> None:
        """From this tick on, for all three; the stacks and carriages go on from where they are."""
        part, field = name.split(".")
        if part == "piezo":
            for stack in self.plant.stacks:
                stack.retune(dataclasses.replace(stack.params, **{field: value}))
        else:
            for axis in self.plant.axes:
                axis.params = dataclasses.replace(axis.params, **{field: value})

    def parameter(self, name: str) -> float:
        part, field = name.split(".")
        return getattr((self.plant.stacks if part == "piezo" else self.plant.axes)[0].params, field)

    @classmethod
    def check_parameter(cls, config: EmulatorConfig, name: str, value: float) -> None:
        _check(name, value)

    def _integrate(self, n_ticks: int, inputs: dict[str, float]) -> None:
        for name, axis in zip(COARSE_INPUTS, self.plant.axes):
            axis.enabled = self.drives[self._drive_of[name]].state is DriveState.OPERATION_ENABLED
            if axis.enabled:
                axis.target = inputs[name]
        for name, stack in zip(FINE_INPUTS, self.plant.stacks):
            if inputs[name] != stack.voltage:
                stack.set_voltage(inputs[name])
        self.plant.advance(n_ticks)

    def _values(self) -> dict[str, float]:
        x, y, alpha = self.plant.pose()
        return {"x": float(x), "y": float(y), "alpha": float(alpha)}

    def drive_actual(self, drive: str) -> float:
        axis = self._axis_of_drive.get(drive)
        return super().drive_actual(drive) if axis is None else axis.measured()
