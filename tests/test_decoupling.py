"""Thrust distribution (21)-(22) and the precompensator k21 (25) of paper 000."""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest

from controller.laws.decoupling import (
    Decoupler,
    DecouplingMode,
    actuation_height,
    apply_precompensator,
    distribute_thrust,
    precompensator_k21,
    precompensator_matrix,
    thrust_ratio,
)
from controller.rigs.fine_stage.model import FineStageModelParams, frequency_response

ROOT = Path(__file__).resolve().parents[1]
PLANT_TOML = ROOT / "rigs" / "fine_stage" / "plant.toml"
# The rig's VCM heights from the CoR: a in [0, 1] spans -0.021..0.078 m, Fig. 13's range.
L_FX1, L_FX2 = 0.078, -0.021
FREQS = np.logspace(-1, 3, 400)


@pytest.fixture(scope="module")
def params() -> FineStageModelParams:
    return FineStageModelParams.from_mapping(tomllib.loads(PLANT_TOML.read_text()))


@pytest.mark.parametrize(
    ("L_fx", "a"),
    [(0.0, 0.021 / 0.099), (0.033, 0.054 / 0.099), (0.051, 0.072 / 0.099), (-0.021, 0.0), (0.078, 1.0)],
)
def test_thrust_ratio_at_the_papers_actuation_points(L_fx: float, a: float) -> None:
    got = thrust_ratio(L_fx, L_FX1, L_FX2)
    assert got == pytest.approx(a, rel=1e-12, abs=1e-15)
    assert actuation_height(got, L_FX1, L_FX2) == pytest.approx(L_fx, abs=1e-15)


def test_paper_values_spelled_out() -> None:
    assert thrust_ratio(0.0, L_FX1, L_FX2) == pytest.approx(0.212121, abs=1e-6)
    assert thrust_ratio(0.033, L_FX1, L_FX2) == pytest.approx(0.545455, abs=1e-6)
    assert thrust_ratio(0.051, L_FX1, L_FX2) == pytest.approx(0.727273, abs=1e-6)


@pytest.mark.parametrize("L_fx", [0.1, -0.05, 0.0781])
def test_thrust_ratio_outside_the_actuators_span_is_an_error(L_fx: float) -> None:
    with pytest.raises(ValueError, match=r"outside \[0, 1\].*\[-0.021, 0.078\] m"):
        thrust_ratio(L_fx, L_FX1, L_FX2)


def test_thrust_ratio_needs_two_heights() -> None:
    with pytest.raises(ValueError, match="same height"):
        thrust_ratio(0.0, 0.05, 0.05)


@pytest.mark.parametrize("L_fx", [0.0, 0.033, 0.051])
def test_distribution_keeps_force_and_places_the_moment(L_fx: float) -> None:
    f_x = 3.7
    a = thrust_ratio(L_fx, L_FX1, L_FX2)
    f1, f2 = distribute_thrust(f_x, a)
    assert f1 + f2 == pytest.approx(f_x, rel=1e-15)
    # moment about the CoR of the two forces = one force at the virtual point (eq (22))
    assert f1 * L_FX1 + f2 * L_FX2 == pytest.approx(f_x * L_fx, abs=1e-15)


def test_distribute_thrust_rejects_bad_ratio() -> None:
    with pytest.raises(ValueError):
        distribute_thrust(1.0, 1.2)


@pytest.mark.parametrize("L_phys", [-0.021, 0.0, 0.0285, 0.078])
@pytest.mark.parametrize("k21", [-0.05, -0.0285, 0.012, 0.051])
def test_precompensated_plant_equals_plant_at_shifted_actuation_point(
    params: FineStageModelParams, L_phys: float, k21: float
) -> None:
    """Fig. 10: G(s) K at L_phys is G(s) at L_phys + k21, entry by entry, at every frequency."""
    GK = frequency_response(params, L_phys, FREQS) @ precompensator_matrix(k21)
    G_shifted = frequency_response(params, L_phys + k21, FREQS)
    np.testing.assert_allclose(GK, G_shifted, rtol=1e-9, atol=0)
    # and it is not trivially so: the precompensator does change the plant
    assert np.max(np.abs(GK - frequency_response(params, L_phys, FREQS))) > 1e-3 * np.max(np.abs(GK))


@pytest.mark.parametrize("L_fx", [0.0, 0.033, 0.051])
def test_k21_makes_the_physical_point_act_as_the_target(params: FineStageModelParams, L_fx: float) -> None:
    L_phys = actuation_height(0.5, L_FX1, L_FX2)  # both VCMs equally: 0.0285 m
    k21 = precompensator_k21(L_fx, L_phys)
    assert k21 == pytest.approx(L_fx - L_phys)
    GK = frequency_response(params, L_phys, FREQS) @ precompensator_matrix(k21)
    np.testing.assert_allclose(GK, frequency_response(params, L_fx, FREQS), rtol=1e-9, atol=0)


def test_apply_precompensator_is_K_times_the_commands() -> None:
    f_x, tau_y, k21 = 2.0, -0.3, 0.017
    expected = precompensator_matrix(k21) @ np.array([f_x, tau_y])
    assert apply_precompensator(f_x, tau_y, k21) == pytest.approx(tuple(expected))


def _moment_about_cor(f1: float, f2: float, tau: float) -> float:
    return f1 * L_FX1 + f2 * L_FX2 + tau


@pytest.mark.parametrize("L_fx", [0.0, 0.033, 0.051])
def test_decoupler_thrust_distribution(L_fx: float) -> None:
    dec = Decoupler.from_config({"mode": "thrust_distribution", "L_fx": L_fx, "L_fx1": L_FX1, "L_fx2": L_FX2})
    assert dec.mode is DecouplingMode.THRUST_DISTRIBUTION
    assert dec.k21 == 0.0 and dec.L_phys == pytest.approx(L_fx, abs=1e-15)
    f1, f2, tau = dec.apply(2.0, 0.1)
    assert tau == 0.1
    assert (f1, f2) == pytest.approx((2.0 * dec.a, 2.0 * (1 - dec.a)))
    assert _moment_about_cor(f1, f2, tau) == pytest.approx(2.0 * L_fx + 0.1, abs=1e-15)


@pytest.mark.parametrize("L_fx", [0.0, 0.033, 0.051, 0.12])
def test_decoupler_precompensator(L_fx: float) -> None:
    """Fixed a = 0.5 (L_phys = 0.0285 m); k21 reaches any L_fx, even outside the VCMs' span."""
    cfg = {"mode": "precompensator", "a": 0.5, "L_fx": L_fx, "L_fx1": L_FX1, "L_fx2": L_FX2}
    dec = Decoupler.from_config(cfg)
    assert dec.mode is DecouplingMode.PRECOMPENSATOR
    assert dec.L_phys == pytest.approx(0.0285)
    assert dec.k21 == pytest.approx(L_fx - 0.0285)
    f1, f2, tau = dec.apply(2.0, 0.1)
    assert (f1, f2) == pytest.approx((1.0, 1.0))
    assert tau == pytest.approx(0.1 + dec.k21 * 2.0)
    # the drives see the same moment about the CoR as one force at L_fx plus tau_y
    assert _moment_about_cor(f1, f2, tau) == pytest.approx(2.0 * L_fx + 0.1, abs=1e-15)


def test_decoupler_precompensator_with_k21_given() -> None:
    cfg = {"mode": "precompensator", "a": 1.0, "k21": -0.078, "L_fx1": L_FX1, "L_fx2": L_FX2}
    dec = Decoupler.from_config(cfg)
    assert dec.L_phys == pytest.approx(0.078) and dec.k21 == pytest.approx(-0.078)
    assert dec.L_fx == pytest.approx(0.0, abs=1e-15)


@pytest.mark.parametrize(
    ("cfg", "message"),
    [
        ({"mode": "magic", "L_fx": 0.0, "L_fx1": L_FX1, "L_fx2": L_FX2}, "mode must be one of"),
        ({"L_fx": 0.0, "L_fx1": L_FX1, "L_fx2": L_FX2}, "mode must be one of"),
        ({"mode": "thrust_distribution", "L_fx1": L_FX1, "L_fx2": L_FX2}, r"missing keys \['L_fx'\]"),
        (
            {"mode": "thrust_distribution", "L_fx": 0.0, "a": 0.3, "L_fx1": L_FX1, "L_fx2": L_FX2},
            r"unknown keys \['a'\]",
        ),
        ({"mode": "thrust_distribution", "L_fx": 0.2, "L_fx1": L_FX1, "L_fx2": L_FX2}, r"outside \[0, 1\]"),
        ({"mode": "precompensator", "L_fx": 0.0, "L_fx1": L_FX1, "L_fx2": L_FX2}, r"missing keys \['a'\]"),
        ({"mode": "precompensator", "a": 1.5, "L_fx": 0.0, "L_fx1": L_FX1, "L_fx2": L_FX2}, "outside"),
        (
            {"mode": "precompensator", "a": "half", "L_fx": 0.0, "L_fx1": L_FX1, "L_fx2": L_FX2},
            "must be a number",
        ),
    ],
)
def test_decoupler_config_errors(cfg: dict[str, object], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        Decoupler.from_config(cfg)
