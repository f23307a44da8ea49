"""Friction identification through the bus, the paper 003 way (its section "Experimental
results", steps 1-7), from encoder motion alone:

  1-3. from rest, ramp the command until the encoder moves: that command is the stiction F_s;
  4-5. hold several commands above F_s and measure each steady-state velocity;
  6-7. fit v = K (u - F_c): the command at zero velocity is the Coulomb level F_c (and the
       slope the axis gain K).

Each (axis, direction) is one run of the controller's scheduler with `BreakAwayThenSteps` as
its law; the other axis is held at zero. The analysis works on the run's trace only.
"""

from __future__ import annotations

import logging
from dataclasses import asdict, dataclass, replace
from typing import Callable

import numpy as np

from controller.bus_io import ControllerBus
from controller.loop import ControlLoop, Outcome, Pacing
from controller.rigs.xy_table.config import AXES, XYControllerConfig, signal_scale

log = logging.getLogger("canrig.friction_id")

MOTION_COUNTS = 2  # the encoder must move this many counts from rest: motion, not noise


@dataclass(frozen=True)
class FrictionExperiment:
    """CHOSEN: slow enough that the break-away command is resolved to a fraction of a PWM#,
    steps long enough (>= 7 time constants) for the velocity to settle before it is measured."""

    settle_s: float = 0.3  # zero command first: the table comes to rest after the last run
    ramp_rate_per_s: float = 20.0  # PWM#/s
    ramp_limit: float = 100.0  # give up above this: no break-away (PWM#)
    step_levels: tuple[float, ...] = (40.0, 50.0, 60.0, 70.0)  # PWM#, above any stiction here
    step_hold_s: float = 0.4
    measure_s: float = 0.15  # the last part of each step, where the velocity is measured

    def duration_s(self) -> float:
        return self.settle_s + self.ramp_limit / self.ramp_rate_per_s + len(self.step_levels) * self.step_hold_s


class BreakAwayThenSteps:
    """Ramp one axis from rest until its encoder moves, then the step levels; a law of the
    ControlLoop (time and measurements in, commands out)."""

    def __init__(self, axis: str, direction: int, experiment: FrictionExperiment, count_m: float, command_step: float):
        """count_m: the encoder's count; command_step: the setpoint's resolution on the bus (the
        DBC factor), so that the ramp's values are the ones the drive receives."""
        self.position_role, self.drive_role = AXES[axis]
        self.command_step = command_step
        self.other_drive = next(drive for a, (_, drive) in AXES.items() if a != axis)
        self.direction = direction
        self.experiment = experiment
        self.count_m = count_m
        self.reset()

    def reset(self) -> None:
        self.rest_position: float | None = None
        self.break_away_at_s: float | None = None
        self.break_away_command: float | None = None

    def update(self, t: float, references: dict[str, float], measurements: dict[str, float]) -> dict[str, float]:
        position = measurements[self.position_role]
        ramp_t = t - self.experiment.settle_s
        if ramp_t < 0.0:
            self.rest_position = position  # where the table rests when the ramp starts
            return {self.drive_role: 0.0, self.other_drive: 0.0}
        if self.break_away_at_s is None:
            ramp = min(self.experiment.ramp_rate_per_s * ramp_t, self.experiment.ramp_limit)
            command = self.direction * round(ramp / self.command_step) * self.command_step
            if abs(position - self.rest_position) < (MOTION_COUNTS - 0.5) * self.count_m:
                return {self.drive_role: command, self.other_drive: 0.0}
            # Moved: the command now is the break-away level, over by what the ramp added during
            # the few periods the motion takes to show (20 PWM#/s x ~10 ms = 0.2 PWM# here).
            self.break_away_at_s, self.break_away_command = t, command
        step = int((t - self.break_away_at_s) / self.experiment.step_hold_s)
        levels = self.experiment.step_levels
        command = self.direction * (levels[step] if step < len(levels) else 0.0)
        return {self.drive_role: command, self.other_drive: 0.0}


def steady_velocities(
    t: np.ndarray, position: np.ndarray, break_away_at_s: float, experiment: FrictionExperiment
) -> list[float]:
    """Least-squares slope of the position over the last `measure_s` of each step."""
    velocities = []
    for i in range(len(experiment.step_levels)):
        end = break_away_at_s + (i + 1) * experiment.step_hold_s
        window = (t >= end - experiment.measure_s) & (t < end) & np.isfinite(position)
        if window.sum() < 3:
            raise ValueError(f"step {i}: too few samples to measure a velocity")
        velocities.append(float(np.polyfit(t[window], position[window], 1)[0]))
    return velocities


@dataclass(frozen=True)
class IdentifiedFriction:
    axis: str
    direction: int
    stiction: float  # PWM#, magnitude
    coulomb: float  # PWM#, magnitude
    gain: float  # (m/s)/PWM#
    velocities_m_s: list[float]


def identify_from_trace(
    axis: str, direction: int, law: BreakAwayThenSteps, t: np.ndarray, position: np.ndarray,
    experiment: FrictionExperiment,
) -> IdentifiedFriction:
    if law.break_away_at_s is None:
        raise ValueError(f"axis {axis} did not break away below {experiment.ramp_limit} PWM#")
    velocities = steady_velocities(t, position, law.break_away_at_s, experiment)
    levels = np.array(experiment.step_levels)
    slope, intercept = np.polyfit(levels, direction * np.array(velocities), 1)  # |v| = K (|u| - F_c)
    return IdentifiedFriction(
        axis=axis, direction=direction, stiction=abs(law.break_away_command), coulomb=float(-intercept / slope),
        gain=float(slope), velocities_m_s=velocities,
    )


def identify_all(
    config: XYControllerConfig, cbus: ControllerBus, pacing: Pacing, stop: Callable[[], bool],
    experiment: FrictionExperiment = FrictionExperiment(),
) -> list[dict]:
    run_config = replace(config, scenario=replace(config.scenario, duration_s=experiment.duration_s()))
    count_m = {axis: signal_scale(config, config.sensors[pos].message, config.sensors[pos].signal)
               for axis, (pos, _) in AXES.items()}
    command_step = {axis: signal_scale(config, config.drives[drive].command_message, config.drives[drive].setpoint_signal)
                    for axis, (_, drive) in AXES.items()}
    identified = []
    for axis in AXES:
        for direction in (1, -1):
            log.info("axis %s, direction %+d: ramp to break-away, then %d steps", axis, direction, len(experiment.step_levels))
            law = BreakAwayThenSteps(axis, direction, experiment, count_m[axis], command_step[axis])
            run = ControlLoop(run_config, cbus, law, lambda t: {}, pacing, should_stop=stop).run()
            if run.outcome is not Outcome.COMPLETED:
                raise RuntimeError(f"axis {axis} {direction:+d}: run ended with {run.outcome.value}: {run.reason}")
            position = np.asarray(run.trace.measured[AXES[axis][0]], dtype=float)
            try:
                result = identify_from_trace(axis, direction, law, np.asarray(run.trace.t), position, experiment)
            except ValueError as exc:
                raise RuntimeError(str(exc)) from None
            log.info("axis %s %+d: stiction %.2f, Coulomb %.2f PWM#, K %.4g (m/s)/PWM#",
                     axis, direction, result.stiction, result.coulomb, result.gain)
            identified.append(asdict(result))
    return identified


def model_levels(config: XYControllerConfig) -> dict:
    """The levels the controller's config holds, to read the identified ones against."""
    return {axis: {"gain": m.gain, **asdict(m.friction)} for axis, m in config.axes.items()}
