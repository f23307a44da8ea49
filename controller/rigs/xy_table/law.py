"""The XY table's control law (paper 003): a P servo per axis, plus the two modules the paper
combines, each switchable by config: friction compensation and Koren-Lo cross-coupling.

    u = Kp e  (+ cross-coupling correction)  (+ friction feed-forward on the result)

The servo gain is placed for each axis's own model: with Y/U = K/(s(tau s + 1)) under P control
the closed loop is tau s^2 + s + K Kp, whose damping is 1 / (2 sqrt(tau K Kp)); so
Kp = 1 / (4 zeta^2 tau K). The axes differ (tau 0.055 and 0.049 s), so do their lags: that
mismatch is the contour error cross-coupling is there to cut.
"""

from __future__ import annotations

import numpy as np

from canwire.config import ConfigError
from controller.analysis.margins import delayed_gain_loop_radius
from controller.rigs.xy_table.config import AXES, XYControllerConfig
from controller.rigs.xy_table.reference import ANGLE, RADIUS
from controller.laws.cross_coupling import ContourPoint, CrossCouplingController
from controller.laws.friction_compensation import friction_feedforward
from controller.laws.velocity import BackwardDifference


def servo_gain(gain: float, time_constant_s: float, damping: float) -> float:
    """Kp [PWM#/m] that gives the P-controlled axis the closed-loop damping `damping`."""
    return 1.0 / (4.0 * damping**2 * time_constant_s * gain)


def refuse_unstable(config: XYControllerConfig) -> None:
    """A servo whose own analysis says an axis's loop is unstable (its model K/(s(tau s + 1))
    sampled at the period, the P gain, the analysis delay) is refused at start: it would run, and
    diverge, on the machine. The servo loops only: cross-coupling and friction feed-forward act
    on the contour and on the velocity's sign, not in this linear check."""
    delay_s = config.timing.analysis_loop_delay_s
    for axis, m in config.axes.items():
        A = np.array([[0.0, 1.0], [0.0, -1.0 / m.time_constant_s]])
        B = np.array([[0.0], [m.gain / m.time_constant_s]])
        kp = servo_gain(m.gain, m.time_constant_s, config.servo_damping)
        radius = delayed_gain_loop_radius(A, B, np.array([[1.0, 0.0]]), kp, config.timing.period_s, delay_s)
        if radius >= 1.0:
            raise ConfigError(f"{config.path}: servo.damping: the {axis} axis's P servo (Kp {kp:.4g} PWM#/m) is unstable "
                              f"on its model at period {config.timing.period_s:g} s with {delay_s:g} s of delay "
                              f"(timing.analysis_loop_delay_s): spectral radius {radius:.3f}")


class ContouringLaw:
    def __init__(self, config: XYControllerConfig):
        self.config = config
        period = config.timing.period_s
        self.kp = {axis: servo_gain(m.gain, m.time_constant_s, config.servo_damping) for axis, m in config.axes.items()}
        self.friction = {axis: m.friction.scaled(config.friction_alpha) for axis, m in config.axes.items()}
        self.velocity = {axis: BackwardDifference(config.velocity_window, period) for axis in AXES}
        gains = config.cross_coupling
        self.cross_coupling = None if gains is None else CrossCouplingController(gains, period)

    def reset(self) -> None:
        for estimator in self.velocity.values():
            estimator.reset()
        if self.cross_coupling is not None:
            self.cross_coupling.reset()

    def update(self, t: float, references: dict[str, float], measurements: dict[str, float]) -> dict[str, float]:
        errors = {axis: references[pos] - measurements[pos] for axis, (pos, _) in AXES.items()}
        commands = {axis: self.kp[axis] * errors[axis] for axis in AXES}
        if self.cross_coupling is not None:
            point = ContourPoint(references[ANGLE], references[RADIUS])
            cx, cy = self.cross_coupling.update(errors["x"], errors["y"], point)
            commands["x"] += cx
            commands["y"] += cy
        out = {}
        for axis, (pos, drive) in AXES.items():
            velocity = self.velocity[axis].update(measurements[pos])
            u = commands[axis]
            if self.config.friction_alpha > 0.0:
                u += friction_feedforward(self.friction[axis], velocity, u, self.config.zero_velocity_band_m_s)
            out[drive] = min(max(u, -self.config.command_limit), self.config.command_limit)
        return out

    def design(self) -> dict:
        """What the results record of the law."""
        cc = self.config.cross_coupling
        return {
            "servo_kp_pwm_per_m": self.kp,
            "servo_damping": self.config.servo_damping,
            "friction_alpha": self.config.friction_alpha,
            "cross_coupling": None if cc is None else vars(cc),
            "velocity_window": self.config.velocity_window,
        }
