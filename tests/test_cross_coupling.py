"""Koren-Lo cross-coupling (paper 003 eqs (6)-(11)): the contour-error estimate against the
exact circle error, the reference geometry, and the W(z) law."""

import math

import numpy as np
import pytest

from controller.laws.cross_coupling import (
    ContourPoint,
    CrossCouplingController,
    CrossCouplingGains,
    contour_point,
    estimate_contour_error,
)

RADIUS = 0.01  # m


def circle_point(phi: float, clockwise: bool) -> tuple[np.ndarray, ContourPoint]:
    """The reference on a circle about the origin at angle phi, and its geometry from derivatives."""
    s = -1.0 if clockwise else 1.0
    reference = RADIUS * np.array([math.cos(phi), math.sin(phi)])
    # d/dphi and d2/dphi2 of (r cos(s phi), r sin(s phi)) at phi' = s phi
    dx, dy = -s * RADIUS * math.sin(phi), s * RADIUS * math.cos(phi)
    ddx, ddy = -RADIUS * math.cos(phi), -RADIUS * math.sin(phi)
    return reference, contour_point(dx, dy, ddx, ddy)


def exact_offset_right_of_travel(actual: np.ndarray, clockwise: bool) -> float:
    """Eq. (12)'s |sqrt((Px-xc)^2 + (Py-yc)^2) - r|, with its sign: + to the right of travel."""
    outside = math.hypot(*actual) - RADIUS
    return -outside if clockwise else outside


def test_circle_geometry_from_derivatives():
    for phi in np.linspace(0.0, 2 * math.pi, 9):
        _, ccw = circle_point(phi, clockwise=False)
        assert ccw.radius_of_curvature_m == pytest.approx(RADIUS)
        assert math.cos(ccw.tangent_angle_rad) == pytest.approx(-math.sin(phi), abs=1e-12)
        assert math.sin(ccw.tangent_angle_rad) == pytest.approx(math.cos(phi), abs=1e-12)
        _, cw = circle_point(phi, clockwise=True)
        assert cw.radius_of_curvature_m == pytest.approx(-RADIUS)
    assert contour_point(1.0, 0.5, 0.0, 0.0).radius_of_curvature_m == math.inf
    with pytest.raises(ValueError, match="does not move"):
        contour_point(0.0, 0.0, 1.0, 1.0)


@pytest.mark.parametrize("clockwise", [False, True])
def test_estimate_is_within_5_percent_of_the_exact_circle_error(clockwise):
    """The paper: the approximation differs from the actual contour error by at most 5 %."""
    rng = np.random.default_rng(3)
    naive_worst = 0.0
    for _ in range(500):
        reference, point = circle_point(rng.uniform(0, 2 * math.pi), clockwise)
        # Servo lag along the path (up to 1 mm here) and a smaller normal error, as a servo makes.
        theta = point.tangent_angle_rad
        tangent, right = np.array([math.cos(theta), math.sin(theta)]), np.array([math.sin(theta), -math.cos(theta)])
        error = rng.uniform(0, 1e-3) * tangent + rng.uniform(-50e-6, 50e-6) * right  # E = R - P
        actual = reference - error
        exact = exact_offset_right_of_travel(actual, clockwise)
        estimate = estimate_contour_error(error[0], error[1], point).epsilon_m
        assert estimate == pytest.approx(exact, rel=0.05, abs=1e-9)
        linear_only = -error[0] * math.sin(theta) + error[1] * math.cos(theta)  # without the 1/(2 rho) terms
        naive_worst = max(naive_worst, abs(linear_only - exact) / max(abs(exact), 1e-9))
    assert naive_worst > 0.5  # the curvature terms are what makes it work with a large lag


def test_the_correction_moves_the_tool_towards_the_contour():
    gains = CrossCouplingGains(proportional=1.0, integral=0.0, derivative=0.0)
    for clockwise in (False, True):
        for phi in np.linspace(0.1, 6.2, 7):
            reference, point = circle_point(phi, clockwise)
            for error in (np.array([30e-6, -20e-6]), np.array([-40e-6, 10e-6])):
                actual = reference - error
                ux, uy = CrossCouplingController(gains, 1e-3).update(error[0], error[1], point)
                moved = actual + 1e-3 * np.array([ux, uy])  # a small step along the correction
                assert abs(math.hypot(*moved) - RADIUS) < abs(math.hypot(*actual) - RADIUS)


def test_w_of_z_is_the_papers_discrete_pid():
    period = 1e-3
    gains = CrossCouplingGains(proportional=2.0, integral=50.0, derivative=0.01)
    line = ContourPoint(tangent_angle_rad=math.pi / 2, radius_of_curvature_m=math.inf)  # along +y: eps = -E_x
    controller = CrossCouplingController(gains, period)
    epsilons = [1e-5, 1e-5, 3e-5, 0.0]
    outputs = [controller.update(-e, 0.0, line)[0] for e in epsilons]  # u_x = -C_x W eps = -W eps
    integral, previous, expected = 0.0, epsilons[0], []
    for e in epsilons:
        integral += period * e
        expected.append(-(2.0 * e + 50.0 * integral + 0.01 * (e - previous) / period))
        previous = e
    np.testing.assert_allclose(outputs, expected, rtol=1e-12)
    controller.reset()
    assert controller.update(-1e-5, 0.0, line)[0] == pytest.approx(-(2.0 * 1e-5 + 50.0 * period * 1e-5))
    assert gains.scaled(1.5).integral == pytest.approx(75.0)
    with pytest.raises(ValueError, match="period"):
        CrossCouplingController(gains, 0.0)
