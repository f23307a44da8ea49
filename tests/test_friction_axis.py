"""The XY table's axis with stiction and Coulomb friction (paper 003, eqs (2)-(3)).

The event-to-event solver is checked against closed forms where they exist (no friction, the
stop time) and against the paper's own band model, eq. (3), integrated with a fine fixed step.
"""

import math
import tomllib
from pathlib import Path

import numpy as np
import pytest
from scipy import signal

from emulator.rigs.xy_table.physics import (
    AxisParams,
    AxisState,
    FrictionLevels,
    advance,
    band_model_derivative,
    friction_at,
)

PLANT = Path(__file__).resolve().parent.parent / "rigs" / "xy_table" / "plant.toml"
ENCODER_COUNT_M = 1e-6  # rigs/xy_table/plant.toml: 1000 pulses/mm


def rig_axis(name: str) -> AxisParams:
    with PLANT.open("rb") as f:
        return AxisParams.from_mapping(tomllib.load(f)[name])


X = rig_axis("x")
LEVELS = X.friction


def terminal(params: AxisParams, command: float, direction: int) -> float:
    coulomb = params.friction.coulomb_positive if direction > 0 else -params.friction.coulomb_negative
    return params.gain * (command - coulomb)


def run(params: AxisParams, state: AxisState, command: float, duration_s: float, step_s: float) -> AxisState:
    for _ in range(round(duration_s / step_s)):
        state = advance(params, state, command, step_s)
    return state


def test_without_friction_it_is_the_papers_linear_axis():
    params = AxisParams(X.gain, X.time_constant_s)
    command = 50.0
    t = np.linspace(0.0, 0.5, 51)
    _, expected = signal.step(signal.lti([params.gain * command], [params.time_constant_s, 1.0, 0.0]), T=t)
    state, positions = AxisState(stuck=False), []
    for dt in np.diff(t, prepend=0.0):
        state = advance(params, state, command, float(dt))
        positions.append(state.position_m)
    np.testing.assert_allclose(positions, expected, rtol=1e-9, atol=1e-15)


@pytest.mark.parametrize("command", [0.0, 1.0, LEVELS.stiction_positive * 0.999, -LEVELS.stiction_negative * 0.999])
def test_stiction_holds_a_command_below_break_away(command):
    state = run(X, AxisState(), command, 1.0, 1e-3)
    assert state == AxisState(0.0, 0.0, stuck=True)
    assert friction_at(X, state, command) == command  # stiction balances the command exactly


@pytest.mark.parametrize("direction", [1, -1])
def test_break_away_then_slip_against_that_directions_coulomb_level(direction):
    level = LEVELS.stiction_positive if direction > 0 else LEVELS.stiction_negative
    command = direction * level  # exactly the break-away level
    state = run(X, AxisState(), command, 1.0, 1e-3)  # 18 time constants: steady state
    assert not state.stuck
    assert state.velocity_m_s == pytest.approx(terminal(X, command, direction), rel=1e-6)
    assert math.copysign(1.0, state.position_m) == direction


def test_per_direction_coulomb_levels_give_different_speeds():
    forward = run(X, AxisState(), 40.0, 1.0, 1e-3).velocity_m_s
    backward = run(X, AxisState(), -40.0, 1.0, 1e-3).velocity_m_s
    assert forward == pytest.approx(X.gain * (40.0 - LEVELS.coulomb_positive), rel=1e-6)
    assert backward == pytest.approx(-X.gain * (40.0 - LEVELS.coulomb_negative), rel=1e-6)
    assert abs(backward) > abs(forward)  # 18 PWM# of Coulomb friction backwards, 20 forwards


def test_slip_stops_at_the_closed_form_instant_and_then_sticks():
    moving = run(X, AxisState(), 40.0, 1.0, 1e-3)
    command = 10.0  # above zero, below the Coulomb level: decelerates to rest
    v_end = terminal(X, command, 1)
    t_stop = X.time_constant_s * math.log((moving.velocity_m_s - v_end) / -v_end)
    just_before = advance(X, moving, command, t_stop * (1 - 1e-6))
    assert just_before.velocity_m_s > 0.0 and not just_before.stuck
    stopped = advance(X, moving, command, t_stop * (1 + 1e-6))
    assert stopped.stuck and stopped.velocity_m_s == 0.0
    later = run(X, stopped, command, 1.0, 1e-3)
    assert later == stopped  # held by stiction: no creep, no chatter


def test_direction_reversal_passes_through_rest_when_the_command_breaks_away():
    moving = run(X, AxisState(), 40.0, 1.0, 1e-3)
    reversed_ = run(X, moving, -40.0, 1.0, 1e-3)
    assert reversed_.velocity_m_s == pytest.approx(-X.gain * (40.0 - LEVELS.coulomb_negative), rel=1e-6)
    # The turning point is the stop instant of the first leg: position peaks there.
    v_end = terminal(X, -40.0, 1)
    t_turn = X.time_constant_s * math.log((moving.velocity_m_s - v_end) / -v_end)
    peak = advance(X, moving, -40.0, t_turn).position_m
    for offset in (-1e-3, 1e-3):
        assert advance(X, moving, -40.0, t_turn + offset).position_m < peak


def test_reversal_below_break_away_stops_and_holds():
    moving = run(X, AxisState(), 40.0, 1.0, 1e-3)
    command = -0.5 * LEVELS.stiction_negative
    held = run(X, moving, command, 1.0, 1e-3)
    assert held.stuck and held.velocity_m_s == 0.0
    assert held.position_m > moving.position_m  # it coasted forward to rest, never back


def test_the_result_does_not_depend_on_the_step():
    commands = [30.0, 50.0, 5.0, -45.0, -10.0, 25.0, 0.0]
    coarse = fine = AxisState()
    for command in commands:
        coarse = advance(X, coarse, command, 0.2)
        fine = run(X, fine, command, 0.2, 1e-4)
        assert fine.stuck == coarse.stuck
        assert fine.position_m == pytest.approx(coarse.position_m, abs=1e-12)
        assert fine.velocity_m_s == pytest.approx(coarse.velocity_m_s, abs=1e-12)


def band_model_positions(params, commands, hold_s, band, step_s):
    """Eq. (3) by classical RK4 at a fixed step: the paper's simulation, done finely."""
    substeps = round(hold_s / step_s)
    v = y = 0.0
    positions = []
    for u in commands:
        for _ in range(substeps):
            k1 = band_model_derivative(params, v, u, band)
            k2 = band_model_derivative(params, v + 0.5 * step_s * k1, u, band)
            k3 = band_model_derivative(params, v + 0.5 * step_s * k2, u, band)
            k4 = band_model_derivative(params, v + step_s * k3, u, band)
            y += step_s * (v + step_s * (k1 + k2 + k3) / 6.0)  # exact for y' = v with v's RK4 stages
            v += step_s * (k1 + 2 * k2 + 2 * k3 + k4) / 6.0
        positions.append(y)
    return np.array(positions)


# Held commands (PWM#, ms) through stick, break-away, slip, stop, reversal and stop again. Each
# break-away exceeds the stiction level by several PWM#, so the band model leaves its band quickly.
PROFILE = [(10.0, 30), (35.0, 60), (15.0, 60), (40.0, 40), (-38.0, 80), (-5.0, 50), (-50.0, 40),
           (36.0, 60), (5.0, 60), (0.0, 20)]


def test_matches_the_papers_band_model_at_a_fine_step_and_needs_no_band():
    hold_s = 1e-3  # a 1 kHz drive picks up a new command each ms
    commands = np.repeat([u for u, _ in PROFILE], [ms for _, ms in PROFILE])
    state, exact = AxisState(), []
    for u in commands:
        state = advance(X, state, float(u), hold_s)
        exact.append(state.position_m)
    exact = np.array(exact)
    fine = band_model_positions(X, commands, hold_s, band=1e-6, step_s=1e-6)
    papers_band = band_model_positions(X, commands, hold_s, band=1e-4, step_s=1e-6)  # its delta
    fine_error = np.max(np.abs(fine - exact))
    papers_error = np.max(np.abs(papers_band - exact))
    assert np.ptp(exact) > 100 * ENCODER_COUNT_M  # the profile really moves the axis
    assert fine_error < 0.1 * ENCODER_COUNT_M
    # The paper's delta lets the table creep up to delta * tau after each stop: a few counts.
    assert papers_error > 10 * fine_error


def test_rig_parameters_are_read_and_bad_ones_name_the_problem():
    assert X.gain == pytest.approx(0.18 * 0.3 * 5.08e-3)
    assert rig_axis("y").time_constant_s == 0.049
    with pytest.raises(ValueError, match="stiction level is below its Coulomb level"):
        FrictionLevels(10.0, 10.0, 12.0, 5.0)
    with pytest.raises(ValueError, match="time constant"):
        AxisParams(1.0, 0.0)
    with pytest.raises(ValueError, match="missing"):
        AxisParams.from_mapping({"drive_gain": 1.0})
    with pytest.raises(ValueError, match="duration"):
        advance(X, AxisState(), 1.0, -1.0)
