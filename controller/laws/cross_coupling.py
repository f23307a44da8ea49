"""Koren and Lo's variable-gain cross-coupling controller for two-axis contouring (paper 003).

The contour error (the tool's distance from the desired contour, not from its reference point)
is estimated from the axis errors E_x = x_ref - x, E_y = y_ref - y and the reference's tangent
angle theta and radius of curvature rho, paper 003 eqs (6)-(8):

    eps = -E_x C_x + E_y C_y,    C_x = sin(theta) - E_x / (2 rho),    C_y = cos(theta) + E_y / (2 rho)

eps is the signed offset to the right of the direction of travel (outside a counter-clockwise
curve), to second order in the errors. The law W(z) of its eq. (11), a discrete PID, acts on
eps, and its output goes back to the axes along the gains:
u_x += -C_x W eps, u_y += C_y W eps, i.e. down the gradient of eps, towards the contour.
The paper's text lost the signs and the factor 2; they are Koren and Lo's (CIRP Annals 40(1),
1991), and the tests check them against the exact circle error.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class ContourPoint:
    """The reference at one instant, as the interpolator knows it."""

    tangent_angle_rad: float  # direction of travel, from the x axis
    radius_of_curvature_m: float  # signed: > 0 turning left (counter-clockwise), inf on a line


def contour_point(dx: float, dy: float, ddx: float, ddy: float) -> ContourPoint:
    """Tangent angle and signed radius of curvature of a reference (x(s), y(s)) from its
    first and second derivatives in any parameter s; eqs (9)-(10) for y(x) are the case s = x."""
    speed_sq = dx * dx + dy * dy
    if speed_sq == 0.0:
        raise ValueError("the reference does not move here: no tangent")
    cross = dx * ddy - dy * ddx
    radius = math.inf if cross == 0.0 else speed_sq**1.5 / cross
    return ContourPoint(math.atan2(dy, dx), radius)


@dataclass(frozen=True)
class ContourErrorEstimate:
    epsilon_m: float
    gain_x: float  # C_x
    gain_y: float  # C_y


def estimate_contour_error(error_x_m: float, error_y_m: float, point: ContourPoint) -> ContourErrorEstimate:
    """Eqs (6)-(8) from the axis errors (reference minus actual) at the reference `point`."""
    curvature = 1.0 / point.radius_of_curvature_m  # 0 on a straight line
    c_x = math.sin(point.tangent_angle_rad) - error_x_m * curvature / 2.0
    c_y = math.cos(point.tangent_angle_rad) + error_y_m * curvature / 2.0
    return ContourErrorEstimate(-error_x_m * c_x + error_y_m * c_y, c_x, c_y)


@dataclass(frozen=True)
class CrossCouplingGains:
    proportional: float  # W_P [command units per m]
    integral: float  # W_I [command units per m s]
    derivative: float  # W_D [command units s per m]

    def scaled(self, factor: float) -> "CrossCouplingGains":
        """All three gains times `factor` (the paper also runs them +50 %)."""
        return CrossCouplingGains(self.proportional * factor, self.integral * factor, self.derivative * factor)


class CrossCouplingController:
    """W(z) = W_P + W_I T z / (z - 1) + W_D (z - 1) / (T z) on eps, eq. (11), fed back to both axes."""

    def __init__(self, gains: CrossCouplingGains, period_s: float) -> None:
        if not period_s > 0.0:
            raise ValueError(f"period must be > 0 s, got {period_s}")
        self.gains = gains
        self.period_s = period_s
        self.reset()

    def reset(self) -> None:
        self._integral = 0.0
        self._last_epsilon: float | None = None

    def update(self, error_x_m: float, error_y_m: float, point: ContourPoint) -> tuple[float, float]:
        """The corrections (u_x, u_y) to add to the axis servos' commands this period."""
        estimate = estimate_contour_error(error_x_m, error_y_m, point)
        w = self._law(estimate.epsilon_m)
        return -estimate.gain_x * w, estimate.gain_y * w

    def _law(self, epsilon: float) -> float:
        g = self.gains
        self._integral += self.period_s * epsilon  # T z / (z - 1): the sum includes this sample
        previous = epsilon if self._last_epsilon is None else self._last_epsilon  # no kick at start
        self._last_epsilon = epsilon
        return g.proportional * epsilon + g.integral * self._integral + g.derivative * (epsilon - previous) / self.period_s
