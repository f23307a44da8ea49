"""The emulator's nonlinear fine-stage physics against paper 000 (Ohnishi et al. 2016).

The controller's design model (eqs (15)-(19)) and the emulator's physics (eqs (9)-(10)) are
written independently; here each checks the other.
"""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import brentq

from controller.models.fine_stage import FineStageModelParams, frequency_response
from emulator.rigs.fine_stage.physics import FineStagePhysicsParams, FineStagePlant
from emulator.physics.integrator import ExponentialIntegrator

ROOT = Path(__file__).resolve().parents[1]
PLANT_TOML = ROOT / "rigs" / "fine_stage" / "plant.toml"
# The rig's VCM heights from the CoR (the paper omits them); a in [0, 1] spans Fig. 13's range.
L_FX1, L_FX2 = 0.078, -0.021
PAPER_L_FX = (0.0, 0.033, 0.051, -0.021, 0.078)  # Figs. 13-14
STEP_S = 1e-4


@pytest.fixture(scope="module")
def table1() -> dict[str, float]:
    return tomllib.loads(PLANT_TOML.read_text())


@pytest.fixture(scope="module")
def params(table1: dict[str, float]) -> FineStagePhysicsParams:
    return FineStagePhysicsParams.from_mapping(table1)


@pytest.fixture(scope="module")
def plant(params: FineStagePhysicsParams) -> FineStagePlant:
    return FineStagePlant(params, (L_FX1, L_FX2))


@pytest.fixture(scope="module")
def design_model(table1: dict[str, float]) -> FineStageModelParams:
    return FineStageModelParams.from_mapping(table1)


def distribution_ratio(L_fx: float) -> float:
    """Invert eq (22), L_fx = a L_fx1 + (1 - a) L_fx2, for the thrust distribution ratio a."""
    return (L_fx - L_FX2) / (L_FX1 - L_FX2)


def virtual_inputs(L_fx: float) -> np.ndarray:
    """Map (f_x, tau_y) to u = (f_x1, f_x2, tau_y) by eq (21)."""
    a = distribution_ratio(L_fx)
    return np.array([[a, 0.0], [1.0 - a, 0.0], [0.0, 1.0]])


def output_jacobian(plant: FineStagePlant) -> np.ndarray:
    """C of (13)-(14), by central differences of plant.outputs at the origin."""
    eps = 1e-6
    C = np.zeros((2, 4))
    for j in range(4):
        dx = np.zeros(4)
        dx[j] = eps
        C[:, j] = (np.array(plant.outputs(dx)) - np.array(plant.outputs(-dx))) / (2 * eps)
    return C


def sine_response(integrator: ExponentialIntegrator, plant: FineStagePlant, u_dir: np.ndarray,
                  amplitude: float, f_hz: float, settle_s: float = 1.2, fit_s: float = 0.5,
                  linear_output: bool = False) -> dict[str, np.ndarray]:
    """Complex amplitudes of harmonics 1 and 3 of (x_m, theta_y) for u = u_dir A sin(w t).

    u is sampled at each step's midpoint, so the hold adds no half-step delay (the phase
    would otherwise be off by w h / 2, 0.7 deg at 40 Hz). The slowest pole decays at
    12.3 /s, so after 1.2 s the start-up transient is below 1e-6 of the response.
    """
    w = 2 * np.pi * f_hz
    n_settle, n_fit = round(settle_s / STEP_S), round(fit_s / STEP_S)
    x = np.zeros(4)
    states = np.empty((4, n_fit))
    for k in range(n_settle + n_fit):
        x = integrator.step(x, u_dir * (amplitude * np.sin(w * (k + 0.5) * STEP_S)))
        if k >= n_settle:
            states[:, k - n_settle] = x
    t = (np.arange(n_settle, n_settle + n_fit) + 1) * STEP_S
    if linear_output:
        x_m, theta = states[0] + plant.params.L_m * states[1], states[1]
    else:
        x_m, theta = plant.outputs(states)
    return {name: np.array([harmonic(t, y, w, 1), harmonic(t, y, w, 3)])
            for name, y in (("x_m", x_m), ("theta_y", theta))}


def harmonic(t: np.ndarray, y: np.ndarray, w: float, k: int) -> complex:
    """Phasor s + j c of y ~ s sin(k w t) + c cos(k w t) + offset: |G| e^{j phase} for a sine in."""
    basis = np.column_stack([np.sin(k * w * t), np.cos(k * w * t), np.ones_like(t)])
    s, c, _ = np.linalg.lstsq(basis, y, rcond=None)[0]
    return complex(s, c)


# --- parameters ---------------------------------------------------------------------------

def test_plant_toml_gives_table1(params: FineStagePhysicsParams) -> None:
    assert (params.M_x1, params.M_x2, params.J_thy) == (0.077, 5.3, 0.10)
    assert (params.L_m, params.L_g2, params.g) == (0.028, 0.051, 9.81)


def test_from_mapping_names_bad_keys(table1: dict[str, float]) -> None:
    with pytest.raises(ValueError, match="L_fx"):
        FineStagePhysicsParams.from_mapping({**table1, "L_fx": 0.0})
    reduced = {k: v for k, v in table1.items() if k != "K_thy"}
    with pytest.raises(ValueError, match="K_thy"):
        FineStagePhysicsParams.from_mapping(reduced)


def test_rig_heights_span_the_papers_actuation_points() -> None:
    for L_fx in PAPER_L_FX:
        assert 0.0 <= distribution_ratio(L_fx) <= 1.0


# --- (a), (b): the linearisation is the paper's G(s) ---------------------------------------

@pytest.mark.parametrize("L_fx", PAPER_L_FX)
def test_linearisation_reproduces_eqs_15_to_19(plant: FineStagePlant,
                                               design_model: FineStageModelParams,
                                               L_fx: float) -> None:
    A, B = plant.linearised()
    C = output_jacobian(plant)
    Bv = B @ virtual_inputs(L_fx)
    freqs = np.logspace(-1, 4, 301)
    G_paper = frequency_response(design_model, L_fx, freqs)
    for G_ref, f in zip(G_paper, freqs):
        G = C @ np.linalg.solve(2j * np.pi * f * np.eye(4) - A, Bv)
        rel = np.abs(G - G_ref) / np.abs(G_ref)
        assert rel.max() < 1e-9, (f, rel)


def test_numerical_jacobian_matches_linearised(plant: FineStagePlant) -> None:
    A, B = plant.linearised()
    x0, u0 = np.zeros(4), np.zeros(3)
    dx, du = np.array([1e-6, 1e-6, 1e-5, 1e-4]), np.full(3, 1e-3)
    J_x = np.column_stack([(plant.derivatives(0.0, x0 + e, u0) - plant.derivatives(0.0, x0 - e, u0))
                           / (2 * e[j]) for j, e in enumerate(np.diag(dx))])
    J_u = np.column_stack([(plant.derivatives(0.0, x0, u0 + e) - plant.derivatives(0.0, x0, u0 - e))
                           / (2 * e[j]) for j, e in enumerate(np.diag(du))])
    np.testing.assert_allclose(J_x, A, rtol=1e-7, atol=1e-7 * np.abs(A).max())
    np.testing.assert_allclose(J_u, B, rtol=1e-7, atol=1e-7 * np.abs(B).max())


def test_residual_is_the_odd_cubic_remainder(plant: FineStagePlant) -> None:
    """(9)-(10) are odd in (x, u) and the first neglected terms of (11)-(12) are cubic."""
    A, B = plant.linearised()
    x, u = np.array([1e-3, 0.1, 0.05, 5.0]), np.array([3.0, -2.0, 10.0])
    r = plant.residual(x, u)
    np.testing.assert_allclose(r, plant.derivatives(0.0, x, u) - A @ x - B @ u, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(plant.residual(-x, -u), -r, rtol=1e-12)
    assert r[0] == r[1] == 0.0  # kinematic rows are linear
    assert np.abs(r[2:]).min() > 1e-3  # clearly not secretly linear at 0.1 rad
    ratio = r[2:] / plant.residual(x / 10, u / 10)[2:]
    np.testing.assert_allclose(ratio, 1000.0, rtol=0.02)


def test_outputs_follow_eq_13_geometry(plant: FineStagePlant) -> None:
    x_m, theta = plant.outputs(np.array([1e-3, 0.3, 7.0, -8.0]))
    assert x_m == pytest.approx(1e-3 + 0.028 * np.sin(0.3), rel=1e-15)
    assert theta == 0.3


# --- power balance: derivatives are the Lagrangian (3)-(8) ----------------------------------

def energy_rate_balance(plant: FineStagePlant, x: np.ndarray, u: np.ndarray) -> tuple[float, float]:
    """(dE/dt along derivatives, power in minus dissipation) with E = T + U of (3)-(4)."""
    p = plant.params
    L_fx1, L_fx2 = plant.actuation_heights
    xg, th, xd, thd = x
    f1, f2, tau = u
    c, s = np.cos(th), np.sin(th)
    v2 = xd + p.L_g2 * c * thd  # dx_g2/dt, eq (2)
    grad = np.array([
        p.K_x1 * xg,
        -p.M_x2 * v2 * p.L_g2 * s * thd + p.K_thy * th - p.L_g2 * p.M_x2 * p.g * s,
        p.M_x1 * xd + p.M_x2 * v2,
        p.M_x2 * v2 * p.L_g2 * c + p.J_thy * thd,
    ])
    dE = float(grad @ plant.derivatives(0.0, x, u))
    power_in = (f1 + f2) * xd + (tau + (f1 * L_fx1 + f2 * L_fx2) * c) * thd  # from W (6)
    dissipated = p.C_x1 * xd**2 + p.C_thy * thd**2  # 2 B of (5)
    return dE, power_in - dissipated


def test_power_balance_at_large_angles(plant: FineStagePlant) -> None:
    rng = np.random.default_rng(5)
    for _ in range(50):
        x = rng.uniform(-1, 1, 4) * np.array([5e-3, 0.4, 0.5, 30.0])
        u = rng.uniform(-1, 1, 3) * np.array([50.0, 50.0, 200.0])
        dE, balance = energy_rate_balance(plant, x, u)
        assert dE == pytest.approx(balance, rel=1e-10, abs=1e-10)


# --- (c) small amplitude: the nonlinear model behaves like g11..g22 --------------------------

@pytest.fixture(scope="module")
def nonlinear_integrator(plant: FineStagePlant) -> ExponentialIntegrator:
    A, B = plant.linearised()
    return ExponentialIntegrator(A, B, plant.residual, STEP_S)


@pytest.fixture(scope="module")
def linear_integrator(plant: FineStagePlant) -> ExponentialIntegrator:
    A, B = plant.linearised()
    return ExponentialIntegrator(A, B, lambda x, u: np.zeros(4), STEP_S)


def assert_matches(measured: complex, paper: complex, rel: float = 1e-3, deg: float = 0.1) -> None:
    ratio = measured / paper
    assert abs(abs(ratio) - 1.0) < rel, (abs(ratio), paper)
    assert abs(np.degrees(np.angle(ratio))) < deg, (np.degrees(np.angle(ratio)), paper)


# Measured: amplitude within 2.7e-5 (the hold, (w h)^2 / 24 at 40 Hz), phase within 1e-6 deg;
# asserted at 0.1 % / 0.1 deg, ten times tighter than the brief's 1 % / 1 deg.
@pytest.mark.parametrize("L_fx", [0.0, 0.033, 0.051])
@pytest.mark.parametrize("f_hz", [2.0, 10.0, 40.0])
def test_small_force_sine_matches_g11_g21(plant, nonlinear_integrator, design_model,
                                          L_fx: float, f_hz: float) -> None:
    amplitude = 0.01  # N: x_m ~ 1 um, theta ~ 1e-5 rad
    h = sine_response(nonlinear_integrator, plant, virtual_inputs(L_fx)[:, 0], amplitude, f_hz)
    G = frequency_response(design_model, L_fx, np.array([f_hz]))[0]
    assert_matches(h["x_m"][0] / amplitude, G[0, 0])
    assert_matches(h["theta_y"][0] / amplitude, G[1, 0])


@pytest.mark.parametrize("f_hz", [2.0, 10.0, 40.0])
def test_small_torque_sine_matches_g12_g22(plant, nonlinear_integrator, design_model,
                                           f_hz: float) -> None:
    amplitude = 0.01  # Nm: theta ~ 1e-5 rad
    h = sine_response(nonlinear_integrator, plant, np.array([0.0, 0.0, 1.0]), amplitude, f_hz)
    G = frequency_response(design_model, 0.0, np.array([f_hz]))[0]
    assert_matches(h["x_m"][0] / amplitude, G[0, 1])
    assert_matches(h["theta_y"][0] / amplitude, G[1, 1])


# --- (d) large amplitude: the nonlinear terms are there --------------------------------------

def test_large_pitch_sine_shows_the_nonlinearity(plant, nonlinear_integrator, linear_integrator,
                                                 design_model) -> None:
    """theta ~ 0.2 rad at 10 Hz. K_thy dominates, so the effect is weak but unmistakable.

    Measured: theta 3rd harmonic 2.4e-4 of the fundamental (linear model: 7e-9, leakage),
    x_m fundamental 0.6 % below g12; at 0.02 rad they fall to 2.4e-6 and 0.006 %.
    """
    f_hz = 10.0
    G = frequency_response(design_model, 0.0, np.array([f_hz]))[0]
    tau_dir = np.array([0.0, 0.0, 1.0])
    large, small = 0.2 / abs(G[1, 1]), 0.02 / abs(G[1, 1])
    nl = sine_response(nonlinear_integrator, plant, tau_dir, large, f_hz)
    lin = sine_response(linear_integrator, plant, tau_dir, large, f_hz, linear_output=True)
    nl_small = sine_response(nonlinear_integrator, plant, tau_dir, small, f_hz)

    third = abs(nl["theta_y"][1] / nl["theta_y"][0])
    assert third > 1e-4
    assert abs(lin["theta_y"][1] / lin["theta_y"][0]) < 1e-6
    # Cubic terms: the 3rd harmonic ratio scales with amplitude squared.
    third_small = abs(nl_small["theta_y"][1] / nl_small["theta_y"][0])
    assert third / third_small == pytest.approx(100.0, rel=0.05)
    # The linear model keeps g12 exactly; the nonlinear one visibly does not.
    assert_matches(lin["x_m"][0] / large, G[0, 1], rel=1e-4, deg=0.01)
    assert abs(abs(nl["x_m"][0] / (large * G[0, 1])) - 1.0) > 3e-3


# --- (e) statics ------------------------------------------------------------------------------

def static_pitch(plant: FineStagePlant, u: np.ndarray) -> float:
    """theta of (10) at rest: K_thy th - M_x2 L_g2 g sin(th) = tau + (f1 L_fx1 + f2 L_fx2) cos(th)."""
    p = plant.params
    L_fx1, L_fx2 = plant.actuation_heights
    f1, f2, tau = u

    def torque(th: float) -> float:
        return (p.K_thy * th - p.M_x2 * p.L_g2 * p.g * np.sin(th)
                - tau - (f1 * L_fx1 + f2 * L_fx2) * np.cos(th))

    return brentq(torque, -1.0, 1.0, xtol=1e-15)


def test_small_constant_force_gives_linear_statics(plant: FineStagePlant,
                                                   nonlinear_integrator: ExponentialIntegrator) -> None:
    """g11(0), g21(0) of (15)-(16): x_g1 = f / K_x1, theta = f L_fx / (K_thy - M_x2 L_g2 g)."""
    p = plant.params
    L_fx, f = 0.033, 0.5
    u = virtual_inputs(L_fx) @ np.array([f, 0.0])
    x = nonlinear_integrator.advance(np.zeros(4), u, 25_000)  # 2.5 s, 30 time constants
    assert x[0] == pytest.approx(f / p.K_x1, rel=1e-6)
    assert x[1] == pytest.approx(f * L_fx / (p.K_thy - p.M_x2 * p.L_g2 * p.g), rel=1e-6)
    np.testing.assert_allclose(x[2:], 0.0, atol=1e-9)


def test_large_constant_input_settles_on_the_nonlinear_equilibrium(
        plant: FineStagePlant, nonlinear_integrator: ExponentialIntegrator) -> None:
    p = plant.params
    u = np.array([200.0, -100.0, 215.0])  # theta ~ 0.19 rad, x_g1 ~ 9 mm
    theta = static_pitch(plant, u)
    x_eq = np.array([(u[0] + u[1]) / p.K_x1, theta, 0.0, 0.0])
    assert theta > 0.15
    np.testing.assert_allclose(plant.derivatives(0.0, x_eq, u), 0.0, atol=1e-10)
    x = nonlinear_integrator.advance(np.zeros(4), u, 25_000)
    np.testing.assert_allclose(x[:2], x_eq[:2], rtol=1e-6)
    # The linear statics miss it: cos(theta) on the VCM torque and the gravity sine.
    A, B = plant.linearised()
    x_lin = np.linalg.solve(A, -B @ u)
    assert abs(x_lin[1] - theta) > 1e-4
