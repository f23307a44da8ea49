"""Twist control of two counter-operating geared drives on one joint (paper 001, Sect. 3.4).

Two identical geared motors drive one output. Both angles and torques are taken positive in the
joint's direction (a motor mounted the other way has its signs turned by its mapping), so each
motor's reaction torque (its RTOB: what the gear train applies back on it) is positive while it
pushes its gear's positive flank. The pair's modes (eqs (21)-(23), signs reconstructed):

    joint  = (theta_1 + theta_2) / 2          tau_joint = tau_1 + tau_2   (the load the pair carries)
    twist  = (theta_1 - theta_2) / 2          tau_twist = (tau_1 - tau_2) / 2

so tau_1 = tau_twist + tau_joint / 2 and tau_2 = -tau_twist + tau_joint / 2. Both trains stay
engaged, train 1 on its positive flank and train 2 on its negative one, while tau_twist >
|tau_joint| / 2: the twist must grow with the load. That is the paper's modulus of the
response (the absolute value fed to the twist controller): the twist target is

    tau_twist_target = tau_twist_cmd + K_twist |tau_joint|

and with K_twist >= 1/2 no load opens either train's backlash. The twist mode is force
controlled in acceleration like the bilateral common mode, a_twist = C_twist (target -
tau_twist); the joint's acceleration comes from the bilateral law, and the motors get
a_1 = a_joint + a_twist, a_2 = a_joint - a_twist. Every loop is negative feedback: a positive
twist acceleration drives motor 1 forward and motor 2 back into their flanks, which raises
tau_twist.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class TwistGains:
    force: float  # C_twist, (rad/s^2) per N m
    load_share: float  # K_twist: twist added per N m of joint torque (>= 0.5 keeps both trains engaged)
    command: float  # N m at each motor: the twist kept with no load


def pair_to_modes(first: float, second: float) -> tuple[float, float]:
    """Two motors' angles (or velocities) as (joint, twist)."""
    return 0.5 * (first + second), 0.5 * (first - second)


def pair_torques_to_modes(first: float, second: float) -> tuple[float, float]:
    """Two motors' reaction torques as (joint: their sum, twist: half their difference)."""
    return first + second, 0.5 * (first - second)


def pair_from_modes(joint: float, twist: float) -> tuple[float, float]:
    """Joint and twist accelerations as the two motors' (the inverse of pair_to_modes)."""
    return joint + twist, joint - twist


def twist_acceleration(gains: TwistGains, twist_reaction: float, joint_reaction: float) -> float:
    """The twist mode's acceleration reference of one period."""
    target = gains.command + gains.load_share * abs(joint_reaction)
    return gains.force * (target - twist_reaction)
