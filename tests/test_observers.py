"""The DOB and RTOB (controller/laws/observers.py) and the four-channel bilateral law
(controller/laws/bilateral.py) against simulated motors: the DOB estimates a known disturbance,
the RTOB a known load torque without the friction it knows, acceleration control makes a
disturbed motor follow its reference, and a bilateral pair tracks positions and balances
action and reaction against an environment.

The motors are simulated with many sub-steps per control period and a zero-order hold on the
command, as a drive applies it; velocities come from quantised encoder counts where a test says so.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import pytest

from controller.laws.bilateral import BilateralGains, Side, bilateral_accelerations, from_modes, to_modes
from controller.laws.observers import AccelerationControl, DisturbanceObserver, NominalMotor, ReactionTorqueObserver
from controller.laws.velocity import BackwardDifference

PERIOD = 1e-3
SUBSTEPS = 50
J = 2e-3  # kg m^2: a motor with a small link on it
CUTOFF = 300.0  # rad/s


@dataclass
class SimulatedMotor:
    """J theta'' = tau - b theta' - tau_c sign-ish(theta') - tau_external, the command held over a period."""

    inertia: float = J
    viscous: float = 0.0
    coulomb: float = 0.0
    angle: float = 0.0
    velocity: float = 0.0

    def period(self, torque: float, external: callable) -> None:
        h = PERIOD / SUBSTEPS
        for _ in range(SUBSTEPS):
            friction = self.viscous * self.velocity + self.coulomb * max(-1.0, min(1.0, self.velocity / 1e-2))
            acceleration = (torque - friction - external(self.angle, self.velocity)) / self.inertia
            self.velocity += h * acceleration
            self.angle += h * self.velocity

    def counts(self, resolution: float) -> float:
        return round(self.angle / resolution) * resolution


def test_the_dob_estimates_a_constant_disturbance_with_its_own_time_constant():
    motor, observer = SimulatedMotor(), DisturbanceObserver(NominalMotor(J), CUTOFF, PERIOD)
    disturbance, torque = 0.02, 0.05
    estimates = []
    for k in range(200):
        estimates.append(observer.observe(motor.velocity))
        observer.applied(torque)
        motor.period(torque, lambda angle, velocity: disturbance)
    # The first period has no velocity before it; from then on the filter sees the disturbance
    # itself, so the estimate is the discrete first-order step response exactly.
    pole = math.exp(-CUTOFF * PERIOD)
    assert estimates == pytest.approx([(1 - pole**k) * disturbance for k in range(200)], rel=1e-9, abs=1e-15)
    assert estimates[-1] == pytest.approx(disturbance, rel=1e-9)


def test_the_rtob_sees_the_load_and_not_the_friction_it_knows_and_the_dob_sees_both():
    plant = NominalMotor(J, viscous=2e-4, coulomb=3e-3)
    motor = SimulatedMotor(viscous=plant.viscous, coulomb=plant.coulomb)
    dob, rtob = DisturbanceObserver(plant, CUTOFF, PERIOD), ReactionTorqueObserver(plant, CUTOFF, PERIOD)
    load = 0.01
    for k in range(400):
        torque = 0.03 + 0.01 * math.sin(2 * math.pi * 2 * k * PERIOD)  # always moving forward
        dob.observe(motor.velocity), rtob.observe(motor.velocity)
        dob.applied(torque), rtob.applied(torque)
        motor.period(torque, lambda angle, velocity: load)
    friction = plant.friction(motor.velocity)
    assert rtob.estimate == pytest.approx(load, rel=0.02)
    assert dob.estimate == pytest.approx(load + friction, rel=0.02)
    assert friction > 0.2 * load  # the two differ by more than the tolerance


def test_with_encoder_counts_the_dob_still_finds_the_disturbance():
    motor, observer = SimulatedMotor(), DisturbanceObserver(NominalMotor(J), CUTOFF, PERIOD)
    velocity = BackwardDifference(window=2, period_s=PERIOD)
    resolution = 2 * math.pi / 4096  # a 1024-line encoder, quadrature
    disturbance, torque, estimates = 0.02, 0.05, []
    for k in range(1200):
        estimates.append(observer.observe(velocity.update(motor.counts(resolution))))
        observer.applied(torque)
        motor.period(torque, lambda angle, v: disturbance)
    # Quantisation makes each estimate noisy (a count over a period is a large acceleration);
    # the noise averages out, the disturbance does not.
    assert sum(estimates[-800:]) / 800 == pytest.approx(disturbance, rel=0.05)


def test_acceleration_control_makes_a_disturbed_motor_follow_its_reference():
    motor, control = SimulatedMotor(viscous=1e-4), AccelerationControl(NominalMotor(J), CUTOFF, PERIOD)
    reference = 50.0  # rad/s^2
    velocities = []
    for k in range(500):
        torque = control.torque(motor.velocity, reference)
        motor.period(torque, lambda angle, v: 0.01)  # a load the controller was not told of
        velocities.append(motor.velocity)
    achieved = (velocities[-1] - velocities[-101]) / (100 * PERIOD)
    assert achieved == pytest.approx(reference, rel=0.01)


def test_modes_invert():
    assert from_modes(*to_modes(0.3, -0.7)) == pytest.approx((0.3, -0.7))


def test_a_bilateral_pair_tracks_positions_and_balances_action_and_reaction():
    """The operator holds the master through a spring-damper to a slow sinusoid; the slave meets
    a stiff wall on its way. Positions agree, free and in contact; in contact the operator feels
    the wall: the master's reaction balances the slave's. (What is left of the sum is the pair's
    inertia over the force gain, which a slow motion keeps small, and the impacts' first
    milliseconds, faster than the force loop.)"""
    gains = BilateralGains(position=2500.0, velocity=100.0, force=3.0 / J)
    nominal = NominalMotor(J)
    master, slave = SimulatedMotor(), SimulatedMotor()
    sides = [(master, AccelerationControl(nominal, CUTOFF, PERIOD), ReactionTorqueObserver(nominal, CUTOFF, PERIOD)),
             (slave, AccelerationControl(nominal, CUTOFF, PERIOD), ReactionTorqueObserver(nominal, CUTOFF, PERIOD))]
    wall_at, free, contact = 0.4, [], []

    def operator(t):
        target = 0.6 * math.sin(2 * math.pi * 0.1 * t)
        return lambda angle, velocity: 0.5 * (angle - target) + 0.02 * velocity  # the hand on the master

    def wall(angle, velocity):
        return 20.0 * (angle - wall_at) + 0.05 * velocity if angle > wall_at else 0.0

    for k in range(12000):
        t = k * PERIOD
        known = [Side(m.angle, m.velocity, rtob.observe(m.velocity)) for m, _, rtob in sides]
        accelerations = bilateral_accelerations(gains, *known)
        for (motor, control, rtob), acceleration, external in zip(sides, accelerations, (operator(t), wall)):
            torque = control.torque(motor.velocity, acceleration)
            rtob.applied(torque)
            motor.period(torque, external)
        if k > 1000:
            row = (master.angle - slave.angle, known[0].reaction + known[1].reaction, known[1].reaction)
            (contact if slave.angle > wall_at + 1e-3 else free).append(row)
    assert free and contact
    assert max(abs(e) for e, _, _ in free) < 0.01 and max(abs(e) for e, _, _ in contact) < 0.01  # rad

    def rms(values):
        return math.sqrt(sum(v * v for v in values) / len(values))

    assert rms([s for _, s, _ in contact]) < 0.1 * rms([r for _, _, r in contact])
    deepest = max(r for _, _, r in contact)
    deep = [(s, r) for _, s, r in contact if r > 0.5 * deepest]
    assert rms([s for s, _ in deep]) < 0.02 * rms([r for _, r in deep])


@pytest.mark.parametrize("delay", [1, 2])
def test_over_a_delayed_bus_the_dob_pairs_each_velocity_change_with_the_torque_that_caused_it(delay):
    """Commands reach the motor `delay` periods late (a synchronous drive on a bus): a DOB that
    knows the delay estimates the disturbance under a varying command; one that does not takes
    the difference of two commands for a disturbance."""
    disturbance = 0.02
    torques = [0.05 * math.sin(2 * math.pi * 20 * k * PERIOD) for k in range(300)]
    errors = {}
    for assumed in (delay, 0):
        motor, observer = SimulatedMotor(), DisturbanceObserver(NominalMotor(J), CUTOFF, PERIOD, input_delay_periods=assumed)
        worst = 0.0
        for k, torque in enumerate(torques):
            estimate = observer.observe(motor.velocity)
            if k > 100:
                worst = max(worst, abs(estimate - disturbance))
            observer.applied(torque)
            motor.period(torques[k - delay] if k >= delay else 0.0, lambda angle, velocity: disturbance)
        errors[assumed] = worst
    assert errors[delay] < 1e-9  # the filter of an exact input: the disturbance itself
    assert errors[0] > 0.1 * disturbance
