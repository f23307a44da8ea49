"""The dual stage's actuators (paper 002): piezo stacks for the fine side, position-mode
ball-screw servos for the coarse side. Each is a small class of state advanced by the caller's
step; the mechanism that turns their positions into a pose is kinematics.py.

Fine (section 3.3, eq (7)): each piezo stack and its carriage is a mass-spring-damper driven by
the stack's free extension d V through the stack's stiffness,

    m X'' + c X' + k X = k (d V - H),

where H is the hysteresis of the stack (Bouc-Wen, off by default: H = 0). With H = 0 and the
voltage held over a step the solution is exact (zero-order hold). The hysteresis is
rate-independent, so it moves only when the voltage does: at each new voltage H is carried along
the voltage step by the Bouc-Wen law in the voltage domain (Low & Guo, J. Microelectromech.
Syst. 18(5), 2009, with n = 1),

    dH/dV = alpha d - beta sign(dV) H - gamma |H|.

Coarse (section 4.1, Table 2): a commercial drive in cyclic synchronous position mode. Its
own position PI on the motor encoder (quantised to the drive's resolution) commands a speed,
limited to the actuator's maximum; the speed loop follows it with a first-order lag; the nut
moves at that speed; the carriage follows the nut through the screw's play (the reversal error):
the platform's mass is negligible, so the carriage stays where the nut last pushed it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm

HYSTERESIS_SUBSTEPS_PER_VOLT = 4  # RK4 steps along a voltage step: 0.25 V each, well within the loop's width


@dataclass(frozen=True)
class BoucWen:
    """A piezo stack's hysteresis (dimensionless alpha; beta, gamma per volt)."""

    alpha: float
    beta: float
    gamma: float

    def carry(self, h: float, v_from: float, v_to: float, d: float) -> float:
        """H after the voltage moved from v_from to v_to (RK4 in the voltage domain)."""
        dv_total = v_to - v_from
        if dv_total == 0.0:
            return h
        n = max(1, math.ceil(abs(dv_total) * HYSTERESIS_SUBSTEPS_PER_VOLT))
        dv = dv_total / n
        direction = 1.0 if dv > 0 else -1.0

        def slope(h_: float) -> float:
            return self.alpha * d - self.beta * direction * h_ - self.gamma * abs(h_)

        for _ in range(n):
            k1 = slope(h)
            k2 = slope(h + 0.5 * dv * k1)
            k3 = slope(h + 0.5 * dv * k2)
            k4 = slope(h + dv * k3)
            h += dv * (k1 + 2 * k2 + 2 * k3 + k4) / 6.0
        return h


@dataclass(frozen=True)
class PiezoParams:
    mass: float  # m, kg
    damping: float  # c, N s/m
    stiffness: float  # k, N/m
    stroke_per_volt: float  # d, m/V: the stack's free extension per volt
    hysteresis: BoucWen | None = None


class PiezoStack:
    """One fine actuator: its extension X (m) and speed under a held voltage."""

    def __init__(self, params: PiezoParams, tick_s: float) -> None:
        self.tick_s = tick_s
        self.retune(params)
        self.position = 0.0
        self.velocity = 0.0
        self.hysteresis = 0.0  # H, m
        self._voltage = 0.0

    def retune(self, params: PiezoParams) -> None:
        """These parameters from now on (a fault's change); the stack's state goes on."""
        self.params = params
        m, c, k = params.mass, params.damping, params.stiffness
        A = np.array([[0.0, 1.0], [-k / m, -c / m]])
        B = np.array([0.0, k / m])  # input: the stack's free extension d V - H, m
        block = np.zeros((3, 3))
        block[:2, :2], block[:2, 2] = A, B
        ZOH = expm(self.tick_s * block)  # [[Phi, Gamma], [0, 1]]
        (self._p11, self._p12), (self._p21, self._p22) = ZOH[:2, :2].tolist()
        self._g1, self._g2 = ZOH[:2, 2].tolist()

    @property
    def voltage(self) -> float:
        return self._voltage

    def set_voltage(self, volts: float) -> None:
        """A new amplifier output; the hysteresis follows the step at once (rate-independent)."""
        bw = self.params.hysteresis
        if bw is not None:
            self.hysteresis = bw.carry(self.hysteresis, self._voltage, volts, self.params.stroke_per_volt)
        self._voltage = volts

    def advance(self, n_ticks: int) -> None:
        u = self.params.stroke_per_volt * self._voltage - self.hysteresis
        x, v = self.position, self.velocity
        for _ in range(n_ticks):
            x, v = self._p11 * x + self._p12 * v + self._g1 * u, self._p21 * x + self._p22 * v + self._g2 * u
        self.position, self.velocity = x, v


@dataclass(frozen=True)
class CoarseDriveParams:
    """A coarse actuator and its drive (Table 2; the drive's gains are chosen, see plant.toml)."""

    max_speed: float  # m/s
    resolution: float  # m: the drive's position feedback step
    play: float  # m: the reversal error between the nut and the carriage
    position_gain: float  # 1/s: the drive's position loop, proportional part
    position_integral: float  # 1/s^2: and its integral part
    speed_lag_s: float  # the closed speed loop's time constant
    stroke: float  # m, centred on home: the limit switches (Hall sensors) end the travel here


class CoarseAxis:
    """One coarse actuator under its drive: the target (CSP) is held between commands."""

    def __init__(self, params: CoarseDriveParams, tick_s: float) -> None:
        self.params = params
        self.tick_s = tick_s
        self._lag = math.exp(-tick_s / params.speed_lag_s)
        self.target = 0.0
        self.nut = 0.0  # m, the screw's nut (what the motor encoder measures)
        self.speed = 0.0  # m/s
        self.carriage = 0.0  # m, what the link's joint sees
        self._integral = 0.0  # of the position error, m s
        self.at_limit = False
        self.enabled = True  # False: the drive's loops are off and the screw holds the carriage

    def measured(self) -> float:
        """The drive's position feedback: the nut on the encoder's grid."""
        step = self.params.resolution
        return round(self.nut / step) * step

    def advance(self, n_ticks: int) -> None:
        if not self.enabled:  # a ball screw does not back-drive: nothing moves
            self.speed, self._integral, self.target = 0.0, 0.0, self.nut
            return
        p = self.params
        half_stroke, half_play = 0.5 * p.stroke, 0.5 * p.play
        for _ in range(n_ticks):
            error = self.target - self.measured()
            demand = p.position_gain * error + p.position_integral * self._integral
            command = min(max(demand, -p.max_speed), p.max_speed)
            if command == demand:  # no wind-up while the speed limit holds the loop
                self._integral += error * self.tick_s
            # The lagged speed and the distance it covers over the tick, both exact.
            self.nut += command * self.tick_s + (self.speed - command) * p.speed_lag_s * (1.0 - self._lag)
            self.speed = command + (self.speed - command) * self._lag
            self.at_limit = abs(self.nut) >= half_stroke
            if self.at_limit:
                self.nut = math.copysign(half_stroke, self.nut)
                self.speed = 0.0
            self.carriage = min(max(self.carriage, self.nut - half_play), self.nut + half_play)
