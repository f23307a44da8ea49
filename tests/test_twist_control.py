"""Twist control keeps both gear trains of the backlash pair engaged (paper 001); one slave motor
alone lets the backlash open at every reversal.

An in-process closed loop at 1 kHz, no bus and no delay: the controller's shared laws
(observers, bilateral, twist) against the emulator's geared-joint physics, velocities from
encoder counts, each torque held over its period. The operator holds the direct-drive master
through a spring-damper to a sinusoid. The parameters are chosen, not the paper's (its Table 3
was lost), the same as rigs/backlash_pair/plant.toml's; the rig through the bus, with a period
of command delay, is tests/test_backlash_rig.py.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import pytest

from controller.laws.bilateral import BilateralGains, Side, bilateral_accelerations
from controller.laws.observers import AccelerationControl, NominalMotor, ReactionTorqueObserver
from controller.laws.twist import TwistGains, pair_from_modes, pair_to_modes, pair_torques_to_modes, twist_acceleration
from controller.laws.velocity import BackwardDifference
from emulator.physics.backlash import GearedJoint, Load, Mesh, Rotor, Wall

PERIOD, PLANT_STEPS = 1e-3, 20
RATIO, BACKLASH = 43.0, math.radians(0.5)
ROTOR = Rotor(inertia=1.1e-6, viscous=1e-6)
MESH = Mesh(ratio=RATIO, backlash_rad=BACKLASH, stiffness=300.0, damping=0.1)
LOAD = Load(inertia=2e-3, viscous=1e-3, coulomb=0.02)
MASTER_INERTIA = 5e-6  # kg m^2: the direct-drive master with its knob
COUNTS_PER_REV = 4096  # every motor: a 1024-line encoder, quadrature
CUTOFF = 400.0  # rad/s, every observer
SLAVE_NOMINAL = NominalMotor(ROTOR.inertia + LOAD.inertia / RATIO**2, viscous=ROTOR.viscous)
MASTER_NOMINAL = NominalMotor(MASTER_INERTIA)
BILATERAL = BilateralGains(position=2500.0, velocity=100.0, force=1.0 / SLAVE_NOMINAL.inertia)
TWIST = TwistGains(force=1.0 / SLAVE_NOMINAL.inertia, load_share=1.0, command=2e-3)
OPERATOR_AMPLITUDE, OPERATOR_HZ, HAND_STIFFNESS, HAND_DAMPING = 3.0, 1.0, 5e-3, 2e-4
# The contact experiment's environment: a stiff wall the output meets two thirds of the way out.
WALL = Wall(angle=2.0 / RATIO, stiffness=50.0, damping=0.2)


def counts(angle: float) -> float:
    resolution = 2 * math.pi / COUNTS_PER_REV
    return round(angle / resolution) * resolution


@dataclass
class Master:
    angle: float = 0.0
    velocity: float = 0.0

    def period(self, torque: float, target: float) -> None:
        h = PERIOD / PLANT_STEPS
        for _ in range(PLANT_STEPS):
            hand = HAND_STIFFNESS * (target - self.angle) - HAND_DAMPING * self.velocity
            self.velocity += h * (torque + hand) / MASTER_INERTIA
            self.angle += h * self.velocity


@functools.lru_cache(maxsize=None)
def closed_loop(motors: int, contact: bool = False, seconds: float = 3.0) -> list[tuple[float, float, list[float], float]]:
    """(t, master angle - RATIO x output angle, the trains' mesh torques, the wall's torque) per period."""
    plant = GearedJoint([ROTOR] * motors, [MESH] * motors, LOAD, WALL if contact else None)
    state, master = plant.rest_state(), Master()
    velocity = [BackwardDifference(2, PERIOD) for _ in range(motors + 1)]  # master first
    rtob = [ReactionTorqueObserver(n, CUTOFF, PERIOD) for n in [MASTER_NOMINAL] + [SLAVE_NOMINAL] * motors]
    control = [AccelerationControl(n, CUTOFF, PERIOD) for n in [MASTER_NOMINAL] + [SLAVE_NOMINAL] * motors]
    rows = []
    for k in range(round(seconds / PERIOD)):
        t = k * PERIOD
        angles = [counts(master.angle)] + [counts(state[i]) for i in range(motors)]
        velocities = [v.update(a) for v, a in zip(velocity, angles)]
        reactions = [observer.observe(v) for observer, v in zip(rtob, velocities)]
        if motors == 2:
            slave = Side(pair_to_modes(*angles[1:])[0], pair_to_modes(*velocities[1:])[0],
                         pair_torques_to_modes(*reactions[1:])[0])
        else:
            slave = Side(angles[1], velocities[1], reactions[1])
        a_master, a_joint = bilateral_accelerations(BILATERAL, Side(angles[0], velocities[0], reactions[0]), slave)
        if motors == 2:
            joint_reaction, twist_reaction = pair_torques_to_modes(*reactions[1:])
            slave_accelerations = pair_from_modes(a_joint, twist_acceleration(TWIST, twist_reaction, joint_reaction))
        else:
            slave_accelerations = (a_joint,)
        torques = [c.torque(v, a) for c, v, a in zip(control, velocities, (a_master, *slave_accelerations))]
        for observer, torque in zip(rtob, torques):
            observer.applied(torque)
        master.period(torques[0], OPERATOR_AMPLITUDE * math.sin(2 * math.pi * OPERATOR_HZ * t))
        for _ in range(PLANT_STEPS):
            state = plant.advance(state, torques[1:], PERIOD / PLANT_STEPS).state
        rows.append((t, master.angle - RATIO * state[2 * motors], [plant.mesh_torque(state, i) for i in range(motors)],
                     plant.wall_torque(state)))
    return rows


def steady_cycle(rows):
    """The last operator cycle."""
    return [r for r in rows if r[0] >= rows[-1][0] - 1.0 / OPERATOR_HZ]


def peak_error(cycle) -> float:
    return max(abs(error) for _, error, _, _ in cycle)


@pytest.mark.parametrize("contact", [False, True], ids=["free", "contact"])
def test_with_twist_both_trains_stay_engaged_and_the_backlash_error_is_gone(contact):
    cycle = steady_cycle(closed_loop(motors=2, contact=contact))
    assert all(first > 0.0 and second < 0.0 for _, _, (first, second), _ in cycle)  # never a flank let go
    assert peak_error(cycle) < 0.25 * RATIO * BACKLASH
    assert any(wall != 0.0 for *_, wall in cycle) == contact  # the contact experiment does touch the wall


@pytest.mark.parametrize("contact", [False, True], ids=["free", "contact"])
def test_one_slave_motor_alone_opens_the_backlash_at_every_reversal(contact):
    cycle = steady_cycle(closed_loop(motors=1, contact=contact))
    torques = [tau for _, _, (tau,), _ in cycle]
    assert any(t > 0.0 for t in torques) and any(t < 0.0 for t in torques) and any(t == 0.0 for t in torques)
    assert peak_error(cycle) > 0.3 * RATIO * BACKLASH


@pytest.mark.parametrize("contact", [False, True], ids=["free", "contact"])
def test_the_twist_cuts_the_backlash_error_by_the_papers_factor_or_more(contact):
    """Paper 001: free motion about 0.3 rad conventional against under 0.1 rad proposed, contact
    about 0.5 against 0.15 rad: three times or more."""
    conventional = peak_error(steady_cycle(closed_loop(motors=1, contact=contact)))
    proposed = peak_error(steady_cycle(closed_loop(motors=2, contact=contact)))
    assert proposed < conventional / 3
