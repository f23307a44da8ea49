"""PID by pole assignment (paper 000, Goodwin et al.) and its Tustin discretisation."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np
import pytest
from scipy import signal
from scipy.optimize import linear_sum_assignment

from controller.laws.pid import (
    DiscretePid,
    PidGains,
    bandwidth_poles,
    closed_loop_characteristic,
    default_pole_set,
    design_pid_by_pole_placement,
    discretize_pid,
)
from controller.rigs.fine_stage.model import FineStageModelParams, nominal_theta_plant, nominal_x_plant

ROOT = Path(__file__).resolve().parents[1]
PLANT_TOML = ROOT / "rigs" / "fine_stage" / "plant.toml"
T = 1e-3
F_B = 10.0


@pytest.fixture(scope="module")
def params() -> FineStageModelParams:
    return FineStageModelParams.from_mapping(tomllib.loads(PLANT_TOML.read_text()))


@pytest.fixture(scope="module")
def plants(params: FineStageModelParams) -> dict[str, np.ndarray]:
    return {"x": nominal_x_plant(params)[1], "theta": nominal_theta_plant(params)[1]}


def _matched(actual: np.ndarray, wanted: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pair each actual root with one wanted root, minimising the total distance."""
    i, j = linear_sum_assignment(np.abs(actual[:, None] - wanted[None, :]))
    return actual[i], wanted[j]


POLE_SETS = {
    "default": None,
    "quadruple": bandwidth_poles(F_B, 1.0, 1.0),
    "pair+fast": bandwidth_poles(F_B, 0.7, 4.0),
    "overdamped": bandwidth_poles(F_B, 1.5, 5.0),
}


@pytest.mark.parametrize("loop", ["x", "theta"])
@pytest.mark.parametrize("set_name", list(POLE_SETS))
def test_continuous_closed_loop_poles_are_the_requested_ones(
    plants: dict[str, np.ndarray], loop: str, set_name: str
) -> None:
    poles = np.array(POLE_SETS[set_name] or default_pole_set(F_B, loop))
    gains = design_pid_by_pole_placement(plants[loop], poles)
    char = closed_loop_characteristic(plants[loop], gains)
    # coefficients: well conditioned even for the quadruple pole
    np.testing.assert_allclose(char / char[0], np.poly(poles).real, rtol=1e-9)
    roots, wanted = _matched(np.roots(char), poles)
    # a quadruple root is found only to ~eps**(1/4) relative by any root finder
    np.testing.assert_allclose(roots, wanted, rtol=1e-3)


def test_design_rejects_poles_that_need_a_negative_tau(plants: dict[str, np.ndarray]) -> None:
    # x plant: c/m = 80 rad/s; four poles at -10 rad/s sum to 40 < 80
    with pytest.raises(ValueError, match="tau > 0"):
        design_pid_by_pole_placement(plants["x"], [-10.0] * 4)


def test_design_rejects_bad_pole_sets(plants: dict[str, np.ndarray]) -> None:
    with pytest.raises(ValueError, match="conjugate"):
        design_pid_by_pole_placement(plants["x"], [-60 + 10j, -60 + 10j, -200, -200])
    with pytest.raises(ValueError, match="4 poles"):
        design_pid_by_pole_placement(plants["x"], [-60, -60, -200])
    with pytest.raises(ValueError, match="left half-plane"):
        design_pid_by_pole_placement(plants["x"], [-60, -60, -200, 5.0])
    with pytest.raises(ValueError, match="loop must be"):
        default_pole_set(F_B, "y")


def test_default_poles_give_minimum_phase_pids(plants: dict[str, np.ndarray]) -> None:
    """The chosen placement keeps kp > 0 and the PID zeros in the left half-plane."""
    for loop, den in plants.items():
        g = design_pid_by_pole_placement(den, default_pole_set(F_B, loop))
        assert g.kp > 0 and g.ki > 0 and g.kd > 0 and g.tau > T
        assert np.all(np.roots([g.kd, g.kp, g.ki]).real < 0)


def test_quadruple_pole_on_theta_would_need_negative_kp(plants: dict[str, np.ndarray]) -> None:
    """Why theta does not use the quadruple pole (module docstring)."""
    g = design_pid_by_pole_placement(plants["theta"], bandwidth_poles(F_B, 1.0, 1.0))
    assert g.kp < 0
    assert np.any(np.roots([g.kd, g.kp, g.ki]).real > 0)


@pytest.mark.parametrize("loop", ["x", "theta"])
def test_discrete_closed_loop_poles_near_exp_pT(plants: dict[str, np.ndarray], loop: str) -> None:
    poles = np.array(default_pole_set(F_B, loop))
    gains = design_pid_by_pole_placement(plants[loop], poles)

    def discrete_poles(dt: float) -> np.ndarray:
        num_p, den_p, _ = signal.cont2discrete(([1.0], plants[loop]), dt, method="zoh")
        num_c, den_c = discretize_pid(gains, dt)
        return np.roots(np.polyadd(np.polymul(den_c, den_p), np.polymul(num_c, np.ravel(num_p))))

    z = discrete_poles(T)
    assert np.all(np.abs(z) < 1.0)
    zm, target = _matched(z, np.exp(poles * T))
    # the centroid (a polynomial coefficient) is well conditioned: within 5 %
    assert abs(z.mean() - target.mean()) < 0.05 * abs(np.mean(poles * T))
    # single poles move more (ZOH half-sample lag; a multiple root splits as perturbation**(1/m))
    assert np.all(np.abs(zm - target) < 0.45 * np.abs(poles * T))
    # and the error shrinks faster than T: the discrete loop converges to the design
    zq, target_q = _matched(discrete_poles(T / 4), np.exp(poles * T / 4))
    assert np.max(np.abs(zq - target_q)) < np.max(np.abs(zm - target)) / 4


def test_parallel_form_is_the_same_controller() -> None:
    g = PidGains(kp=2.0e4, ki=4.9e5, kd=249.0, tau=5.8e-3)
    par = g.parallel()
    s = 2j * math.pi * np.logspace(-1, 3, 50)
    num, den = g.tf()
    series = np.polyval(num, s) / np.polyval(den, s)
    parallel = par.p + par.i / s + par.d * s / (par.tau * s + 1)
    np.testing.assert_allclose(parallel, series, rtol=1e-12)


@pytest.mark.parametrize("loop", ["x", "theta"])
def test_discrete_pid_impulse_response_matches_z_transfer_function(
    plants: dict[str, np.ndarray], loop: str
) -> None:
    gains = design_pid_by_pole_placement(plants[loop], default_pole_set(F_B, loop))
    num, den = discretize_pid(gains, T)
    impulse = np.zeros(300)
    impulse[0] = 1.0
    expected = signal.lfilter(num, den, impulse)
    pid = DiscretePid(gains, T)
    got = np.array([pid.update(k * T, e) for k, e in enumerate(impulse)])
    np.testing.assert_allclose(got, expected, rtol=1e-9, atol=1e-9 * np.max(np.abs(expected)))


def test_tustin_matches_continuous_at_low_frequency(plants: dict[str, np.ndarray]) -> None:
    gains = design_pid_by_pole_placement(plants["x"], default_pole_set(F_B, "x"))
    num_c, den_c = gains.tf()
    num_z, den_z = discretize_pid(gains, T)
    f = np.array([0.1, 1.0, 5.0, 10.0, 20.0])
    s, z = 2j * math.pi * f, np.exp(2j * math.pi * f * T)
    cont = np.polyval(num_c, s) / np.polyval(den_c, s)
    disc = np.polyval(num_z, z) / np.polyval(den_z, z)
    # Tustin warps frequency by (w T)^2 / 12: 1.3e-3 at 20 Hz
    np.testing.assert_allclose(disc, cont, rtol=2e-3)
    assert abs(disc[-1] / cont[-1] - 1) > 1e-5  # and it is a discretisation, not C(s) itself


@pytest.mark.parametrize("f_hz", [1.0, 5.0])
def test_discrete_pid_sine_response_matches_c_of_jw(plants: dict[str, np.ndarray], f_hz: float) -> None:
    gains = design_pid_by_pole_placement(plants["theta"], default_pole_set(F_B, "theta"))
    pid = DiscretePid(gains, T)
    w = 2 * math.pi * f_hz
    t = np.arange(4000) * T
    u = np.array([pid.update(tk, math.sin(w * tk)) for tk in t])
    keep = t > 1.0  # after the derivative filter's transient
    basis = np.column_stack([np.sin(w * t[keep]), np.cos(w * t[keep]), np.ones(keep.sum())])
    (re, im, _), *_ = np.linalg.lstsq(basis, u[keep], rcond=None)
    num, den = gains.tf()
    expected = np.polyval(num, 1j * w) / np.polyval(den, 1j * w)
    assert abs(complex(re, im) / expected - 1) < 2e-3


def test_update_requires_increasing_time() -> None:
    pid = DiscretePid(PidGains(1.0, 1.0, 0.1, 0.01), T)
    pid.update(0.0, 1.0)
    with pytest.raises(ValueError):
        pid.update(0.0, 1.0)
    pid.reset()
    pid.update(0.0, 1.0)  # a reset starts a new time base


def test_reset_returns_to_the_zero_state() -> None:
    pid = DiscretePid(PidGains(3.0, 50.0, 0.2, 0.01), T)
    errors = [1.0, 0.5, -0.2, 0.3, 0.0, 0.7]
    first = [pid.update(k * T, e) for k, e in enumerate(errors)]
    pid.reset()
    again = [pid.update(k * T, e) for k, e in enumerate(errors)]
    assert first == again
    # trapezoidal sum from a zero previous error
    assert pid.integral == pytest.approx(50.0 * T * (sum(errors) - errors[-1] / 2))


def test_constructor_validates() -> None:
    g = PidGains(1.0, 1.0, 0.1, 0.01)
    with pytest.raises(ValueError):
        DiscretePid(g, 0.0)
    with pytest.raises(ValueError):
        DiscretePid(g, T, u_min=1.0, u_max=-1.0)
    with pytest.raises(ValueError):
        DiscretePid(PidGains(1.0, 1.0, 0.1, 0.0), T)


def test_clamped_integrator_does_not_wind_up(plants: dict[str, np.ndarray]) -> None:
    gains = design_pid_by_pole_placement(plants["x"], default_pole_set(F_B, "x"))
    limit = 8.0
    clamped = DiscretePid(gains, T, -limit, limit)
    free = DiscretePid(gains, T)  # clamped outside: the classic windup
    error = 1e-3  # 1 mm: P alone asks for 17 N
    for k in range(1000):
        assert clamped.update(k * T, error) == limit
        free.update(k * T, error)
    assert clamped.saturated
    assert abs(clamped.integral) <= limit  # it stopped when the output hit the limit
    assert free.integral > 50 * limit
    # error reverses: the anti-windup output leaves the limit at once, the wound-up one does not
    out_clamped = [clamped.update((1000 + k) * T, -0.1 * error) for k in range(50)]
    out_free = [min(max(free.update((1000 + k) * T, -0.1 * error), -limit), limit) for k in range(50)]
    assert out_clamped[0] < limit
    assert all(u == limit for u in out_free)


def test_recovery_after_saturation_is_bounded(plants: dict[str, np.ndarray]) -> None:
    """Closed loop on the ZOH nominal x plant, 0.6 mm step, force limited to 8 N."""
    gains = design_pid_by_pole_placement(plants["x"], default_pole_set(F_B, "x"))
    Ad, Bd, Cd, _, _ = signal.cont2discrete(signal.tf2ss([1.0], plants["x"]), T, method="zoh")
    limit, ref = 8.0, 0.6e-3  # 6.6 N holds the spring: reachable, but the transient saturates

    def overshoot(pid: DiscretePid) -> float:
        x = np.zeros((2, 1))
        ys, saturated = [], 0
        for k in range(1500):
            y = float((Cd @ x)[0, 0])
            u = min(max(pid.update(k * T, ref - y), -limit), limit)
            saturated += abs(u) == limit
            x = Ad @ x + Bd * u
            ys.append(y)
        assert saturated > 10
        assert abs(ys[-1] - ref) < 1e-3 * ref
        return max(ys) / ref - 1

    assert overshoot(DiscretePid(gains, T, -limit, limit)) < 0.01
    assert overshoot(DiscretePid(gains, T)) > 0.05  # the same loop without anti-windup
