"""The backlash pair's metrics over a steady operator cycle (paper 001's comparison).

- the backlash error: the master against the output at the motor scale, theta_m - N theta_o,
  from the emulator's true output angle (no encoder sits on the output);
- the master-slave tracking error the controller sees, theta_m - theta_s (encoders);
- the action-reaction residual |tau_m + tau_s| of the reaction-torque observers;
- each gear train's torque (true): does the train stay engaged, on which flank, for how long free;
- each motor's torque peak (the commands) and the wall's torque (contact).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from controller.loop import Trace
from controller.rigs.backlash_pair.config import ANGLE_OF, GEAR_TORQUES, MASTER, OUTPUT, WALL_TORQUE, BacklashControllerConfig
from controller.rigs.backlash_pair.law import ReactionLog


BAND_AVERAGE_S = 0.02  # the residual's in-band part: a 20 ms moving average (a notch at 50 Hz, flat to 5 Hz)


def moving_average(values: np.ndarray, samples: int) -> np.ndarray:
    """The mean of each sample's last `samples` (fewer at the start)."""
    sums = np.cumsum(np.concatenate([[0.0], values]))
    index = np.arange(values.size)
    counts = np.minimum(index + 1, samples)
    return (sums[index + 1] - sums[index + 1 - counts]) / counts


def window_of(t: Sequence[float], seconds: float, period_s: float) -> np.ndarray:
    """The samples of the last `seconds` (a mask)."""
    t = np.asarray(t, dtype=float)
    return t > t[-1] - seconds + 0.5 * period_s


def _peak_rms(values: np.ndarray) -> dict:
    values = values[np.isfinite(values)]
    if not values.size:
        raise ValueError("no valid sample in the steady window")
    return {"peak": float(np.max(np.abs(values))), "rms": float(np.sqrt(np.mean(values**2)))}


def joint_angle(config: BacklashControllerConfig, trace: Trace) -> np.ndarray:
    """The slave joint's angle as the encoders give it: the pair's mean, or the one motor's."""
    return np.mean([np.asarray(trace.measured[ANGLE_OF[r]], dtype=float) for r in config.slave_roles], axis=0)


def gear_engagement(torque: np.ndarray) -> dict:
    """One train's torque over the window: its range, the fraction of the time it pushed each
    flank or hung free in the play, and whether it stayed on one flank throughout."""
    torque = torque[np.isfinite(torque)]
    positive, negative = float(np.mean(torque > 0.0)), float(np.mean(torque < 0.0))
    return {"min_nm": float(np.min(torque)), "max_nm": float(np.max(torque)), "positive_fraction": positive,
            "negative_fraction": negative, "free_fraction": 1.0 - positive - negative,
            "engaged_throughout": positive == 1.0 or negative == 1.0}


def teleoperation_metrics(config: BacklashControllerConfig, trace: Trace, log: ReactionLog) -> dict:
    period, seconds = config.timing.period_s, config.scenario.steady_window_s
    if not trace.t or trace.t[-1] < seconds:
        raise ValueError(f"the run is shorter than the steady window ({seconds:g} s)")
    steady = window_of(trace.t, seconds, period)
    master = np.asarray(trace.measured[ANGLE_OF[MASTER]], dtype=float)
    output = np.asarray(trace.true[OUTPUT], dtype=float)
    metrics = {
        "window_s": seconds,
        "backlash_error_rad": _peak_rms((master - config.ratio * output)[steady]),
        "tracking_error_rad": _peak_rms((master - joint_angle(config, trace))[steady]),
        "gears": {f"train_{i + 1}": gear_engagement(np.asarray(trace.true[GEAR_TORQUES[i]], dtype=float)[steady])
                  for i in range(len(config.slave_roles))},
        "motor_torque_peak_nm": {role: float(np.nanmax(np.abs(np.asarray(trace.commands[role])[steady])))
                                 for role in trace.commands},
        "wall_torque_peak_nm": float(np.nanmax(np.abs(np.asarray(trace.true[WALL_TORQUE], dtype=float)[steady]))),
    }
    law_steady = window_of(log.t, seconds, period)
    master_reaction = np.asarray(log.master)
    residual = master_reaction + np.asarray(log.slave)
    metrics["action_reaction_residual_nm"] = _peak_rms(residual[law_steady])
    # The estimates carry the encoders' quantisation (one count of velocity change is 2.5 mN m
    # of inertia torque before the observer's filter); the operator's band is a few hertz.
    samples = max(1, round(BAND_AVERAGE_S / period))
    metrics["action_reaction_residual_in_band_nm"] = _peak_rms(moving_average(residual, samples)[law_steady])
    metrics["master_reaction_nm"] = _peak_rms(master_reaction[law_steady])
    metrics["backlash_error_in_plays"] = metrics["backlash_error_rad"]["peak"] / (config.ratio * config.backlash_rad)
    return metrics
