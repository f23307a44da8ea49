"""The dual stage as one plant: three coarse axes and three piezo stacks on the mechanism.

The pose is the mechanism's forward kinematics of the carriages' heights (coarse) and the
stacks' extensions (fine), plus a constant structural coupling E of the fine actuators:

    p = FK(X_f, Y_c) + E X_f.

E is what makes the emulated machine at home the one the paper identified. Eq (10) is a
measured transfer matrix: it has terms the paper's own kinematics cannot give (V3 moves y by
161.7 although links 1 and 2 do not see the third carriage; the alpha row is not symmetric in
V1 and V2), which the paper puts down to manufacturing, assembly and calibration errors. So
the piezo dynamics are eq (10)'s common denominator, the stroke per volt makes the x row of the
kinematics at home equal to eq (10)'s, and E holds the rest: at home, small signals see exactly
eq (10); away from home the kinematic part changes with the pose (eq (6)) and E does not, which
is the "magnitude changes, phase does not" of the paper's section 4.2.1 (the stacks' dynamics do
not depend on the pose, the links being massless).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from emulator.rigs.dual_stage.kinematics import PlatformGeometry
from emulator.rigs.dual_stage.physics import BoucWen, CoarseAxis, CoarseDriveParams, PiezoParams, PiezoStack

POSE_UNITS_OF_EQ10 = np.array([1e-6, 1e-6, 1e-3])  # eq (10) read in um (x, y) and mrad (alpha) per volt


@dataclass(frozen=True)
class HomeTransferMatrix:
    """Eq (10): numerators[i][j] / (s^2 + a1 s + a0) from V_j to pose i, times a chosen unit scale."""

    numerators: np.ndarray  # 3 x 3, as printed
    a1: float  # 1/s
    a0: float  # 1/s^2
    unit_scale: float  # the printed units are lost: x, y in um and alpha in mrad per volt, times this

    def dc_gains(self) -> np.ndarray:
        """m (x, y) and rad (alpha) per volt, at zero frequency."""
        return self.unit_scale * POSE_UNITS_OF_EQ10[:, None] * self.numerators / self.a0


def piezo_params_for(home: HomeTransferMatrix, geometry: PlatformGeometry, mass: float,
                     hysteresis: BoucWen | None) -> PiezoParams:
    """The stacks of eq (10): its denominator with Table 1's mass, and the stroke per volt that
    makes the kinematic x row at home eq (10)'s."""
    J_f = home_fine_jacobian(geometry)
    return PiezoParams(mass=mass, damping=mass * home.a1, stiffness=mass * home.a0,
                       stroke_per_volt=home.dc_gains()[0, 0] / J_f[0, 0], hysteresis=hysteresis)


def structural_coupling(home: HomeTransferMatrix, geometry: PlatformGeometry, stroke_per_volt: float) -> np.ndarray:
    """E: what eq (10) has beyond the kinematics at home (pose per metre of stack extension)."""
    return home.dc_gains() / stroke_per_volt - home_fine_jacobian(geometry)


def home_fine_jacobian(geometry: PlatformGeometry) -> np.ndarray:
    zero = np.zeros(3)
    return geometry.actuator_jacobians(zero, zero, zero)[0]


class DualStagePlant:
    def __init__(self, geometry: PlatformGeometry, piezo: PiezoParams, coarse: list[CoarseDriveParams],
                 coupling: np.ndarray, tick_s: float) -> None:
        self.geometry = geometry
        self.coupling = coupling
        self.stacks = [PiezoStack(piezo, tick_s) for _ in range(3)]
        self.axes = [CoarseAxis(params, tick_s) for params in coarse]
        self._pose = np.zeros(3)

    def advance(self, n_ticks: int) -> None:
        for stack in self.stacks:
            stack.advance(n_ticks)
        for axis in self.axes:
            axis.advance(n_ticks)

    def fine_positions(self) -> np.ndarray:
        return np.array([s.position for s in self.stacks])

    def coarse_positions(self) -> np.ndarray:
        return np.array([a.carriage for a in self.axes])

    def pose(self) -> np.ndarray:
        """(x, y, alpha) now, in m and rad (Newton from the last pose: a few steps)."""
        q = self.fine_positions()
        self._pose = self.geometry.forward(q, self.coarse_positions(), guess=self._pose)
        return self._pose + self.coupling @ q
