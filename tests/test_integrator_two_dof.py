"""TwoDofExponentialIntegrator: the rig's float ETD2RK, held to ExponentialIntegrator and to exact references.

The fine-stage rig integrates with TwoDofExponentialIntegrator, the same scheme as
ExponentialIntegrator written with the full dynamics on floats. These tests give it the
checks tests/test_integrator.py gives the numpy one (DOP853 bound and second order, exact
ZOH for a linear plant, stiff or not, equilibria as fixed points) and hold the two to
each other, so that the accuracy shown there is the rig's.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from emulator.physics.integrator import ExponentialIntegrator, TwoDofExponentialIntegrator
from emulator.rigs.fine_stage.physics import FineStagePlant
from test_integrator import H, L_FX1, L_FX2, T_END, U0, X0, exact_zoh, plant, reference_run  # noqa: F401


def two_dof(plant: FineStagePlant, step_s: float = H) -> TwoDofExponentialIntegrator:
    A, _ = plant.linearised()
    return TwoDofExponentialIntegrator(A, plant.accelerations_at, step_s)


def linear_accelerations(A: np.ndarray, B: np.ndarray):
    """accelerations_at of the linear plant xdot = A x + B u."""
    def accelerations_at(u):
        bu = B[2:] @ np.asarray(u, dtype=float)

        def accelerations(q1, q2, v1, v2):
            a = A[2:] @ np.array([q1, q2, v1, v2]) + bu
            return float(a[0]), float(a[1])
        return accelerations
    return accelerations_at


def test_accelerations_are_those_of_derivatives(plant: FineStagePlant) -> None:
    rng = np.random.default_rng(3)
    for _ in range(50):
        x, u = rng.normal(size=4) * [1e-3, 0.2, 0.1, 5.0], rng.normal(size=3) * [10, 10, 50]
        F = plant.accelerations_at(u)(*x.tolist())
        np.testing.assert_array_equal(plant.derivatives(0.0, x, u)[2:], F)
        assert all(type(v) is float for v in F)


@pytest.mark.parametrize("n_steps", [1, 10, 500])
def test_agrees_with_the_numpy_integrator(plant: FineStagePlant, n_steps: int) -> None:
    # The same scheme: only rounding may differ. Large pitch, all inputs on (as in test_integrator).
    A, B = plant.linearised()
    reference = ExponentialIntegrator(A, B, plant.residual, H)
    fast = two_dof(plant)
    rng = np.random.default_rng(n_steps)
    x_ref, x_fast = X0.copy(), tuple(X0)
    for _ in range(5):
        u = U0 * rng.uniform(-2, 2, 3)
        x_ref = reference.advance(x_ref, u, n_steps)
        x_fast = fast.advance(x_fast, tuple(u), n_steps)
        scale = np.maximum(np.abs(x_ref), np.abs(X0))
        np.testing.assert_array_less(np.abs(np.array(x_fast) - x_ref) / scale, 1e-12)


def test_nonlinear_error_bound_and_second_order(plant: FineStagePlant) -> None:
    x_ref, scale = reference_run(plant, X0, U0, T_END)
    errors = []
    for step_s in (H, H / 2):
        x = two_dof(plant, step_s).advance(X0, U0, round(T_END / step_s))
        errors.append(float(np.max(np.abs(np.array(x) - x_ref) / scale)))
    assert errors[0] < 5e-7
    assert 3.0 < errors[0] / errors[1] < 5.0


def test_piecewise_constant_input_nonlinear(plant: FineStagePlant) -> None:
    integ = two_dof(plant)
    rng = np.random.default_rng(11)
    x_int, x_ref, scale = tuple(X0), X0.copy(), np.abs(X0)
    for _ in range(10):
        u = rng.uniform(-1, 1, 3) * np.array([20.0, 20.0, 100.0])
        x_int = integ.advance(x_int, u, 20)
        x_ref, seg_scale = reference_run(plant, x_ref, u, 20 * H)
        scale = np.maximum(scale, seg_scale)
    assert np.max(np.abs(np.array(x_int) - x_ref) / scale) < 1e-6


def test_equilibria_are_fixed_points_for_any_step(plant: FineStagePlant) -> None:
    p = plant.params
    f1, f2, theta = 30.0, -10.0, 0.18
    tau = (p.K_thy * theta - p.M_x2 * p.L_g2 * p.g * math.sin(theta)
           - (f1 * L_FX1 + f2 * L_FX2) * math.cos(theta))
    x_eq = ((f1 + f2) / p.K_x1, theta, 0.0, 0.0)
    for step_s in (1e-4, 1e-3, 1e-2):
        x = two_dof(plant, step_s).advance(x_eq, (f1, f2, tau), 100)
        np.testing.assert_allclose(x, x_eq, atol=1e-12)


def test_linear_plant_is_exact_zoh(plant: FineStagePlant) -> None:
    A, B = plant.linearised()
    integ = TwoDofExponentialIntegrator(A, linear_accelerations(A, B), H)
    x_exact, x_int = X0.copy(), tuple(X0)
    rng = np.random.default_rng(5)
    for _ in range(5):
        u = rng.uniform(-1, 1, 3) * np.array([20.0, 20.0, 100.0])
        x_int = integ.advance(x_int, u, 37)
        x_exact = exact_zoh(A, B, x_exact, u, 37 * H)
        np.testing.assert_allclose(x_int, x_exact, rtol=1e-12, atol=1e-12 * np.abs(x_exact).max())


def test_linear_stiff_plant_is_exact_zoh() -> None:
    """A 2-DOF oscillator pair with h lambda = -50 and a lightly damped mode: still exact."""
    A = np.array([[0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0],
                  [-1e6, 2e5, -5e5, 0.0], [3e3, -4e4, 1.0, -2.0]])
    B = np.array([[0.0, 0.0], [0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    x0, u = np.array([1e-3, -0.5, 3.0, 0.2]), np.array([2.0, -7.0])
    x = TwoDofExponentialIntegrator(A, linear_accelerations(A, B), H).advance(x0, u, 300)
    x_exact = exact_zoh(A, B, x0, u, 300 * H)
    np.testing.assert_allclose(x, x_exact, rtol=1e-12, atol=1e-12 * np.abs(x_exact).max())


def test_step_equals_advance_by_one_and_zero_steps_is_identity(plant: FineStagePlant) -> None:
    integ = two_dof(plant)
    assert integ.step(X0, U0) == integ.advance(X0, U0, 1)
    assert integ.advance(X0, U0, 0) == tuple(X0)
    assert all(type(v) is float for v in integ.advance(X0, U0, 3))


def test_rejects_what_it_cannot_integrate(plant: FineStagePlant) -> None:
    A, _ = plant.linearised()
    for bad_step in (0.0, -1e-4, float("nan")):
        with pytest.raises(ValueError):
            TwoDofExponentialIntegrator(A, plant.accelerations_at, bad_step)
    not_mechanical = A.copy()
    not_mechanical[0, 0] = -1.0  # a position row that is not a velocity
    with pytest.raises(ValueError):
        TwoDofExponentialIntegrator(not_mechanical, plant.accelerations_at, H)
    with pytest.raises(ValueError):
        TwoDofExponentialIntegrator(np.zeros((3, 3)), plant.accelerations_at, H)
    with pytest.raises(ValueError):
        two_dof(plant).advance(X0, U0, -1)
