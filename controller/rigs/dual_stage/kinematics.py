"""The controller's kinematic model of the dual stage (paper 002, eqs (2)-(6)).

What the controller knows of the mechanism: its nominal dimensions, from which it computes the
carriage heights for a pose (the coarse side's inverse kinematics, fine actuators at rest) and
how each piezo moves the pose there (J_f, what the fine controller is scheduled on). It
is written from the paper's equations, independently of the emulator's mechanism, which may
differ from it as a machine differs from its drawing.

Coordinates from the home pose (SI): pose (x, y, alpha); carriages r = Y_c; fine q = X_f.
Fine actuator 2 is mirrored (the sign of the paper's J_p row 2) and link 3's carriage joint has
its own offset R3' (the README's kinematics section says why).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class NominalGeometry:
    R1: float
    R3: float
    R3_tilt: float
    L: float

    def _links(self, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Each link's horizontal and vertical extent at `pose` with the fine actuators at rest."""
        x, y, alpha = pose
        horizontal = np.array([x - self.R1 + self.R3, x + self.R1 - self.R3, self.R3_tilt - self.R1 * math.cos(alpha)])
        reach = self.L**2 - horizontal**2 - np.array([0.0, 0.0, x**2])
        if np.any(reach <= 0.0):
            raise ValueError(f"pose {pose} is out of the links' reach")
        return horizontal, np.sqrt(reach)

    def carriage_heights(self, pose: np.ndarray) -> np.ndarray:
        """Inverse kinematics: Y_c for `pose`, from home (where every link has its home height)."""
        home_vertical = self._links(np.zeros(3))[1]
        vertical = self._links(np.asarray(pose, dtype=float))[1]
        lever = np.array([0.0, 0.0, self.R1 * math.sin(pose[2])])
        return pose[1] + lever + home_vertical - vertical

    def fine_jacobian(self, pose: np.ndarray) -> np.ndarray:
        """J_f = J_p^-1 J_q of eq (6) at `pose`: pose per metre of each piezo's extension."""
        x, _, alpha = pose
        (a1, a2, a3), (b1, b2, b3) = self._links(np.asarray(pose, dtype=float))
        J_p = np.array([[a1, b1, 0.0], [a2, b2, 0.0],
                        [x, b3, self.R1 * (b3 * math.cos(alpha) + a3 * math.sin(alpha))]])
        return np.linalg.solve(J_p, np.diag([a1, -a2, a3]))

    def schedule(self, pose: np.ndarray) -> np.ndarray:
        """N(pose) = J_f(pose)^-1 J_f(home): what turns the voltages the home design asks for into
        those that move the pose the same way at `pose`. The stacks' dynamics do not depend on
        the pose (the links are massless), only J_f does, so with N on the controller's output the
        loop at any pose is the loop at home, as far as the kinematics are the machine's."""
        return np.linalg.solve(self.fine_jacobian(pose), self._home_jacobian)

    @functools.cached_property
    def _home_jacobian(self) -> np.ndarray:
        return self.fine_jacobian(np.zeros(3))
