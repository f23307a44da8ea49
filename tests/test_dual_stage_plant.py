"""The dual stage's emulated physics (paper 002), in process: the mechanism's kinematics and
Jacobians (eqs (2)-(6)), the piezo stacks (eq (7), eq (10) at home, hysteresis as an option)
and the coarse axes in position mode (Table 2's speed limit, resolution and play)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from emulator.rigs.dual_stage.kinematics import KinematicsError, PlatformGeometry
from emulator.rigs.dual_stage.physics import BoucWen, CoarseAxis, CoarseDriveParams, PiezoStack
from emulator.rigs.dual_stage.plant import (DualStagePlant, HomeTransferMatrix, home_fine_jacobian, piezo_params_for,
                                            structural_coupling)

GEOMETRY = PlatformGeometry(R1=0.008, R3=0.03597, R3_tilt=0.0223, L=0.040)
EQ10 = HomeTransferMatrix(np.array([[521.9, -521.9, 0.0], [510.4, 510.4, 161.7], [-16.52, -65.2, 50.05]]),
                          a1=406.1, a0=49750.0, unit_scale=12.0)
ZERO = np.zeros(3)
# Poses across the paper's workspace: 5 mm x 5 mm, +-50 deg of tilt; fine actuators within their stroke.
RNG = np.random.default_rng(2)
POSES = [np.array([RNG.uniform(-2.5e-3, 2.5e-3), RNG.uniform(-2.5e-3, 2.5e-3), math.radians(RNG.uniform(-50, 50))])
         for _ in range(20)]
FINE = [RNG.uniform(-15e-6, 15e-6, 3) for _ in POSES]


def numeric_jacobian(f, x: np.ndarray, step: float) -> np.ndarray:
    columns = []
    for i in range(len(x)):
        dx = np.zeros(len(x))
        dx[i] = step
        columns.append((f(x + dx) - f(x - dx)) / (2 * step))
    return np.array(columns).T


# ---- kinematics ----------------------------------------------------------------------------------


@pytest.mark.parametrize("k", range(0, 20, 4))
def test_the_constraint_jacobians_are_the_constraints_derivatives(k):
    p, q = POSES[k], FINE[k]
    r = GEOMETRY.coarse_for(p, q)
    J_p, J_q, J_r = GEOMETRY.jacobians(p, q, r)
    assert np.allclose(2 * J_p, numeric_jacobian(lambda p_: GEOMETRY.constraints(p_, q, r), p, 1e-7), atol=1e-9)
    assert np.allclose(-2 * J_q, numeric_jacobian(lambda q_: GEOMETRY.constraints(p, q_, r), q, 1e-7), atol=1e-9)
    assert np.allclose(-2 * J_r, numeric_jacobian(lambda r_: GEOMETRY.constraints(p, q, r_), r, 1e-7), atol=1e-9)


def test_inverse_then_forward_kinematics_come_back_to_the_pose():
    for p, q in zip(POSES, FINE):
        r = GEOMETRY.coarse_for(p, q)
        assert np.allclose(GEOMETRY.constraints(p, q, r), 0.0, atol=1e-15)
        assert np.allclose(GEOMETRY.forward(q, r), p, atol=1e-12)  # from home, the far poses too


@pytest.mark.parametrize("k", range(1, 20, 4))
def test_the_actuator_jacobians_are_the_forward_kinematics_derivatives(k):
    p, q = POSES[k], FINE[k]
    r = GEOMETRY.coarse_for(p, q)
    J_f, J_c = GEOMETRY.actuator_jacobians(p, q, r)
    assert np.allclose(J_f, numeric_jacobian(lambda q_: GEOMETRY.forward(q_, r, guess=p), q, 1e-8), rtol=1e-5, atol=1e-6)
    assert np.allclose(J_c, numeric_jacobian(lambda r_: GEOMETRY.forward(q, r_, guess=p), r, 1e-8), rtol=1e-5, atol=1e-6)


def test_at_home_the_kinematics_have_the_structure_of_eq_10():
    """x moves with V1 - V2 and not with V3, y with V1 + V2, alpha against y and with V3."""
    J_f = home_fine_jacobian(GEOMETRY)
    assert J_f[0, 0] == pytest.approx(0.5) and J_f[0, 1] == pytest.approx(-0.5) and J_f[0, 2] == pytest.approx(0.0, abs=1e-12)
    assert J_f[1, 0] == pytest.approx(J_f[1, 1]) and J_f[1, 0] / J_f[0, 0] == pytest.approx(510.4 / 521.9, rel=1e-3)
    assert J_f[2, 0] < 0 and J_f[2, 1] < 0 and J_f[2, 2] > 0


def test_a_pose_out_of_reach_is_refused():
    with pytest.raises(KinematicsError, match="reach"):
        GEOMETRY.coarse_for(np.array([0.05, 0.0, 0.0]), ZERO)
    with pytest.raises(KinematicsError, match="R3"):
        PlatformGeometry(R1=0.01, R3=0.06, R3_tilt=0.02, L=0.04)


# ---- the fine side ---------------------------------------------------------------------------------


def fine_gain_matrix(plant: DualStagePlant) -> np.ndarray:
    """d pose / d X_f of the plant's pose map, by central differences about home."""
    def pose_of(q: np.ndarray) -> np.ndarray:
        for stack, x in zip(plant.stacks, q):
            stack.position = x
        return plant.pose()
    return numeric_jacobian(pose_of, ZERO, 1e-9)


def plant(hysteresis: BoucWen | None = None, tick_s: float = 1e-4) -> DualStagePlant:
    piezo = piezo_params_for(EQ10, GEOMETRY, 0.804, hysteresis)
    axis = CoarseDriveParams(max_speed=4e-3, resolution=0.25e-6, play=5e-6, position_gain=60.0, position_integral=600.0,
                             speed_lag_s=0.002, stroke=0.02)
    return DualStagePlant(GEOMETRY, piezo, [axis] * 3, structural_coupling(EQ10, GEOMETRY, piezo.stroke_per_volt), tick_s)


def test_at_home_small_signals_see_eq_10():
    """The stacks' dynamics are eq (10)'s denominator and the pose map at home its numerators."""
    p = plant()
    piezo = p.stacks[0].params
    assert piezo.stiffness / piezo.mass == pytest.approx(49750.0) and piezo.damping / piezo.mass == pytest.approx(406.1)
    gains = fine_gain_matrix(p) * piezo.stroke_per_volt  # pose per volt at DC
    assert np.allclose(gains, EQ10.dc_gains(), rtol=1e-6, atol=1e-12)


def test_away_from_home_the_fine_gains_change_with_the_pose():
    """The kinematic part moves with the pose (what gain scheduling schedules on): the x gains
    with x, the alpha gains with alpha; the stacks' dynamics do not."""
    home = fine_gain_matrix(plant())
    p = plant()
    for axis, r in zip(p.axes, GEOMETRY.coarse_for(np.array([2.5e-3, 0.0, 0.0]), ZERO)):
        axis.carriage = r
    at_x = fine_gain_matrix(p)
    assert at_x[0, 0] / home[0, 0] == pytest.approx(1.17, abs=0.01)
    p = plant()
    for axis, r in zip(p.axes, GEOMETRY.coarse_for(np.array([0.0, 0.0, math.radians(-45)]), ZERO)):
        axis.carriage = r
    tilted = fine_gain_matrix(p)
    assert tilted[2, 2] / home[2, 2] > 2.0  # near the lever's singular pose the tilt gain grows
    assert tilted[0, 0] == pytest.approx(home[0, 0], rel=1e-6)


def test_a_stack_settles_to_its_free_stroke_and_rings_as_eq_10_says():
    piezo = plant().stacks[0].params
    stack = PiezoStack(piezo, 1e-4)
    stack.set_voltage(50.0)
    response = []
    for _ in range(400):
        stack.advance(1)
        response.append(stack.position)
    final = 50.0 * piezo.stroke_per_volt
    # The second-order step response of s^2 + 406.1 s + 49750 (zeta 0.91: 0.3 % overshoot).
    wn = math.sqrt(49750.0)
    zeta = 406.1 / (2 * wn)
    wd = wn * math.sqrt(1 - zeta**2)
    t = 1e-4 * np.arange(1, 401)
    exact = final * (1 - np.exp(-zeta * wn * t) * (np.cos(wd * t) + zeta / math.sqrt(1 - zeta**2) * np.sin(wd * t)))
    assert np.allclose(response, exact, rtol=0, atol=1e-9 * final)


def hysteresis_loop(bw: BoucWen | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A slow 0 -> 150 V -> 0 cycle, twice: the voltages and the settled extension on each branch."""
    stack = PiezoStack(piezo_params_for(EQ10, GEOMETRY, 0.804, bw), 1e-3)
    volts = np.concatenate([np.linspace(0, 150, 31), np.linspace(150, 0, 31)[1:]])
    positions = []
    for _ in range(2):
        for v in volts:
            stack.set_voltage(float(v))
            stack.advance(100)  # 0.1 s: settled (the stack's time constants are a few ms)
            positions.append(stack.position)
    return volts, np.array(positions[: len(volts)]), np.array(positions[len(volts):])


def test_without_hysteresis_up_and_down_coincide():
    volts, first, _ = hysteresis_loop(None)
    up, down = first[:31], first[30:][::-1]
    assert np.allclose(up, down, rtol=0, atol=1e-12)  # what 0.1 s leaves of each step's transient


def test_bouc_wen_hysteresis_opens_a_loop_that_repeats():
    volts, first, second = hysteresis_loop(BoucWen(alpha=0.3, beta=0.02, gamma=0.005))
    up, down = second[:31], second[30:][::-1]
    width = np.max(down - up)
    stroke = second.max() - second.min()
    assert 0.05 < width / stroke < 0.4  # a piezo stack's 10-20 %, give or take
    assert np.all(down[1:-1] > up[1:-1])  # counter-clockwise: the descending branch lies above
    assert np.allclose(first[31:], second[31:], atol=0.01 * stroke)  # the loop closes on itself


# ---- the coarse side -------------------------------------------------------------------------------


def axis(**overrides) -> CoarseAxis:
    params = dict(max_speed=4e-3, resolution=0.25e-6, play=5e-6, position_gain=60.0, position_integral=600.0,
                  speed_lag_s=0.002, stroke=0.02)
    return CoarseAxis(CoarseDriveParams(**{**params, **overrides}), 1e-4)


def test_a_long_move_runs_at_the_speed_limit():
    a = axis()
    a.target = 5e-3
    speeds = []
    for _ in range(20000):  # 2 s
        a.advance(1)
        speeds.append(a.speed)
    assert max(speeds) <= 4e-3 + 1e-12
    assert speeds[5000] == pytest.approx(4e-3)  # mid-move, 0.5 s in: 2 mm of 5
    assert a.measured() == pytest.approx(5e-3, abs=0.25e-6)


def test_the_drive_holds_its_target_on_its_resolution_grid():
    a = axis(resolution=0.25e-6)
    a.target = 1.0e-3 + 0.1e-6  # between two encoder steps
    a.advance(50000)
    assert a.measured() % 0.25e-6 == pytest.approx(0.0, abs=1e-15) or abs(a.measured() % 0.25e-6 - 0.25e-6) < 1e-15
    assert abs(a.nut - a.target) <= 0.25e-6


def test_a_reversal_leaves_the_play_between_nut_and_carriage():
    """The reversal error of Table 2: one target approached from below and from above leaves
    the carriage the play apart (the drive's position loop alone, so that no overshoot reverses
    the nut on the way)."""
    a = axis(play=5e-6, position_integral=0.0)
    a.target = 1e-3
    a.advance(30000)
    from_below = a.carriage
    a.target = 2e-3
    a.advance(30000)
    a.target = 1e-3
    a.advance(30000)
    assert from_below == pytest.approx(a.nut - 2.5e-6, abs=0.25e-6)  # the nut pulled it up, play below
    assert a.carriage - from_below == pytest.approx(5e-6, abs=0.25e-6)  # the drive lands within a step


def test_the_stroke_ends_the_travel():
    a = axis(stroke=0.02)
    a.target = 0.05
    a.advance(60000)
    assert a.nut == pytest.approx(0.01) and a.at_limit


def test_the_amplifiers_range_is_the_stacks_stroke_limit():
    """Through the rig and its drives: a command past the amplifier's +-75 V moves the stack as
    far as 75 V does, no further."""
    from pathlib import Path

    from emulator.config import load_emulator_config
    from emulator.rigs.dual_stage.rig import DualStageRig

    config = load_emulator_config(Path(__file__).resolve().parent.parent / "rigs" / "dual_stage" / "emulator.toml")
    rig = DualStageRig(config)
    t = 0.0
    for controlword in (0x06, 0x07, 0x0F):  # CiA 402: shutdown, switch on, enable operation
        for drive in rig.drives:
            rig.schedule_command(t, drive, controlword, 0.0)
        t += config.period_s
        rig.advance_to(t)
    for k in range(300):  # 0.3 s of commands at 200 V: settled
        for drive in rig.drives:
            rig.schedule_command(t, drive, 0x0F, 200.0 if drive == "piezo_1" else 0.0)
        t += config.period_s
        rig.advance_to(t)
    stack = rig.plant.stacks[0]
    assert stack.voltage == 75.0
    assert stack.position == pytest.approx(75.0 * stack.params.stroke_per_volt, rel=1e-6)
