"""Nonlinear emulated physics of the fine stage: x_g1 and theta_y, paper 000 eqs (1)-(10).

Paper 000 is Ohnishi et al., "Decoupling Control Method for High-Precision Stages using
Multiple Actuators ...", IEEJ J. Industry Applications 5(2), 2016. Its Lagrangian (7) with
the dissipation (5) and the work (6) gives eqs (9)-(10):

    (M_x1 + M_x2) xdd + C_x1 xd + K_x1 x
        + M_x2 L_g2 (cos(th) thdd - sin(th) thd^2)                          = Q_x       (9)
    M_x2 L_g2 (xdd cos(th) - g sin(th) + L_g2 thdd cos^2(th)
        - L_g2 thd^2 sin(th) cos(th)) + J_thy thdd + C_thy thd + K_thy th    = Q_th      (10)

with x = x_g1, th = theta_y. The emulated stage has two x-VCMs at heights L_fx1, L_fx2 above
the centre of rotation (CoR), so by (6) applied per actuator the generalised forces are
    Q_x = f_x1 + f_x2,    Q_th = tau_y + (f_x1 L_fx1 + f_x2 L_fx2) cos(th).
With f_x1 = a f_x, f_x2 = (1 - a) f_x this is (6) with L_fx = a L_fx1 + (1 - a) L_fx2 (22).

The kinetic energy follows the paper's (3): only the horizontal velocity of the CoG (2)
enters it, hence the cos^2 in the pitch inertia. This module must not import the controller
package: the emulator is the "real machine" the controller's design model is tested against.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Callable, Mapping, Sequence

import numpy as np

STANDARD_GRAVITY = 9.81  # m/s^2

# State and input layout, documented once: x = [x_g1, theta_y, dx_g1, dtheta_y],
# u = [f_x1, f_x2, tau_y].
N_STATES = 4
N_INPUTS = 3


@dataclass(frozen=True)
class FineStagePhysicsParams:
    """Table 1 of paper 000 (SI units); L_fx is not here, the VCM heights are rig geometry."""

    M_x1: float  # mass of planar air bearing and air gyro [kg]
    C_x1: float  # viscosity in x_g1 [N/(m/s)]
    K_x1: float  # spring in x_g1 [N/m]
    M_x2: float  # mass of the fine stage [kg]
    J_thy: float  # moment of inertia of the fine stage [kg m^2]
    C_thy: float  # viscosity in theta_y [Nm/(rad/s)]
    K_thy: float  # spring in theta_y [Nm/rad]
    L_m: float  # CoR to measurement point of x_m [m]
    L_g2: float  # CoR to CoG of the fine stage [m]
    g: float = STANDARD_GRAVITY

    @classmethod
    def from_mapping(cls, values: Mapping[str, float]) -> "FineStagePhysicsParams":
        """Build from e.g. the parsed rigs/fine_stage/plant.toml; unknown or missing keys raise."""
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - names)
        if unknown:
            raise ValueError(f"unknown fine-stage parameter(s): {', '.join(unknown)}")
        missing = sorted(f.name for f in fields(cls) if f.name != "g" and f.name not in values)
        if missing:
            raise ValueError(f"missing fine-stage parameter(s): {', '.join(missing)}")
        return cls(**{k: float(v) for k, v in values.items()})


def _floats(v: np.ndarray | list[float]) -> list[float]:
    """Python floats of a vector: scalar arithmetic on them is cheaper than numpy at n = 4."""
    return v.tolist() if isinstance(v, np.ndarray) else [float(e) for e in v]


class FineStagePlant:
    """Eqs (9)-(10) as a first-order ODE  xdot = f(x, u), with its linearisation (11)-(12).

    State x = [x_g1, theta_y, dx_g1, dtheta_y]; input u = [f_x1, f_x2, tau_y] (N, N, Nm).
    """

    def __init__(self, params: FineStagePhysicsParams, actuation_heights: tuple[float, float]) -> None:
        L_fx1, L_fx2 = (float(h) for h in actuation_heights)
        self.params = params
        self.actuation_heights = (L_fx1, L_fx2)
        p = params
        # Constants of the hot path, as Python floats: scalar math beats numpy on 2x2 systems.
        self._m11 = p.M_x1 + p.M_x2
        self._ml = p.M_x2 * p.L_g2
        self._mll = p.M_x2 * p.L_g2**2
        self._mlg = p.M_x2 * p.L_g2 * p.g
        self._A, self._B = self._jacobian_at_origin()
        # Acceleration rows of (A, B) as tuples for the scalar residual.
        self._A_acc = tuple(tuple(float(v) for v in row) for row in self._A[2:])
        self._B_acc = tuple(tuple(float(v) for v in row) for row in self._B[2:])

    def accelerations_at(self, u: Sequence[float]) -> Callable[[float, float, float, float], tuple[float, float]]:
        """(xdd, thdd) of eqs (9)-(10) as a function of the state (x_g1, theta_y, dx_g1, dtheta_y)
        with u = (f_x1, f_x2, tau_y) held: the integrator calls it twice per substep, so the
        input's terms and the parameters are bound once here, as Python floats.

        M(th) [xdd, thdd] = rhs is solved with the analytic 2x2 inverse.
        """
        f1, f2, tau = (float(v) for v in u)
        L_fx1, L_fx2 = self.actuation_heights
        p = self.params
        force = f1 + f2  # Q_x
        moment_arm_force = f1 * L_fx1 + f2 * L_fx2  # the VCMs' share of Q_th, times cos(th)
        C_x1, K_x1, C_thy, K_thy, J_thy = p.C_x1, p.K_x1, p.C_thy, p.K_thy, p.J_thy
        m11, ml, mll, mlg = self._m11, self._ml, self._mll, self._mlg
        cos, sin = math.cos, math.sin

        def accelerations(x: float, th: float, xd: float, thd: float) -> tuple[float, float]:
            c, s = cos(th), sin(th)
            thd2 = thd * thd
            # Everything but the mass-matrix terms moved to the right-hand side.
            r1 = force - C_x1 * xd - K_x1 * x + ml * s * thd2
            r2 = tau + moment_arm_force * c - C_thy * thd - K_thy * th + mlg * s + mll * s * c * thd2
            m12 = ml * c
            m22 = J_thy + mll * c * c
            det = m11 * m22 - m12 * m12  # = (M1+M2) J + M1 M2 L^2 cos^2 > 0
            return (m22 * r1 - m12 * r2) / det, (m11 * r2 - m12 * r1) / det

        return accelerations

    def derivatives(self, t: float, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """xdot of eqs (9)-(10). Pure; t is unused (time-invariant) but kept for ODE solvers."""
        xg, th, xd, thd = _floats(x)
        xdd, thdd = self.accelerations_at(_floats(u))(xg, th, xd, thd)
        return np.array([xd, thd, xdd, thdd])

    def linearised(self) -> tuple[np.ndarray, np.ndarray]:
        """(A, B): the Jacobian of derivatives at x = 0, u = 0, i.e. eqs (11)-(12)."""
        return self._A.copy(), self._B.copy()

    def residual(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """derivatives(x, u) - A x - B u: the purely nonlinear part, O(|x|^2) at the origin."""
        xg, th, xd, thd = _floats(x)
        f1, f2, tau = _floats(u)
        xdd, thdd = self.accelerations_at((f1, f2, tau))(xg, th, xd, thd)
        (a0, a1, a2, a3), (b0, b1, b2, b3) = self._A_acc
        (c0, c1, c2), (d0, d1, d2) = self._B_acc
        # Position rows of A are exactly the velocities, so their residual is exactly zero.
        return np.array([
            0.0,
            0.0,
            xdd - (a0 * xg + a1 * th + a2 * xd + a3 * thd + c0 * f1 + c1 * f2 + c2 * tau),
            thdd - (b0 * xg + b1 * th + b2 * xd + b3 * thd + d0 * f1 + d1 * f2 + d2 * tau),
        ])

    def output_values(self, x: Sequence[float]) -> tuple[float, float]:
        """outputs() of one state as Python floats, for the emulator's sample of each period."""
        return x[0] + self.params.L_m * math.sin(x[1]), x[1]

    def outputs(self, x: np.ndarray) -> tuple[float | np.ndarray, float | np.ndarray]:
        """(x_m, theta_y), x_m = x_g1 + L_m sin(theta_y); (13) linearises it. Also takes (4, N)."""
        x = np.asarray(x)
        return x[0] + self.params.L_m * np.sin(x[1]), x[1]

    def _jacobian_at_origin(self) -> tuple[np.ndarray, np.ndarray]:
        """M0 qdd + C0 qd + K0 q = F0 u from (11)-(12), in first-order form."""
        p = self.params
        L_fx1, L_fx2 = self.actuation_heights
        M0 = np.array([[self._m11, self._ml], [self._ml, p.J_thy + self._mll]])
        C0 = np.diag([p.C_x1, p.C_thy])
        K0 = np.diag([p.K_x1, p.K_thy - self._mlg])  # gravity softens the pitch spring
        F0 = np.array([[1.0, 1.0, 0.0], [L_fx1, L_fx2, 1.0]])
        det = M0[0, 0] * M0[1, 1] - M0[0, 1] ** 2
        M0_inv = np.array([[M0[1, 1], -M0[0, 1]], [-M0[0, 1], M0[0, 0]]]) / det
        A = np.zeros((N_STATES, N_STATES))
        A[0:2, 2:4] = np.eye(2)
        A[2:4, 0:2] = -M0_inv @ K0
        A[2:4, 2:4] = -M0_inv @ C0
        B = np.zeros((N_STATES, N_INPUTS))
        B[2:4, :] = M0_inv @ F0
        return A, B
