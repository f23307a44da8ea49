"""The interpolator: a circle at a constant feedrate, with the geometry cross-coupling needs.

The circle starts at the table's rest position (the origin) and runs counter-clockwise about
(-r, 0), so the reference starts at the feedrate along +y (a velocity step, as a CNC's circle
without lead-in gives).
"""

from __future__ import annotations

import math
from typing import Callable

from controller.rigs.xy_table.config import ContourScenario
from controller.laws.cross_coupling import contour_point

ANGLE, RADIUS = "tangent_angle_rad", "radius_of_curvature_m"


def circle_centre(scenario: ContourScenario) -> tuple[float, float]:
    return -scenario.radius_m, 0.0


def circle_reference(scenario: ContourScenario) -> Callable[[float], dict[str, float]]:
    r, omega = scenario.radius_m, scenario.feedrate_m_s / scenario.radius_m
    xc, yc = circle_centre(scenario)

    def reference(t: float) -> dict[str, float]:
        phi = omega * min(t, scenario.duration_s)  # after its revolutions the reference waits at the end
        c, s = math.cos(phi), math.sin(phi)
        point = contour_point(-r * s, r * c, -r * c, -r * s)  # derivatives in phi
        return {"x_m": xc + r * c, "y_m": yc + r * s, ANGLE: point.tangent_angle_rad, RADIUS: point.radius_of_curvature_m}

    return reference
