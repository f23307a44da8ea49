"""One feed-drive axis of the XY table (paper 003): Y/U = K/(s(tau s + 1)) with stiction and
Coulomb friction acting as a disturbance on its input, solved exactly.

The paper models each axis as a DC motor and ball screw whose velocity obeys

    tau dv/dt = -v + K (u - F),        dy/dt = v,

with u the command (its PWM number) and F the friction in the same units, eq. (2): Coulomb
F = F_c sgn v while moving; at v = 0 stiction holds the table (F = u) as long as |u| < F_s.
Integrated with a fixed step, eq. (2) makes the velocity chatter about zero (its Fig. 3b), which
is why the paper redefines zero velocity as the band |v| <= delta, eq. (3).

Here the command is held between the drive's updates (a zero-order hold), so between friction
events the axis is linear with a constant input and has a closed-form solution. The solver
therefore steps from event to event: it finds the instant the velocity reaches zero in closed
form and decides stick or slip there, exactly as eq. (2) says. No band, no chatter, and the
result does not depend on the step. `band_model_derivative` is the paper's eq. (3), kept as the
fine-step reference the tests check this solver against.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping

AXIS_KEYS = (
    "drive_gain", "pulley_ratio", "leadscrew_pitch_m", "time_constant_s",
    "stiction_positive", "stiction_negative", "coulomb_positive", "coulomb_negative",
)


@dataclass(frozen=True)
class FrictionLevels:
    """Friction magnitudes in command units (the paper's PWM numbers), per direction of motion.

    The paper measured Coulomb levels that differ per axis and per direction and one stiction
    level for both; both are kept per direction here.
    """

    stiction_positive: float
    stiction_negative: float
    coulomb_positive: float
    coulomb_negative: float

    def __post_init__(self) -> None:
        for name in ("stiction_positive", "stiction_negative", "coulomb_positive", "coulomb_negative"):
            if not getattr(self, name) >= 0.0:
                raise ValueError(f"friction level {name} must be >= 0, got {getattr(self, name)}")
        # Break-away needs at least the Coulomb level, or the axis would stop while pushed on.
        if self.stiction_positive < self.coulomb_positive or self.stiction_negative < self.coulomb_negative:
            raise ValueError("a stiction level is below its Coulomb level")


NO_FRICTION = FrictionLevels(0.0, 0.0, 0.0, 0.0)


@dataclass(frozen=True)
class AxisParams:
    gain: float  # K: steady-state velocity per command unit [(m/s)/PWM#]
    time_constant_s: float  # tau [s]
    friction: FrictionLevels = NO_FRICTION

    @classmethod
    def from_mapping(cls, values: Mapping[str, float]) -> "AxisParams":
        """From one axis table of rigs/xy_table/plant.toml; unknown or missing keys raise."""
        unknown = sorted(set(values) - set(AXIS_KEYS))
        missing = sorted(set(AXIS_KEYS) - set(values))
        if unknown or missing:
            raise ValueError(f"axis parameters: unknown {unknown or 'none'}, missing {missing or 'none'}")
        v = {k: float(values[k]) for k in AXIS_KEYS}
        # The paper's drive gain is motor rev/s per PWM#; the belt and the screw turn it into m/s.
        gain = v["drive_gain"] * v["pulley_ratio"] * v["leadscrew_pitch_m"]
        friction = FrictionLevels(
            v["stiction_positive"], v["stiction_negative"], v["coulomb_positive"], v["coulomb_negative"]
        )
        return cls(gain=gain, time_constant_s=v["time_constant_s"], friction=friction)

    def __post_init__(self) -> None:
        if not self.gain > 0.0:
            raise ValueError(f"axis gain must be > 0, got {self.gain}")
        if not self.time_constant_s > 0.0:
            raise ValueError(f"axis time constant must be > 0 s, got {self.time_constant_s}")


@dataclass(frozen=True)
class AxisState:
    position_m: float = 0.0
    velocity_m_s: float = 0.0
    stuck: bool = True  # at rest and held by stiction (velocity exactly zero)


def advance(params: AxisParams, state: AxisState, command: float, duration_s: float) -> AxisState:
    """The axis after `duration_s` with `command` held, stepping exactly from event to event."""
    if duration_s < 0.0:
        raise ValueError(f"duration must be >= 0 s, got {duration_s}")
    remaining = duration_s
    while True:
        if state.stuck:
            direction = _break_away_direction(params.friction, command)
            if direction == 0:
                return state  # the command is held by stiction for the whole interval
        else:
            direction = 1 if state.velocity_m_s > 0.0 else -1
        terminal = _terminal_velocity(params, command, direction)
        stop_after = _time_to_zero_velocity(params.time_constant_s, state.velocity_m_s, terminal)
        if terminal == 0.0 and state.velocity_m_s == 0.0:
            return AxisState(state.position_m, 0.0, stuck=True)  # pushed exactly at break-away: no motion
        if stop_after is None or stop_after >= remaining:
            return _coast(params.time_constant_s, state, terminal, remaining)
        at_rest = _coast(params.time_constant_s, state, terminal, stop_after)
        state = AxisState(at_rest.position_m, 0.0, stuck=True)  # zero velocity reached: eq. (2) decides
        remaining -= stop_after


def friction_at(params: AxisParams, state: AxisState, command: float) -> float:
    """The friction F (command units) acting now, eq. (2) with its sign; for reports and plots."""
    levels = params.friction
    if state.stuck:
        direction = _break_away_direction(levels, command)
        if direction == 0:
            return command  # stiction balances the command exactly
        return levels.coulomb_positive if direction > 0 else -levels.coulomb_negative
    return levels.coulomb_positive if state.velocity_m_s > 0.0 else -levels.coulomb_negative


def band_model_derivative(params: AxisParams, velocity: float, command: float, band: float) -> float:
    """dv/dt of the paper's eq. (3): zero velocity redefined as |v| <= band (its delta)."""
    levels = params.friction
    if velocity > band:
        friction = levels.coulomb_positive
    elif velocity < -band:
        friction = -levels.coulomb_negative
    elif -levels.stiction_negative < command < levels.stiction_positive:
        friction = command
    else:
        friction = levels.stiction_positive if command > 0.0 else -levels.stiction_negative
    return (-velocity + params.gain * (command - friction)) / params.time_constant_s


# ---- the closed-form pieces -----------------------------------------------------------


def _break_away_direction(levels: FrictionLevels, command: float) -> int:
    """+1 or -1 if the command overcomes stiction in that direction, else 0 (the axis holds)."""
    if command >= levels.stiction_positive and command > 0.0:
        return 1
    if command <= -levels.stiction_negative and command < 0.0:
        return -1
    return 0


def _terminal_velocity(params: AxisParams, command: float, direction: int) -> float:
    """Where the velocity heads while moving in `direction` under Coulomb friction."""
    coulomb = params.friction.coulomb_positive if direction > 0 else -params.friction.coulomb_negative
    return params.gain * (command - coulomb)


def _time_to_zero_velocity(tau: float, v0: float, terminal: float) -> float | None:
    """When v(t) = terminal + (v0 - terminal) e^{-t/tau} reaches zero, or None if it never does."""
    if v0 == 0.0 or terminal == 0.0 or (v0 > 0.0) == (terminal > 0.0):
        return None
    return tau * math.log((v0 - terminal) / -terminal)


def _coast(tau: float, state: AxisState, terminal: float, t: float) -> AxisState:
    """The linear first-order solution over t with a constant terminal velocity."""
    decay = -math.expm1(-t / tau)  # 1 - e^{-t/tau}, accurate for t << tau
    excess = state.velocity_m_s - terminal
    velocity = terminal + excess * (1.0 - decay)
    position = state.position_m + terminal * t + excess * tau * decay
    return AxisState(position, velocity, stuck=False)
