"""The backlash pair's design check: the bilateral law on the plant it was designed for.

The law makes each motor its nominal inertia (the DOB's J_n, viscous b_n) and closes the
position loop on the differential mode (master minus slave joint, paper 001 eq. (25)). The
check runs the law's own code (BilateralLaw, its command limit lifted, so linear) in closed
loop with those nominal motors, each sampled exactly (ZOH) with the analysis loop delay, from
an offset in the differential mode alone (master +d, every slave -d); its linear part: no
command limit, no Coulomb friction (in the motors or in what the RTOBs take out). The common mode and the
twist are force loops that close only through an environment (the operator, the wall); in
this model they are free, and that offset does not excite them. The loop being linear, the
offset's envelope goes as rho^k, rho the spectral radius of the modes it excites: estimated
from two late windows of the response. rho >= 1: the design is refused at start.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from canwire.config import ConfigError
from controller.analysis.margins import discretize_with_delay
from controller.laws.observers import NominalMotor
from controller.rigs.backlash_pair.config import ANGLE_OF, MASTER, BacklashControllerConfig
from controller.rigs.backlash_pair.law import BilateralLaw

RESPONSE_S = 2.0  # CHOSEN: the designed 50 rad/s mode decays by e^-100 in it; a slow one shows
OFFSET_RAD = 1e-3
FLOOR = 1e-12  # of the initial offset: below it the difference of two angles is rounding noise
MIN_WINDOW = 10  # periods


def differential_mode_radius(config: BacklashControllerConfig) -> float:
    """rho of the differential mode's closed loop: the envelope's decay (< 1) or growth per period."""
    period, delay = config.timing.period_s, config.timing.analysis_loop_delay_s
    # Linear: no command limit, no Coulomb friction (neither in the motors nor in what the RTOBs take out)
    config = replace(config, command_limit=math.inf, master_nominal=replace(config.master_nominal, coulomb=0.0),
                     slave_nominal=replace(config.slave_nominal, coulomb=0.0))
    law = BilateralLaw(config)
    roles = law.roles
    nominal = {role: config.master_nominal if role == MASTER else config.slave_nominal for role in roles}
    motors = {role: _sampled_motor(nominal[role], period, delay) for role in roles}
    state = {role: np.array([OFFSET_RAD if role == MASTER else -OFFSET_RAD, 0.0]) for role in roles}
    n_delay = motors[MASTER][3]
    torques = {role: [0.0] * (n_delay + 2) for role in roles}  # oldest first: u[k - n - 1], u[k - n], ...
    steps = round(RESPONSE_S / period)
    envelope = np.empty(steps)
    for k in range(steps):
        measured = {ANGLE_OF[role]: float(state[role][0]) for role in roles}
        commanded = law.update(k * period, {}, measured)
        slaves = [state[role][0] for role in roles[1:]]
        envelope[k] = abs(state[MASTER][0] - sum(slaves) / len(slaves))
        for role in roles:
            Ad, B_late, B_early, _ = motors[role]
            history = torques[role]
            history.append(commanded[role])
            history.pop(0)
            state[role] = Ad @ state[role] + B_late[:, 0] * history[-1 - n_delay] + B_early[:, 0] * history[-2 - n_delay]
    return _decay_per_period(envelope)


def _sampled_motor(motor: NominalMotor, period: float, delay: float):
    """theta'' = (tau - b theta') / J, sampled with the delay: (Ad, B_late, B_early, n)."""
    A = np.array([[0.0, 1.0], [0.0, -motor.viscous / motor.inertia]])
    B = np.array([[0.0], [1.0 / motor.inertia]])
    return discretize_with_delay(A, B, period, delay)


def _decay_per_period(envelope: np.ndarray) -> float:
    """The envelope's growth per period between the third and last quarters (their peaks) of
    the response above the floating-point floor (a decayed offset leaves rounding noise)."""
    if not np.all(np.isfinite(envelope)):
        return math.inf  # it grew past any float
    below = np.flatnonzero(envelope < FLOOR * envelope[0])
    quarter = (below[0] if below.size else envelope.size) // 4
    if quarter < MIN_WINDOW:
        return 0.0  # gone within a few periods
    earlier, later = envelope[2 * quarter:3 * quarter].max(), envelope[3 * quarter:4 * quarter].max()
    return float((later / earlier) ** (1.0 / quarter))


def refuse_unstable(config: BacklashControllerConfig) -> None:
    """A design whose own check finds its differential mode unstable is refused at start."""
    radius = differential_mode_radius(config)
    if radius >= 1.0:
        raise ConfigError(f"{config.path}: bilateral: the bilateral law's position (differential) mode is unstable on "
                          f"the nominal motors at period {config.timing.period_s:g} s with "
                          f"{config.timing.analysis_loop_delay_s:g} s of delay (timing.analysis_loop_delay_s): its "
                          f"offset grows {radius:.4f}x per period (bilateral.position_gain, bilateral.velocity_gain, "
                          f"observers.cutoff_rad_s)")
