"""The fine stage of paper 000: the nonlinear eqs (9)-(10) under the exponential integrator."""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING

from emulator.physics.integrator import TwoDofExponentialIntegrator
from emulator.rig import TickedRig
from emulator.rigs.fine_stage.config import check_table_1
from emulator.rigs.fine_stage.physics import FineStagePhysicsParams, FineStagePlant

if TYPE_CHECKING:  # emulator.config finds rigs through the registry
    from emulator.config import EmulatorConfig

INPUTS = ("f_x1", "f_x2", "tau_y")  # the order of the plant's input vector u, one drive each
QUANTITIES = ("x_m", "theta_y")  # what the sensors can report


class FineStageRig(TickedRig):
    CHANGEABLE_PARAMETERS = tuple(f.name for f in dataclasses.fields(FineStagePhysicsParams))

    def __init__(self, config: EmulatorConfig):
        super().__init__(config)
        self._build(config.plant.params, config.plant.actuator_heights)
        self.state: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0)  # x_g1, theta_y, dx_g1, dtheta_y

    def _build(self, params: FineStagePhysicsParams, heights: tuple[float, float]) -> None:
        self.plant = FineStagePlant(params, heights)
        A, _ = self.plant.linearised()
        # ETD2RK around the linearisation, on floats (the plant's 4 states are too few for numpy).
        self.integrator = TwoDofExponentialIntegrator(A, self.plant.accelerations_at, self.tick_s)

    def _set_parameter(self, name: str, value: float) -> None:
        """Table 1 with one value changed, from this tick on; the state goes on as it was."""
        self._build(dataclasses.replace(self.plant.params, **{name: value}), self.plant.actuation_heights)

    def parameter(self, name: str) -> float:
        return getattr(self.plant.params, name)

    @classmethod
    def check_parameter(cls, config: EmulatorConfig, name: str, value: float) -> None:
        check_table_1(dataclasses.replace(config.plant.params, **{name: value}))

    def _integrate(self, n_ticks: int, inputs: dict[str, float]) -> None:
        u = [inputs[name] for name in INPUTS]
        self.state = self.integrator.advance(self.state, u, n_ticks)

    def _values(self) -> dict[str, float]:
        x_m, theta_y = self.plant.output_values(self.state)
        return {"x_m": x_m, "theta_y": theta_y}
