"""The dual stage's parallel mechanism (paper 002, section 3): constraints, kinematics, Jacobians.

Three links of one length L join the end-effector to three carriages. Each carriage is moved
vertically by a coarse ball-screw actuator (Y_ci) and horizontally by a fine piezo actuator
(X_fi): the two act at right angles. Links 1 and 2 lie in the x-y plane, on either side of the
end-effector; link 3, the parallelogram link, lies in the plane across it and reaches a lever of
radius R1 that turns with the tilt alpha about the x axis. The constraints ||P_i - B_i|| = L
are eqs (2)-(4):

    g1 = (x - R1 + R3 - X_f1)^2 + (y - Y_c1 + h)^2 - L^2
    g2 = (x + R1 - R3 + X_f2)^2 + (y - Y_c2 + h)^2 - L^2
    g3 = (-R1 cos a + R3' - X_f3)^2 + x^2 + (R1 sin a + y - Y_c3 + h3)^2 - L^2

with every coordinate measured from the home pose (x = y = alpha = 0 with all actuators at
zero), so each carriage sits h = sqrt(L^2 - (R3 - R1)^2) (h3 with R3') below its joint at home.
Three choices where the extraction is ambiguous: fine actuator 2 is mirrored (+X_f2, as the
paper's J_p row 2 has it, not eq (3)'s -X_f2: only then do x and y respond to the piezos as
eq (10) says, x to V1 - V2 and y to V1 + V2); eq (4)'s Y_f3 is read as Y_c3 (the third
carriage's height); and link 3's carriage has its own offset R3' (the paper's eq (4) prints R3
again, but with links 1 and 2's R3 the lever meets a singular pose, link 3 square to the lever,
near alpha = -35 deg, inside the +-50 deg the paper's photos show).

Differentiating, J_p dp = J_q dq + J_r dr (eq (5)), so dp = J_f dq + J_c dr with
J_f = J_p^-1 J_q and J_c = J_p^-1 J_r (eq (6)); p = (x, y, alpha), q = X_f, r = Y_c. SI units.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

NEWTON_TOLERANCE_M = 1e-13  # far below the scales' resolution (1 nm)
NEWTON_MAX_STEPS = 20


class KinematicsError(ValueError):
    """A pose or an actuator position the mechanism cannot take."""


@dataclass(frozen=True)
class PlatformGeometry:
    """The mechanism's dimensions (m). Lost in the extraction: chosen, see rigs/dual_stage/plant.toml."""

    R1: float  # radius of the end-effector's joints (links 1, 2) and of link 3's lever
    R3: float  # radius of links 1 and 2's carriage joints at home
    R3_tilt: float  # R3': link 3's carriage joint at home, across the end-effector
    L: float  # every link's length

    def __post_init__(self) -> None:
        for name in ("R3", "R3_tilt"):
            if not (0 < self.R1 < getattr(self, name) < self.R1 + self.L):
                raise KinematicsError(f"geometry needs 0 < R1 < {name} < R1 + L, got R1={self.R1}, "
                                      f"{name}={getattr(self, name)}, L={self.L}")

    @property
    def h(self) -> float:
        """How far carriages 1 and 2 sit below their joints at home."""
        return math.sqrt(self.L**2 - (self.R3 - self.R1) ** 2)

    @property
    def h3(self) -> float:
        """How far carriage 3 sits below its joint at home."""
        return math.sqrt(self.L**2 - (self.R3_tilt - self.R1) ** 2)

    # ---- the links' components (the terms the constraints square) -------------------------

    def _legs(self, p: np.ndarray, q: np.ndarray, r: np.ndarray) -> tuple[float, ...]:
        x, y, alpha = p
        a1 = x - self.R1 + self.R3 - q[0]
        b1 = y - r[0] + self.h
        a2 = x + self.R1 - self.R3 + q[1]
        b2 = y - r[1] + self.h
        a3 = -self.R1 * math.cos(alpha) + self.R3_tilt - q[2]
        b3 = self.R1 * math.sin(alpha) + y - r[2] + self.h3
        return a1, b1, a2, b2, a3, b3

    def constraints(self, p: np.ndarray, q: np.ndarray, r: np.ndarray) -> np.ndarray:
        """g(p, q, r): zero where the links have length L."""
        a1, b1, a2, b2, a3, b3 = self._legs(p, q, r)
        return np.array([a1**2 + b1**2, a2**2 + b2**2, a3**2 + p[0] ** 2 + b3**2]) - self.L**2

    def jacobians(self, p: np.ndarray, q: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(J_p, J_q, J_r) of eq (5): half the constraints' derivatives, J_q and J_r with the sign
        that puts them on the right-hand side."""
        a1, b1, a2, b2, a3, b3 = self._legs(p, q, r)
        x, _, alpha = p
        J_p = np.array([
            [a1, b1, 0.0],
            [a2, b2, 0.0],
            [x, b3, self.R1 * (b3 * math.cos(alpha) + a3 * math.sin(alpha))],
        ])
        return J_p, np.diag([a1, -a2, a3]), np.diag([b1, b2, b3])

    def actuator_jacobians(self, p: np.ndarray, q: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(J_f, J_c) of eq (6): how the pose moves with the fine and with the coarse actuators."""
        J_p, J_q, J_r = self.jacobians(p, q, r)
        return np.linalg.solve(J_p, J_q), np.linalg.solve(J_p, J_r)

    # ---- kinematics ----------------------------------------------------------------------

    def forward(self, q: np.ndarray, r: np.ndarray, guess: np.ndarray | None = None) -> np.ndarray:
        """The pose of the actuators' positions: Newton on g from `guess` (the last pose)."""
        p = np.zeros(3) if guess is None else np.array(guess, dtype=float)
        for _ in range(NEWTON_MAX_STEPS):
            J_p, _, _ = self.jacobians(p, q, r)
            step = np.linalg.solve(2.0 * J_p, self.constraints(p, q, r))
            p -= step
            if np.max(np.abs(step)) < NEWTON_TOLERANCE_M:
                return p
        raise KinematicsError(f"no pose for fine {q} and coarse {r} m (Newton did not converge)")

    def coarse_for(self, p: np.ndarray, q: np.ndarray) -> np.ndarray:
        """Inverse kinematics: the carriage heights that put the end-effector at pose p with the
        fine actuators at q (each constraint solved for its carriage, below its joint)."""
        x, y, alpha = p
        a1 = x - self.R1 + self.R3 - q[0]
        a2 = x + self.R1 - self.R3 + q[1]
        a3 = -self.R1 * math.cos(alpha) + self.R3_tilt - q[2]
        reach = np.array([self.L**2 - a1**2, self.L**2 - a2**2, self.L**2 - a3**2 - x**2])
        if np.any(reach <= 0.0):
            raise KinematicsError(f"pose {p} is out of the links' reach")
        lift = np.array([y + self.h, y + self.h, y + self.R1 * math.sin(alpha) + self.h3])
        return lift - np.sqrt(reach)
