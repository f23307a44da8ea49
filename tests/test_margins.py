"""Loop margins on the full coupled fine-stage model, sampled-data effects, MIMO stability."""

from __future__ import annotations

import json
import math
import tomllib
from pathlib import Path

import numpy as np
import pytest
from scipy import signal
from scipy.integrate import quad_vec
from scipy.linalg import expm
from scipy.optimize import brentq

from controller.analysis.margins import delayed_gain_loop_radius, discretize_with_delay, loop_margins
from controller.rigs.fine_stage.analysis import analyse_fine_stage, coupled_margins, coupled_state_space, mimo_stability, nominal_loops, nominal_margins
from controller.laws.pid import PidGains, default_pole_set, design_pid_by_pole_placement, discretize_pid
from controller.rigs.fine_stage.model import FineStageModelParams, frequency_response, nominal_theta_plant, nominal_x_plant

ROOT = Path(__file__).resolve().parents[1]
PLANT_TOML = ROOT / "rigs" / "fine_stage" / "plant.toml"
T = 1e-3
PAPER_L_FX = (0.0, 0.033, 0.051)


@pytest.fixture(scope="module")
def params() -> FineStageModelParams:
    return FineStageModelParams.from_mapping(tomllib.loads(PLANT_TOML.read_text()))


@pytest.fixture(scope="module")
def gains(params: FineStageModelParams) -> tuple[PidGains, PidGains]:
    gx = design_pid_by_pole_placement(nominal_x_plant(params)[1], default_pole_set(10.0, "x"))
    gt = design_pid_by_pole_placement(nominal_theta_plant(params)[1], default_pole_set(10.0, "theta"))
    return gx, gt


def _continuous(num: list[float], den: list[float]):
    return lambda f: np.polyval(num, 2j * math.pi * f) / np.polyval(den, 2j * math.pi * f)


# --- textbook loops ------------------------------------------------------------------


@pytest.mark.parametrize("K", [1.0, 4.0])
def test_integrator_plus_lag_phase_margin(K: float) -> None:
    """L = K / (s (s + 1)): |L(j wc)| = 1 at wc^2 = (sqrt(1 + 4 K^2) - 1) / 2, PM = 90 - atan(wc)."""
    m = loop_margins(_continuous([K], [1.0, 1.0, 0.0]), f_max_hz=100.0)
    wc = math.sqrt((math.sqrt(1 + 4 * K**2) - 1) / 2)
    assert m.phase_margin_hz == pytest.approx(wc / (2 * math.pi), rel=1e-9)
    assert m.phase_margin_deg == pytest.approx(90 - math.degrees(math.atan(wc)), abs=1e-7)
    assert m.gain_margin_db is None and m.gain_margin_hz is None  # phase never reaches -180
    if K == 1.0:
        assert m.phase_margin_deg == pytest.approx(51.827, abs=1e-3)


def test_third_order_lag_gain_and_phase_margin() -> None:
    """L = 4 / (s + 1)^3: phase -180 at w = sqrt(3) where |L| = 1/2; |L| = 1 at w^2 = 4^(2/3) - 1."""
    K = 4.0
    loop = _continuous([K], [1.0, 3.0, 3.0, 1.0])
    m = loop_margins(loop, f_max_hz=100.0)
    assert m.gain_margin_db == pytest.approx(20 * math.log10(8 / K), abs=1e-8)
    assert m.gain_margin_hz == pytest.approx(math.sqrt(3) / (2 * math.pi), rel=1e-9)
    wc = math.sqrt(K ** (2 / 3) - 1)
    assert m.phase_margin_hz == pytest.approx(wc / (2 * math.pi), rel=1e-9)
    assert m.phase_margin_deg == pytest.approx(180 - 3 * math.degrees(math.atan(wc)), abs=1e-7)
    # |S| peak and T bandwidth against brute force on a much finer grid
    f = np.linspace(0.01, 2.0, 400_001)
    L = loop(f)
    S, Tm = np.abs(1 / (1 + L)), np.abs(L / (1 + L))
    assert m.sensitivity_peak_db == pytest.approx(20 * math.log10(S.max()), abs=1e-6)
    assert m.sensitivity_peak_hz == pytest.approx(f[np.argmax(S)], abs=1e-4)
    # T(0) = 0.8 here, so the first |T| < 1/sqrt(2) is past its resonance
    assert m.bandwidth_hz == pytest.approx(f[np.argmax(Tm < 1 / math.sqrt(2))], abs=1e-4)


def test_unstable_loop_has_negative_margins() -> None:
    """L = 20 / (s + 1)^3 is closed-loop unstable (gain above 8)."""
    m = loop_margins(_continuous([20.0], [1.0, 3.0, 3.0, 1.0]), f_max_hz=100.0)
    assert m.gain_margin_db == pytest.approx(20 * math.log10(8 / 20), abs=1e-8)
    assert m.phase_margin_deg < 0


# --- sampled-data model ------------------------------------------------------------------


@pytest.mark.parametrize("loop_index", [0, 1])
def test_zoh_approximation_matches_exact_discrete_loop(
    params: FineStageModelParams, gains: tuple[PidGains, PidGains], loop_index: int
) -> None:
    """C(z) ZOH(jw) P(jw) against C(z) P_zoh(z) (exact at the samples): same margins."""
    den = (nominal_x_plant(params)[1], nominal_theta_plant(params)[1])[loop_index]
    g = gains[loop_index]
    num_p, den_p, _ = signal.cont2discrete(([1.0], den), T, method="zoh")
    num_c, den_c = discretize_pid(g, T)

    def exact(f: np.ndarray) -> np.ndarray:
        z = np.exp(2j * math.pi * f * T)
        controller = np.polyval(num_c, z) / np.polyval(den_c, z)
        return controller * np.polyval(np.ravel(num_p), z) / np.polyval(den_p, z)

    ref = loop_margins(exact, 0.5 / T)
    got = loop_margins(nominal_loops(params, g, g, T, 0.0)[loop_index], 0.5 / T)
    assert got.gain_margin_db == pytest.approx(ref.gain_margin_db, abs=0.1)
    assert got.phase_margin_deg == pytest.approx(ref.phase_margin_deg, abs=0.1)
    assert got.sensitivity_peak_db == pytest.approx(ref.sensitivity_peak_db, abs=0.01)


def test_delay_costs_phase_margin(params: FineStageModelParams, gains: tuple[PidGains, PidGains]) -> None:
    short = nominal_margins(params, *gains, T, 0.3e-3)
    long = nominal_margins(params, *gains, T, 1e-3)
    for a, b in ((short.x, long.x), (short.theta, long.theta)):
        assert b.phase_margin_hz == pytest.approx(a.phase_margin_hz, rel=1e-6)  # the gain is untouched
        lost = a.phase_margin_deg - b.phase_margin_deg
        assert lost == pytest.approx(0.7e-3 * 360 * a.phase_margin_hz, rel=1e-6)


def test_documented_bandwidths(params: FineStageModelParams, gains: tuple[PidGains, PidGains]) -> None:
    """The -3 dB bandwidths of T quoted in controller/laws/pid.py (continuous, nominal)."""
    cases = (
        (gains[0], nominal_x_plant(params)[1], 9.6, 9.8),
        (gains[1], nominal_theta_plant(params)[1], 4.3, 4.5),
    )
    for g, den, lo, hi in cases:
        num, cden = g.tf()
        m = loop_margins(_continuous(list(num), list(np.polymul(cden, den))), 500.0)
        assert lo < m.bandwidth_hz < hi


# --- state space --------------------------------------------------------------------


@pytest.mark.parametrize("L_fx", [-0.021, 0.0, 0.033, 0.051, 0.078])
def test_state_space_realisation_is_the_model(params: FineStageModelParams, L_fx: float) -> None:
    A, B, C = coupled_state_space(params, L_fx)
    assert A.shape == (4, 4) and B.shape == (4, 2) and C.shape == (2, 4)  # minimal: McMillan degree 4
    f = np.logspace(-1, 3, 60)
    H = np.array([C @ np.linalg.solve(2j * math.pi * fk * np.eye(4) - A, B) for fk in f])
    np.testing.assert_allclose(H, frequency_response(params, L_fx, f), rtol=1e-9, atol=0)


def test_delayed_discretisation(params: FineStageModelParams) -> None:
    A, B, C = coupled_state_space(params, 0.0)
    Ad_ref, Bd_ref, *_ = signal.cont2discrete((A, B, C, np.zeros((2, 2))), T, method="zoh")
    Ad, late, early, n = discretize_with_delay(A, B, T, 0.0)
    np.testing.assert_allclose(Ad, Ad_ref, rtol=1e-12)
    np.testing.assert_allclose(late, Bd_ref, rtol=1e-12)
    assert n == 0 and not early.any()
    _, late, early, n = discretize_with_delay(A, B, T, 2 * T)
    assert n == 2 and not early.any()
    np.testing.assert_allclose(late, Bd_ref, rtol=1e-12)
    d = 0.3e-3
    Ad, late, early, n = discretize_with_delay(A, B, T, T + d)
    assert n == 1
    np.testing.assert_allclose(late + early, Bd_ref, rtol=1e-9)  # a constant input sees no delay
    gamma = lambda h: quad_vec(lambda s: expm(A * s) @ B, 0.0, h, epsabs=0, epsrel=1e-12)[0]  # noqa: E731
    np.testing.assert_allclose(late, gamma(T - d), rtol=1e-9)
    np.testing.assert_allclose(early, expm(A * (T - d)) @ gamma(d), rtol=1e-9)


# --- the fine stage ----------------------------------------------------------------------


@pytest.mark.parametrize("L_fx", PAPER_L_FX)
def test_full_coupled_margins_are_positive_and_the_loop_stable(
    params: FineStageModelParams, gains: tuple[PidGains, PidGains], L_fx: float
) -> None:
    an = analyse_fine_stage(params, L_fx, *gains, T, 0.3e-3)
    for m in (an.coupled.x, an.coupled.theta, an.nominal.x, an.nominal.theta):
        assert m.gain_margin_db is not None and 6.0 < m.gain_margin_db < math.inf
        assert m.phase_margin_deg is not None and 30.0 < m.phase_margin_deg < 180.0
        assert 0.0 < m.sensitivity_peak_db < 6.0
        assert m.bandwidth_hz is not None and 0.0 < m.bandwidth_hz < 0.5 / T
    assert an.mimo.stable and an.mimo.spectral_radius < 1.0


def test_coupling_changes_the_loops_but_not_the_nominal(
    params: FineStageModelParams, gains: tuple[PidGains, PidGains]
) -> None:
    at = {L: analyse_fine_stage(params, L, *gains, T, 0.3e-3) for L in PAPER_L_FX}
    assert at[0.0].nominal == at[0.051].nominal
    assert at[0.0].coupled.x.phase_margin_deg != pytest.approx(at[0.051].coupled.x.phase_margin_deg, abs=0.5)
    assert at[0.0].coupled.x.phase_margin_deg != pytest.approx(at[0.0].nominal.x.phase_margin_deg, abs=0.5)


def test_large_delay_destabilises_and_agrees_with_the_phase_margin(
    params: FineStageModelParams, gains: tuple[PidGains, PidGains]
) -> None:
    assert not mimo_stability(params, 0.0, *gains, T, 10e-3).stable
    assert mimo_stability(params, 0.0, *gains, T, 10e-3).spectral_radius > 1.0
    # the delay where the MIMO loop goes unstable vs the one the loop-at-a-time PM predicts
    d_crit = brentq(lambda D: mimo_stability(params, 0.0, *gains, T, D).spectral_radius - 1.0, 1e-3, 10e-3)
    m = coupled_margins(params, 0.0, *gains, T, 1e-3)
    predicted = 1e-3 + min(
        lm.phase_margin_deg / 360.0 / lm.phase_margin_hz for lm in (m.x, m.theta)
    )
    assert d_crit == pytest.approx(predicted, rel=0.1)


@pytest.mark.parametrize(("L_phys", "k21"), [(0.0285, -0.0285), (0.0285, 0.0225), (-0.021, 0.054)])
def test_precompensator_is_an_actuation_point_shift_for_the_margins(
    params: FineStageModelParams, gains: tuple[PidGains, PidGains], L_phys: float, k21: float
) -> None:
    with_k = analyse_fine_stage(params, L_phys, *gains, T, 0.3e-3, k21=k21)
    shifted = analyse_fine_stage(params, L_phys + k21, *gains, T, 0.3e-3)
    for a, b in ((with_k.coupled.x, shifted.coupled.x), (with_k.coupled.theta, shifted.coupled.theta)):
        for key, value in a.to_dict().items():
            assert value == pytest.approx(b.to_dict()[key], rel=1e-6), key
    assert with_k.mimo.spectral_radius == pytest.approx(shifted.mimo.spectral_radius, rel=1e-9)


def test_results_serialise_to_json(params: FineStageModelParams, gains: tuple[PidGains, PidGains]) -> None:
    an = analyse_fine_stage(params, 0.033, *gains, T, 1e-3)
    data = json.loads(an.to_json())
    assert data["coupled"]["theta"]["phase_margin_deg"] == pytest.approx(an.coupled.theta.phase_margin_deg)
    assert data["mimo"]["stable"] is True
    textbook = loop_margins(_continuous([1.0], [1.0, 1.0, 0.0]), 100.0)
    assert json.loads(json.dumps(textbook.to_dict()))["gain_margin_db"] is None
    assert all(isinstance(v, (float, type(None))) for v in textbook.to_dict().values())


# ---- a delayed gain loop, and the rigs' refusal of unstable designs --------------------------------


@pytest.mark.parametrize("delay_periods", [0, 1])
def test_delayed_gain_loop_radius_matches_the_integrator_by_hand(delay_periods: int) -> None:
    """y' = K u under u = -g y, sampled at T: with no delay y[k+1] = (1 - gKT) y[k], radius
    |1 - gKT|; with one period, z^2 - z + gKT = 0, stable iff gKT < 1."""
    A, B, C, T, K = np.zeros((1, 1)), np.ones((1, 1)), np.ones((1, 1)), 0.001, 2.0
    for gKT in (0.3, 0.9, 1.1, 1.9, 2.1):
        radius = delayed_gain_loop_radius(A, B * K, C, gKT / (K * T), T, delay_periods * T)
        expected = abs(1 - gKT) if delay_periods == 0 else float(np.max(np.abs(np.roots([1.0, -1.0, gKT]))))
        assert radius == pytest.approx(expected, rel=1e-9), gKT


def test_the_fine_stage_refuses_a_pid_design_its_analysis_finds_unstable(tmp_path) -> None:
    """The 1 kHz design at 50 Hz (radius 2.5), and the 50 Hz rig's earlier theta_y loop at
    2.5 Hz (radius 1.015: its 20 s step diverged), are refused at start; the shipped configs load."""
    from canwire.config import ConfigError
    from controller.rigs.fine_stage.jobs import load_config

    rigs = Path(__file__).resolve().parent.parent / "rigs"
    with pytest.raises(ConfigError, match=r"controller\.toml: loops: the PID design's closed loop is unstable .* spectral radius 2\.5"):
        load_config(str(rigs / "fine_stage" / "controller.toml"), 0.02)
    slow = tmp_path / "controller.toml"
    slow.write_text(f'extends = "{rigs / "fine_stage_50hz" / "controller.toml"}"\n'
                    "[loops.theta_y]\nbandwidth_hz = 2.5\ndamping = 0.7\nreal_pole_ratio = 4.0\n")
    with pytest.raises(ConfigError, match=r"spectral radius 1\.01"):
        load_config(str(slow), None)
    for name in ("fine_stage", "fine_stage_50hz", "fine_stage_variant"):
        load_config(str(rigs / name / "controller.toml"), None)


def test_the_xy_table_refuses_a_servo_its_analysis_finds_unstable(tmp_path) -> None:
    from canwire.config import ConfigError
    from controller.rigs.xy_table.jobs import load_config

    rig = Path(__file__).resolve().parent.parent / "rigs" / "xy_table"
    load_config(str(rig / "controller.toml"), None)
    light = tmp_path / "controller.toml"
    light.write_text(f'extends = "{rig / "controller.toml"}"\n[servo]\ndamping = 0.05\n')
    with pytest.raises(ConfigError, match=r"servo\.damping: the x axis's P servo .* unstable .* spectral radius 1\.0"):
        load_config(str(light), None)


def _ideal_differential_radius(kp: float, kv: float, window: int, period: float, delay: float) -> float:
    """The differential mode as the design assumes it, by hand: each side an ideal double
    integrator theta'' = a (perfect acceleration control), a = -(Kp d + Kv (d_k - d_{k-w}) / (w T)),
    sampled with the delay; the closed loop's state (the plant, the delayed inputs, the past
    outputs) and its spectral radius."""
    Ad, B_late, B_early, n = discretize_with_delay(np.array([[0.0, 1.0], [0.0, 0.0]]), np.array([[0.0], [1.0]]),
                                                   period, delay)
    inputs, size = n + 1, 2 + n + 1 + window
    law = np.zeros(size)  # u_k from the state: y_k = x_0, y_{k-w} the last past output
    law[0], law[-1] = -(kp + kv / (window * period)), kv / (window * period)

    def input_ago(j: int) -> np.ndarray:  # the row that gives u_{k-j}
        if j == 0:
            return law
        row = np.zeros(size)
        row[2 + j - 1] = 1.0
        return row

    M = np.zeros((size, size))
    M[:2, :2] = Ad
    M[:2] += np.outer(B_late[:, 0], input_ago(n)) + np.outer(B_early[:, 0], input_ago(n + 1))
    M[2] = law
    for j in range(1, inputs):
        M[2 + j, 2 + j - 1] = 1.0
    M[2 + inputs, 0] = 1.0
    for j in range(1, window):
        M[2 + inputs + j, 2 + inputs + j - 1] = 1.0
    return float(np.max(np.abs(np.linalg.eigvals(M))))


@pytest.mark.parametrize("controller", ["controller.toml", "controller_conventional.toml"])
def test_the_backlash_pair_refuses_a_bilateral_design_its_check_finds_unstable(tmp_path, controller) -> None:
    """The law's own code on its nominal motors: the shipped designs decay (within 0.002 of the
    ideal acceleration-controlled differential loop worked by hand: the DOBs are near ideal at
    400 rad/s); a position gain of 1e5 1/s^2 grows (the ideal loop too), and a bus delay of
    3 periods against the observers' one (they pair each velocity change with the wrong torque)
    grows although the ideal loop decays: refused at start, naming the section and the keys."""
    from canwire.config import ConfigError
    from controller.rigs.backlash_pair.analysis import differential_mode_radius
    from controller.rigs.backlash_pair.jobs import load_config

    rig = Path(__file__).resolve().parent.parent / "rigs" / "backlash_pair"
    config = load_config(str(rig / controller), None)
    c, T = config.bilateral, config.timing.period_s
    ideal = _ideal_differential_radius(c.position, c.velocity, config.velocity_window, T, config.timing.analysis_loop_delay_s)
    assert 0.9 < differential_mode_radius(config) < 1.0 and abs(differential_mode_radius(config) - ideal) < 2e-3
    assert _ideal_differential_radius(1e5, c.velocity, config.velocity_window, T, T) > 1.0
    for body, grows in (("[bilateral]\nposition_gain = 1e5\n", r"1\.06\d\dx"), ("[timing]\nanalysis_loop_delay_s = 0.003\n", r"1\.00\d\dx")):
        bad = tmp_path / controller
        bad.write_text(f'extends = "{rig / controller}"\n{body}')
        with pytest.raises(ConfigError, match=rf"{controller}: bilateral: the bilateral law's position \(differential\) mode is "
                                              rf"unstable .* grows {grows} per period"):
            load_config(str(bad), None)
    assert _ideal_differential_radius(c.position, c.velocity, config.velocity_window, T, 3 * T) < 1.0
