"""The backlash pair's control law (paper 001): acceleration-based 4-channel bilateral control
between the master and the slave joint, with twist control of the slave pair (proposed) or one
slave motor alone (conventional), from the same code.

Per period: each motor's velocity from its encoder counts, its reaction torque (RTOB), the
bilateral accelerations (controller/laws/bilateral.py) with the slave side the pair's joint
mode (controller/laws/twist.py), the twist acceleration on the twist mode, and each motor's
torque by acceleration control (its DOB), clamped to the drives' limit. Angles and torques
of both slave motors are taken positive in the joint's direction.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from controller.laws.bilateral import Side, bilateral_accelerations
from controller.laws.observers import AccelerationControl, ReactionTorqueObserver
from controller.laws.twist import pair_from_modes, pair_to_modes, pair_torques_to_modes, twist_acceleration
from controller.laws.velocity import BackwardDifference
from controller.rigs.backlash_pair.config import ANGLE_OF, MASTER, BacklashControllerConfig


@dataclass
class ReactionLog:
    """What the law estimated each period, for the action-reaction residual and the twist."""

    t: list[float] = field(default_factory=list)  # the law's time (a cycle without feedback has no row)
    master: list[float] = field(default_factory=list)  # N m: the operator on the master (RTOB)
    slave: list[float] = field(default_factory=list)  # N m: the environment on the slave joint
    twist: list[float] = field(default_factory=list)  # N m: the pair's twist torque (proposed only)

    def append(self, t: float, master: float, slave: float, twist: float | None) -> None:
        self.t.append(t)
        self.master.append(master)
        self.slave.append(slave)
        if twist is not None:
            self.twist.append(twist)


class BilateralLaw:
    def __init__(self, config: BacklashControllerConfig):
        self.config = config
        period, cutoff, delay = config.timing.period_s, config.observer_cutoff_rad_s, config.observer_input_delay_periods
        self.roles = (MASTER, *config.slave_roles)
        nominal = {role: config.master_nominal if role == MASTER else config.slave_nominal for role in self.roles}
        self.velocity = {role: BackwardDifference(config.velocity_window, period) for role in self.roles}
        self.reaction = {role: ReactionTorqueObserver(nominal[role], cutoff, period, delay) for role in self.roles}
        self.control = {role: AccelerationControl(nominal[role], cutoff, period, delay) for role in self.roles}
        self.log = ReactionLog()

    def reset(self) -> None:
        for role in self.roles:
            self.velocity[role].reset()
            self.reaction[role].reset()
            self.control[role].reset()
        self.log = ReactionLog()

    def update(self, t: float, references: dict[str, float], measurements: dict[str, float]) -> dict[str, float]:
        angles = {role: measurements[ANGLE_OF[role]] for role in self.roles}
        velocities = {role: self.velocity[role].update(angles[role]) for role in self.roles}
        reactions = {role: self.reaction[role].observe(velocities[role]) for role in self.roles}
        joint, twist_reaction = self._slave_joint(angles, velocities, reactions)
        master = Side(angles[MASTER], velocities[MASTER], reactions[MASTER])
        a_master, a_joint = bilateral_accelerations(self.config.bilateral, master, joint)
        accelerations = {MASTER: a_master, **self._slave_accelerations(a_joint, joint.reaction, twist_reaction)}
        self.log.append(t, reactions[MASTER], joint.reaction, twist_reaction)
        return {role: self._torque(role, velocities[role], accelerations[role]) for role in self.roles}

    def _slave_joint(self, angles: dict[str, float], velocities: dict[str, float],
                     reactions: dict[str, float]) -> tuple[Side, float | None]:
        """The slave side as the bilateral law sees it, and the pair's twist torque (None: one motor)."""
        slaves = self.roles[1:]
        if len(slaves) == 1:
            (only,) = slaves
            return Side(angles[only], velocities[only], reactions[only]), None
        joint_angle, _ = pair_to_modes(*(angles[r] for r in slaves))
        joint_velocity, _ = pair_to_modes(*(velocities[r] for r in slaves))
        joint_reaction, twist_reaction = pair_torques_to_modes(*(reactions[r] for r in slaves))
        return Side(joint_angle, joint_velocity, joint_reaction), twist_reaction

    def _slave_accelerations(self, a_joint: float, joint_reaction: float, twist_reaction: float | None) -> dict[str, float]:
        slaves = self.roles[1:]
        if twist_reaction is None:
            return {slaves[0]: a_joint}
        a_twist = twist_acceleration(self.config.twist, twist_reaction, joint_reaction)
        return dict(zip(slaves, pair_from_modes(a_joint, a_twist)))

    def _torque(self, role: str, velocity: float, acceleration: float) -> float:
        torque = self.control[role].torque(velocity, acceleration, self.config.command_limit)
        self.reaction[role].applied(torque)
        return torque

    def design(self) -> dict:
        """What the results record of the law."""
        c = self.config
        return {
            "configuration": c.configuration,
            "observer_cutoff_rad_s": c.observer_cutoff_rad_s,
            "observer_input_delay_periods": c.observer_input_delay_periods,
            "velocity_window": c.velocity_window,
            "master_nominal_inertia": c.master_nominal.inertia,
            "slave_nominal_inertia": c.slave_nominal.inertia,
            "bilateral": vars(c.bilateral),
            "twist": None if c.twist is None else vars(c.twist),
            "command_limit_nm": c.command_limit,
        }
