"""ExponentialIntegrator (exact ZOH linear part + ETD2RK residual) against exact references."""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.linalg import expm

from emulator.rigs.fine_stage.physics import FineStagePhysicsParams, FineStagePlant
from emulator.physics.integrator import ExponentialIntegrator

ROOT = Path(__file__).resolve().parents[1]
PLANT_TOML = ROOT / "rigs" / "fine_stage" / "plant.toml"
L_FX1, L_FX2 = 0.078, -0.021  # the rig's VCM heights from the CoR [m]
H = 1e-4  # the emulator's substep [s]

# Moderately large: 0.15 rad pitch with all three inputs on (residual ~1e-2 of the linear part).
X0 = np.array([2e-3, 0.15, 0.0, 5.0])
U0 = np.array([5.0, -3.0, 20.0])
T_END = 0.05


@pytest.fixture(scope="module")
def plant() -> FineStagePlant:
    params = FineStagePhysicsParams.from_mapping(tomllib.loads(PLANT_TOML.read_text()))
    return FineStagePlant(params, (L_FX1, L_FX2))


def zero_residual(x: np.ndarray, u: np.ndarray) -> np.ndarray:
    return np.zeros_like(x)


def exact_zoh(A: np.ndarray, B: np.ndarray, x0: np.ndarray, u: np.ndarray, duration: float) -> np.ndarray:
    """x(duration) of xdot = A x + B u for constant u, by one expm of [[A, B], [0, 0]]."""
    n, m = B.shape
    aug = np.zeros((n + m, n + m))
    aug[:n, :n], aug[:n, n:] = A, B
    return (expm(duration * aug) @ np.concatenate([x0, u]))[:n]


def reference_run(plant: FineStagePlant, x0: np.ndarray, u: np.ndarray,
                  duration: float) -> tuple[np.ndarray, np.ndarray]:
    """(x(duration), largest |x_i| along the way) by DOP853 at rtol 1e-11."""
    sol = solve_ivp(plant.derivatives, (0.0, duration), x0, args=(u,), method="DOP853",
                    rtol=1e-11, atol=1e-14)
    assert sol.success
    return sol.y[:, -1], np.abs(sol.y).max(axis=1)


def scaled_error(plant: FineStagePlant, step_s: float, x_ref: np.ndarray, scale: np.ndarray) -> float:
    """Largest error at T_END, each state relative to its largest magnitude on the way."""
    A, B = plant.linearised()
    integ = ExponentialIntegrator(A, B, plant.residual, step_s)
    x = integ.advance(X0, U0, round(T_END / step_s))
    return float(np.max(np.abs(x - x_ref) / scale))


# --- nonlinear plant against DOP853 -------------------------------------------------------

def test_nonlinear_error_bound_and_second_order(plant: FineStagePlant) -> None:
    """Measured: scaled error 1.13e-7 (h = 1e-4) and 2.83e-8 (h = 5e-5), ratio 4.000."""
    x_ref, scale = reference_run(plant, X0, U0, T_END)
    e_h, e_h2 = scaled_error(plant, H, x_ref, scale), scaled_error(plant, H / 2, x_ref, scale)
    assert e_h < 5e-7
    assert 3.0 < e_h / e_h2 < 5.0


def test_piecewise_constant_input_nonlinear(plant: FineStagePlant) -> None:
    """u redrawn every 2 ms, up to 100 Nm (theta_dot reaches 16 rad/s); measured 4.0e-7."""
    A, B = plant.linearised()
    integ = ExponentialIntegrator(A, B, plant.residual, H)
    rng = np.random.default_rng(11)
    x_int, x_ref, scale = X0.copy(), X0.copy(), np.abs(X0)
    for _ in range(10):
        u = rng.uniform(-1, 1, 3) * np.array([20.0, 20.0, 100.0])
        x_int = integ.advance(x_int, u, 20)
        x_ref, seg_scale = reference_run(plant, x_ref, u, 20 * H)
        scale = np.maximum(scale, seg_scale)
    error = np.max(np.abs(x_int - x_ref) / scale)
    assert error < 1e-6


def test_equilibria_are_fixed_points_for_any_step(plant: FineStagePlant) -> None:
    """(I - Phi) x* = Gamma u + h phi1 N(x*) holds exactly iff f(x*, u) = 0."""
    p = plant.params
    f1, f2, theta = 30.0, -10.0, 0.18
    # Choose theta and the forces; (10) at rest gives the torque that holds them there.
    tau = (p.K_thy * theta - p.M_x2 * p.L_g2 * p.g * np.sin(theta)
           - (f1 * L_FX1 + f2 * L_FX2) * np.cos(theta))
    u = np.array([f1, f2, tau])
    x_eq = np.array([(f1 + f2) / p.K_x1, theta, 0.0, 0.0])
    A, B = plant.linearised()
    for step_s in (1e-4, 1e-3, 1e-2):
        x = ExponentialIntegrator(A, B, plant.residual, step_s).advance(x_eq, u, 100)
        np.testing.assert_allclose(x, x_eq, atol=1e-12)


# --- purely linear: exact ZOH --------------------------------------------------------------

def test_zero_residual_is_exact_zoh(plant: FineStagePlant) -> None:
    A, B = plant.linearised()
    integ = ExponentialIntegrator(A, B, zero_residual, H)
    n = 500
    x = integ.advance(X0, U0, n)
    x_exact = exact_zoh(A, B, X0, U0, n * H)
    np.testing.assert_allclose(x, x_exact, rtol=1e-12, atol=1e-12 * np.abs(x_exact).max())


def test_zero_residual_exact_for_stiff_system() -> None:
    """Eigenvalues at -5e5 /s (h lambda = -50) and a lightly damped pair: still exact."""
    A = np.array([[-5e5, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, -4e4, -2.0]])
    B = np.array([[1.0, 0.0], [0.0, 0.0], [0.0, 1.0]])
    x0, u = np.array([1.0, -0.5, 3.0]), np.array([2.0, -7.0])
    x = ExponentialIntegrator(A, B, zero_residual, H).advance(x0, u, 300)
    x_exact = exact_zoh(A, B, x0, u, 300 * H)
    np.testing.assert_allclose(x, x_exact, rtol=1e-12, atol=1e-12 * np.abs(x_exact).max())


def test_piecewise_constant_input_linear_is_exact(plant: FineStagePlant) -> None:
    A, B = plant.linearised()
    integ = ExponentialIntegrator(A, B, zero_residual, H)
    segments = [(np.array([1.0, 0.0, 0.0]), 10), (np.array([0.0, -2.0, 5.0]), 37),
                (np.zeros(3), 1), (np.array([3.0, 3.0, -4.0]), 250)]
    x_int, x_exact = np.zeros(4), np.zeros(4)
    for u, n in segments:
        x_int = integ.advance(x_int, u, n)
        x_exact = exact_zoh(A, B, x_exact, u, n * H)
    np.testing.assert_allclose(x_int, x_exact, rtol=1e-12, atol=1e-12 * np.abs(x_exact).max())


def test_step_equals_advance_by_one(plant: FineStagePlant) -> None:
    A, B = plant.linearised()
    integ = ExponentialIntegrator(A, B, plant.residual, H)
    np.testing.assert_array_equal(integ.step(X0, U0), integ.advance(X0, U0, 1))
    np.testing.assert_array_equal(integ.advance(X0, U0, 0), X0)


@pytest.mark.parametrize("step_s", [0.0, -1e-4, float("nan")])
def test_rejects_bad_step(plant: FineStagePlant, step_s: float) -> None:
    A, B = plant.linearised()
    with pytest.raises(ValueError):
        ExponentialIntegrator(A, B, plant.residual, step_s)


def test_rejects_mismatched_shapes(plant: FineStagePlant) -> None:
    A, B = plant.linearised()
    with pytest.raises(ValueError):
        ExponentialIntegrator(A, B[:3], plant.residual, H)
