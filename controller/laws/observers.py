"""The disturbance observer (DOB) and the reaction-torque observer (RTOB) of acceleration-based
motion control (Ohnishi; paper 001, eqs (16)-(18)), discrete, from what a controller has: the
velocity it estimates from the encoder and the torque it commanded.

A motor J theta'' = tau_ref - tau_dis, with tau_ref = K_t I_ref. With the nominal inertia J_n
the observer takes the torque the commanded torque did not turn into acceleration,

    tau_dis = tau_ref - J_n theta''

and low-passes it at the observer's cut-off g: tau_dis_hat = g / (s + g) tau_dis (eq. (17)).
Discretely, over one period T with the command held, J_n (omega_k - omega_{k-1}) / T is what
the last command and the disturbance together did, so the first-order filter (exact for a
held input: a = exp(-g T)) runs on

    u_k = tau_ref_{k-1} - J_n (omega_k - omega_{k-1}) / T

which is the disturbance itself, with no lag of its own, whenever it stayed constant over the
period and J_n = J. The RTOB is the same observer with the identified internal disturbance
(viscous and Coulomb friction at the motor) taken out of u_k: what is left is the torque the
environment (a load, an operator, a gear train) applies, the reaction the bilateral law uses.

Over a bus, a command takes effect some periods after it was computed (a synchronous drive
applies it at the next SYNC): the velocity change over the last period is then the effect of
the torque commanded `input_delay_periods` before the last one, and the observer pairs it with
that one, or it would take the difference of two commands for a disturbance.

Acceleration control (eq. (18)) then commands tau_ref = J_n theta''_ref + tau_dis_hat: the
motor behaves as the nominal inertia whatever the disturbance, up to the observer's band.
Time is the caller's: one `observe` (and one `applied`) per control period, in order.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass


@dataclass(frozen=True)
class NominalMotor:
    """What the controller assumes of one motor, at its shaft."""

    inertia: float  # kg m^2, J_n
    viscous: float = 0.0  # N m s / rad: identified viscous friction (the RTOB takes it out)
    coulomb: float = 0.0  # N m: identified Coulomb friction (the RTOB takes it out)
    coulomb_velocity: float = 1e-2  # rad/s: below this the Coulomb estimate fades in linearly

    def friction(self, velocity: float) -> float:
        """The identified internal friction torque at `velocity` (what the RTOB removes)."""
        coulomb = self.coulomb * max(-1.0, min(1.0, velocity / self.coulomb_velocity))
        return self.viscous * velocity + coulomb


class DisturbanceObserver:
    """tau_dis_hat from the velocity and the last commanded torque (module docstring)."""

    def __init__(self, motor: NominalMotor, cutoff_rad_s: float, period_s: float, input_delay_periods: int = 0):
        if not (cutoff_rad_s > 0 and period_s > 0 and motor.inertia > 0):
            raise ValueError("observer cut-off, period and nominal inertia must be positive")
        if input_delay_periods < 0:
            raise ValueError(f"input delay must be >= 0 periods, got {input_delay_periods}")
        self.motor, self.cutoff_rad_s, self.period_s = motor, cutoff_rad_s, period_s
        self.input_delay_periods = input_delay_periods
        self._pole = math.exp(-cutoff_rad_s * period_s)
        self.reset()

    def reset(self) -> None:
        self.estimate = 0.0
        self._last_velocity: float | None = None
        # The torques commanded, oldest first: the first is the one that acted over the last period.
        self._torques = deque([0.0] * (self.input_delay_periods + 1), maxlen=self.input_delay_periods + 1)

    def observe(self, velocity: float) -> float:
        """The estimate after this period's velocity, from the torque that acted over the period."""
        if self._last_velocity is not None:
            acceleration = (velocity - self._last_velocity) / self.period_s
            unexplained = self._torques[0] - self.motor.inertia * acceleration - self._known(velocity)
            self.estimate = self._pole * self.estimate + (1.0 - self._pole) * unexplained
        self._last_velocity = velocity
        return self.estimate

    def applied(self, torque: float) -> None:
        """The torque commanded this period (an `observe` input_delay_periods + 1 later sees its effect)."""
        self._torques.append(torque)

    def _known(self, _velocity: float) -> float:
        return 0.0  # the DOB estimates every disturbance, friction included


class ReactionTorqueObserver(DisturbanceObserver):
    """The external (reaction) torque: the DOB's estimate without the identified friction."""

    def _known(self, velocity: float) -> float:
        return self.motor.friction(velocity)


class AccelerationControl:
    """A motor made to follow an acceleration reference: tau_ref = J_n a_ref + tau_dis_hat."""

    def __init__(self, motor: NominalMotor, cutoff_rad_s: float, period_s: float, input_delay_periods: int = 0):
        self.observer = DisturbanceObserver(motor, cutoff_rad_s, period_s, input_delay_periods)

    def reset(self) -> None:
        self.observer.reset()

    def torque(self, velocity: float, acceleration_ref: float, limit: float = math.inf) -> float:
        """This period's torque command, from this period's velocity estimate, clamped to the
        drive's `limit` (the observer is told the clamped torque: what the drive gets)."""
        command = self.observer.motor.inertia * acceleration_ref + self.observer.observe(velocity)
        command = min(max(command, -limit), limit)
        self.observer.applied(command)
        return command
