"""PID by pole assignment for the fine stage's nominal plants, and its discrete-time form.

Design (Goodwin, Graebe, Salgado, "Control System Design", ch. 7: PID synthesis by pole
assignment). For the plant 1/(m s^2 + c s + k) and the PID with a filtered derivative

    C(s) = (kd s^2 + kp s + ki) / (s (tau s + 1)),

the closed loop has the characteristic polynomial

    tau m s^4 + (tau c + m) s^3 + (tau k + c + kd) s^2 + (k + kp) s + ki.

Divided by tau m and matched to the monic s^4 + a3 s^3 + a2 s^2 + a1 s + a0 of the desired
poles, it gives in closed form

    tau = 1 / (a3 - c/m),  kd = tau m a2 - tau k - c,  kp = tau m a1 - k,  ki = tau m a0,

so a solution exists only when the poles' sum a3 exceeds the plant's own c/m.

Pole placement chosen for "10 Hz bandwidth" (`default_pole_set`)
---------------------------------------------------------------
Both loops get their dominant closed-loop dynamics at w_b = 2 pi f_b, from one family
(`bandwidth_poles`): a pair at w_b with damping zeta and a double real pole at r w_b.

    x loop (26):     zeta = 1,   r = 1   -> a quadruple pole at -w_b
    theta loop (27): zeta = 0.7, r = 4   -> w_b (-0.7 +- 0.714j), -4 w_b, -4 w_b

Why, from the options compared on Table 1 with controller/analysis/margins.py (full coupled
model, worst case over L_fx = 0, 0.033, 0.051, T = 1 ms, D = 1 ms) and a linear simulation
of the paper's 100 um x step (D = 0.3 ms; overshoot, peak force F_peak):

  option (x / theta)        x: |S|pk PM   GM    T-3dB  overshoot F_peak  theta: |S|pk PM   GM
  quad / quad               2.0 dB   66   23.7  9.7 Hz   1 %     4 N     10.7 dB  -37  3.0 dB
  (0.7,3) / (0.7,3)         2.8 dB   52   16.2  24 Hz   13 %    19 N      2.5 dB   74 14.4 dB
  (0.7,4) / (0.7,4)         3.1 dB   54   14.2  30 Hz   12 %    31 N      3.2 dB   62 13.5 dB
  quad / (0.7,4)  (chosen)  2.1 dB   72   23.9  9.7 Hz   0 %     4 N      3.3 dB   64 13.5 dB

(T-3dB: continuous, nominal plant. PM and GM: the crossing nearest the critical value; the
quadruple pole's -37 deg on theta, with a stable closed loop, means 37 deg of phase lead at
that crossover would reach -1: a fragile loop.)

* x: the quadruple pole is the only option whose T really has a 10 Hz bandwidth (9.7 Hz
  continuous, 10.3-11.8 Hz sampled with D = 0.3-1 ms); faster real poles bring the PID's
  zeros into play: T peaks and widens to 25-50 Hz, the step overshoots and the force kick
  grows 5-8x. It also keeps the x force spectrum low, where the CoR-driven L_fx = 0 has the
  smaller g21: with it the simulated theta peak orders as in the paper's Fig. 16 (37, 43,
  56 urad for L_fx = 0, 0.033, 0.051); with the wide x loops the order is lost.
* theta: the plant's own spring puts it at 17.4 Hz (zeta 0.07). Poles at or near w_b slow
  it down, which needs kp < 0: a PID with right-half-plane zeros (quadruple pole: |S| peak
  10.7 dB, 3 dB gain margin). With zeta = 0.7, kp > 0 needs r > 3.6; r = 4 is the round
  value just above (a minimum-phase PID); faster real poles cost |S| peak and gain margin.
  tau = 1.74 ms stays above the 1 ms period.

The -3 dB bandwidth of T this gives (continuous, nominal plant): 9.7 Hz on x. On theta
the PID's zeros are a lightly damped pair at 8.4 Hz (zeta 0.07), forced by pole placement
on a plant whose mode (17.4 Hz) is above the requested poles: T drops below -3 dB first at
4.4 Hz, notches to -19 dB at 8.4 Hz, recovers to -0.7 dB near 21 Hz and falls through
-3 dB again at 38 Hz. Theta's reference is zero in the paper, so its job is rejecting the
g21 coupling, which |S| (peak 3.3 dB) describes better than T.

Discretisation (`DiscretePid`)
------------------------------
The same C(s), rewritten in parallel form P + I/s + D s/(tau s + 1) (`PidGains.parallel`),
each part discretised with Tustin at the loop period, so the sum equals the bilinear
transform of C(s) (`discretize_pid`). Derivative on the error, as in the paper's
one-degree-of-freedom loop (Fig. 15). Anti-windup by conditional integration: when the
clamped output is saturated and the integrator's increment would push it further into the
limit, the increment is skipped. Chosen over back-calculation because it needs no tracking
time constant to tune and leaves the loop exactly linear while unsaturated.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np
from scipy import signal

# (damping, real-pole ratio) per loop: see the module docstring for the comparison
DEFAULT_POLE_PATTERNS: dict[str, tuple[float, float]] = {"x": (1.0, 1.0), "theta": (0.7, 4.0)}


@dataclass(frozen=True)
class PidGains:
    """Coefficients of C(s) = (kd s^2 + kp s + ki) / (s (tau s + 1)) (the design form)."""

    kp: float
    ki: float
    kd: float
    tau: float

    def tf(self) -> tuple[np.ndarray, np.ndarray]:
        """C(s) as (num, den), highest power first."""
        return np.array([self.kd, self.kp, self.ki]), np.array([self.tau, 1.0, 0.0])

    def parallel(self) -> "ParallelPid":
        """The same C(s) as P + I/s + D s/(tau s + 1)."""
        p = self.kp - self.ki * self.tau
        return ParallelPid(p=p, i=self.ki, d=self.kd - p * self.tau, tau=self.tau)


@dataclass(frozen=True)
class ParallelPid:
    """C(s) = p + i/s + d s/(tau s + 1)."""

    p: float
    i: float
    d: float
    tau: float


def bandwidth_poles(
    f_b: float, damping: float = 1.0, real_pole_ratio: float = 1.0
) -> tuple[complex, complex, complex, complex]:
    """Closed-loop poles for a bandwidth f_b [Hz]: pair at 2 pi f_b, double real pole faster."""
    if f_b <= 0 or damping <= 0 or real_pole_ratio <= 0:
        raise ValueError("bandwidth, damping and real-pole ratio must be positive")
    w = 2.0 * math.pi * f_b
    if damping < 1.0:
        wd = w * math.sqrt(1.0 - damping**2)
        pair = (complex(-damping * w, wd), complex(-damping * w, -wd))
    else:  # over-damped: two real poles with product w^2
        r = w * math.sqrt(damping**2 - 1.0)
        pair = (complex(-damping * w + r, 0.0), complex(-damping * w - r, 0.0))
    real = complex(-real_pole_ratio * w, 0.0)
    return pair[0], pair[1], real, real


def default_pole_set(f_b: float, loop: str) -> tuple[complex, complex, complex, complex]:
    """The chosen poles for bandwidth f_b [Hz] of the fine stage's "x" or "theta" loop."""
    try:
        damping, ratio = DEFAULT_POLE_PATTERNS[loop]
    except KeyError:
        raise ValueError(f"loop must be one of {sorted(DEFAULT_POLE_PATTERNS)}, not {loop!r}") from None
    return bandwidth_poles(f_b, damping, ratio)


def _monic_real_poly(poles: Sequence[complex]) -> np.ndarray:
    poly = np.poly(np.asarray(poles, dtype=complex))
    if np.max(np.abs(poly.imag)) > 1e-9 * np.max(np.abs(poly)):
        raise ValueError("poles must come in complex-conjugate pairs")
    return poly.real


def design_pid_by_pole_placement(plant_den: Sequence[float], poles: Sequence[complex]) -> PidGains:
    """PID gains placing the closed loop of 1/(m s^2 + c s + k) at the four given poles."""
    if len(plant_den) != 3 or plant_den[0] == 0:
        raise ValueError("plant_den must be [m, c, k] of a second-order plant, m != 0")
    if len(poles) != 4:
        raise ValueError("a PID with filtered derivative on a 2nd-order plant places 4 poles")
    if any(complex(q).real >= 0 for q in poles):
        raise ValueError("requested poles must be in the open left half-plane")
    m, c, k = (float(v) for v in plant_den)
    _, a3, a2, a1, a0 = _monic_real_poly(poles)
    excess = a3 - c / m
    if excess <= 0:
        raise ValueError(
            f"no PID with tau > 0 places these poles: their sum {-a3:.4g} must be below "
            f"-c/m = {-c / m:.4g} (the plant's own damping)"
        )
    tau = 1.0 / excess
    kp, ki, kd = tau * m * a1 - k, tau * m * a0, tau * m * a2 - tau * k - c
    return PidGains(kp=float(kp), ki=float(ki), kd=float(kd), tau=float(tau))


def closed_loop_characteristic(plant_den: Sequence[float], gains: PidGains) -> np.ndarray:
    """s (tau s + 1) (m s^2 + c s + k) + kd s^2 + kp s + ki, highest power first."""
    num, den = gains.tf()
    return np.polyadd(np.polymul(den, np.asarray(plant_den, dtype=float)), num)


def discretize_pid(gains: PidGains, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Tustin (bilinear) C(z) as (num, den) in z, highest power first, den monic."""
    if dt <= 0:
        raise ValueError("dt must be positive")
    num, den, _ = signal.cont2discrete(gains.tf(), dt, method="bilinear")
    num, den = np.ravel(num), np.ravel(den)
    return num / den[0], den / den[0]


class DiscretePid:
    """Tustin PID in parallel form with output clamping and conditional-integration anti-windup.

    State, all in units of the output:
      _integral  I-part output; Tustin: x[k] = x[k-1] + i dt/2 (e[k] + e[k-1]).
      _deriv     D-part output; Tustin of d s/(tau s + 1):
                 y[k] = alpha y[k-1] + beta (e[k] - e[k-1]),
                 alpha = (2 tau - dt)/(2 tau + dt), beta = 2 d/(2 tau + dt).
      _e_prev    e[k-1], shared by both (zero after reset: the zero state of C(z)).
    """

    def __init__(
        self,
        gains: PidGains,
        dt: float,
        u_min: float = -math.inf,
        u_max: float = math.inf,
    ) -> None:
        if dt <= 0:
            raise ValueError("dt must be positive")
        if not u_min < u_max:
            raise ValueError("u_min must be below u_max")
        if gains.tau <= 0:
            raise ValueError("the derivative filter needs tau > 0")
        self.gains = gains
        self.dt = dt
        self.u_min = u_min
        self.u_max = u_max
        par = gains.parallel()
        self._p = par.p
        self._i_half_dt = 0.5 * par.i * dt
        self._alpha = (2.0 * par.tau - dt) / (2.0 * par.tau + dt)
        self._beta = 2.0 * par.d / (2.0 * par.tau + dt)
        self.reset()

    def reset(self) -> None:
        """Back to the zero state (as after construction)."""
        self._integral = 0.0
        self._deriv = 0.0
        self._e_prev = 0.0
        self._t_prev: float | None = None
        self.saturated = False

    def update(self, t: float, error: float) -> float:
        """One loop period: the clamped command for this sample's error.

        t only guards the call order: the period is the fixed dt of the design, and two
        updates at one instant would integrate twice.
        """
        if self._t_prev is not None and not t > self._t_prev:
            raise ValueError(f"update at t={t} does not follow the previous t={self._t_prev}")
        self._t_prev = t
        increment = self._i_half_dt * (error + self._e_prev)
        self._deriv = self._alpha * self._deriv + self._beta * (error - self._e_prev)
        self._e_prev = error
        base = self._p * error + self._deriv
        u = base + self._integral + increment
        winding_up = (u > self.u_max and increment > 0) or (u < self.u_min and increment < 0)
        if not winding_up:
            self._integral += increment
        u = base + self._integral
        self.saturated = not self.u_min <= u <= self.u_max
        return min(max(u, self.u_min), self.u_max)

    @property
    def integral(self) -> float:
        """The I-part's contribution to the output (for tests and telemetry)."""
        return self._integral
