"""The backlash pair's master side (paper 001): a direct-drive motor held by an operator's hand.

The slave side, two geared motors on one output with backlash, is the shared
emulator/physics/backlash.py. The master has no gear: one inertia with viscous friction,
driven by its motor and by the hand. The hand is modelled, so that an experiment runs
unattended and reproducibly: a spring-damper from the master to a set-point the operator moves
on a sinusoid,

    J_m theta''  = tau_motor - b_m theta' + k_h (r(t) - theta) - c_h theta',
    r(t)         = A sin(2 pi f t),

which is how bilateral-control papers model a human arm over a few hertz (a stiffness and a
damping about a moving intention). Time is the caller's: `advance` takes the time and a step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class Operator:
    """The hand on the master: a spring-damper to a sinusoidal set-point."""

    amplitude_rad: float  # A, at the master
    frequency_hz: float  # f
    stiffness: float  # k_h, N m / rad
    damping: float  # c_h, N m s / rad

    def set_point(self, t: float) -> float:
        return self.amplitude_rad * math.sin(2.0 * math.pi * self.frequency_hz * t)

    def torque(self, t: float, angle: float, velocity: float) -> float:
        """What the hand applies to the master (N m)."""
        return self.stiffness * (self.set_point(t) - angle) - self.damping * velocity


@dataclass(frozen=True)
class MasterState:
    angle: float = 0.0  # rad
    velocity: float = 0.0  # rad/s


@dataclass(frozen=True)
class Master:
    """The direct-drive master motor, at its shaft."""

    inertia: float  # kg m^2
    viscous: float  # N m s / rad

    def acceleration(self, motor_torque: float, hand_torque: float, velocity: float) -> float:
        return (motor_torque + hand_torque - self.viscous * velocity) / self.inertia

    def advance(self, state: MasterState, motor_torque: float, operator: Operator, t: float, h: float) -> MasterState:
        """One RK4 step of h from time t, the motor torque held, the hand's set-point moving."""

        def derivative(time: float, angle: float, velocity: float) -> tuple[float, float]:
            hand = operator.torque(time, angle, velocity)
            return velocity, self.acceleration(motor_torque, hand, velocity)

        x, v = state.angle, state.velocity
        k1 = derivative(t, x, v)
        k2 = derivative(t + 0.5 * h, x + 0.5 * h * k1[0], v + 0.5 * h * k1[1])
        k3 = derivative(t + 0.5 * h, x + 0.5 * h * k2[0], v + 0.5 * h * k2[1])
        k4 = derivative(t + h, x + h * k3[0], v + h * k3[1])
        return MasterState(x + h / 6.0 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0]),
                           v + h / 6.0 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1]))
