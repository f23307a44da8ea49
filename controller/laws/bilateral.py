"""Acceleration-based four-channel bilateral control (paper 001, Sect. 3.3-3.4).

A master and a slave, each made a nominal inertia by its disturbance observer, and each with
a reaction-torque observer. The control targets are position tracking and the law of action
and reaction (eqs (19)-(20)):

    theta_m - theta_s = 0            (the differential mode)
    tau_m   + tau_s   = 0            (the common mode)

in the modal space of the Hadamard transform, common = master + slave, differential =
master - slave (eq. (24)'s T_JM). Each mode gets its own controller, position in the
differential mode and force in the common mode (eq. (25)):

    a_diff = K_p (0 - d) + K_v (0 - d')            d = theta_m - theta_s
    a_com  = C_f (0 - (tau_m + tau_s))

and the modal accelerations go back to the actuators by the inverse transform, a_m = (a_com +
a_diff) / 2, a_s = (a_com - a_diff) / 2. Angles and torques are both taken positive in the same
direction on both sides, and the reaction torques are what the environment (the operator, the
load) applies to each side, as the RTOB estimates them.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class BilateralGains:
    position: float  # K_p, 1/s^2
    velocity: float  # K_v, 1/s
    force: float  # C_f, (rad/s^2) per N m: the force gain over the nominal inertia


@dataclass(frozen=True)
class Side:
    """One side of the bilateral pair as the controller knows it this period."""

    angle: float  # rad
    velocity: float  # rad/s (estimated from the encoder)
    reaction: float  # N m: the environment's torque on this side (RTOB)


def to_modes(master: float, slave: float) -> tuple[float, float]:
    """(common, differential)."""
    return master + slave, master - slave


def from_modes(common: float, differential: float) -> tuple[float, float]:
    """(master, slave): the inverse of to_modes."""
    return 0.5 * (common + differential), 0.5 * (common - differential)


def bilateral_accelerations(gains: BilateralGains, master: Side, slave: Side) -> tuple[float, float]:
    """The acceleration references (master, slave) of one period."""
    _, position_error = to_modes(master.angle, slave.angle)
    _, velocity_error = to_modes(master.velocity, slave.velocity)
    force_sum, _ = to_modes(master.reaction, slave.reaction)
    differential = -(gains.position * position_error + gains.velocity * velocity_error)
    common = -gains.force * force_sum
    return from_modes(common, differential)
