"""Fixed-step exponential integrator for xdot = A x + B u + N(x, u), u held over each step.

The linear part is discretised exactly (zero-order hold on u); the nonlinear residual N is
handled by ETD2RK (Cox & Matthews, J. Comput. Phys. 176, 430-455, 2002):

    a       = Phi x_n + Gamma u + h phi1(hA) N(x_n, u)                  (ETD1 predictor)
    x_{n+1} = a + h phi2(hA) (N(a, u) - N(x_n, u))                     (second-order corrector)

with phi1(z) = (e^z - 1)/z and phi2(z) = (e^z - 1 - z)/z^2. With N == 0 a step is exactly
Phi x + Gamma u, the ZOH solution. Second order in h for a smooth N; it is exact for the
stiff linear part whatever its eigenvalues, which is why it is used instead of plain RK.

`ExponentialIntegrator` takes any A, B and residual and works on numpy arrays.
`TwoDofExponentialIntegrator` is the same scheme for a plant of two degrees of freedom,
written out on Python floats: at four states that costs a fraction of the numpy calls (the
fine stage's period of 10 substeps, benchmarks/physics_benchmark.py).
"""

from __future__ import annotations

from typing import Callable, Sequence

import numpy as np
from scipy.linalg import expm

Residual = Callable[[np.ndarray, np.ndarray], np.ndarray]


def phi_matrices(A: np.ndarray, step_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(e^{hA}, h phi1(hA), h phi2(hA)) from one expm of an augmented block matrix.

    expm(h [[A, I, 0], [0, 0, I], [0, 0, 0]]) has the blocks e^{hA}, h phi1(hA), h^2 phi2(hA)
    in its first block row (a standard identity, cf. Sidje, ACM TOMS 24, 1998).
    """
    n = A.shape[0]
    aug = np.zeros((3 * n, 3 * n))
    aug[:n, :n] = A
    aug[:n, n:2 * n] = np.eye(n)
    aug[n:2 * n, 2 * n:] = np.eye(n)
    E = expm(step_s * aug)
    return E[:n, :n], E[:n, n:2 * n], E[:n, 2 * n:] / step_s


class ExponentialIntegrator:
    """ETD2RK with an exact ZOH linear part; all matrices are computed once here."""

    def __init__(self, A: np.ndarray, B: np.ndarray, residual: Residual, step_s: float) -> None:
        A = np.asarray(A, dtype=float)
        B = np.asarray(B, dtype=float)
        n = A.shape[0]
        if A.shape != (n, n) or B.ndim != 2 or B.shape[0] != n:
            raise ValueError(f"A must be square and B have as many rows: got {A.shape}, {B.shape}")
        if not step_s > 0.0:
            raise ValueError(f"step_s must be positive, got {step_s}")
        self.step_s = float(step_s)
        self._residual = residual
        # Exact ZOH: Phi = e^{hA}, Gamma = h phi1(hA) B (what cont2discrete's "zoh" computes).
        Phi, P1, P2 = phi_matrices(A, self.step_s)
        Gamma = P1 @ B
        self.Phi = np.ascontiguousarray(Phi)
        self.Gamma = np.ascontiguousarray(Gamma)
        self._P1 = np.ascontiguousarray(P1)
        self._P2 = np.ascontiguousarray(P2)

    def step(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """One step of length step_s from x with u held constant; returns a new array."""
        return self._step(x, u, np.dot(self.Gamma, u))

    def _step(self, x: np.ndarray, u: np.ndarray, gamma_u: np.ndarray) -> np.ndarray:
        n_x = self._residual(x, u)
        x_new = np.dot(self.Phi, x)
        x_new += gamma_u  # x_new is now the exact ZOH step of the linear part
        x_new += np.dot(self._P1, n_x)  # ... and now the ETD1 predictor a
        # Not in place on n_x: a residual may hand back an array it keeps.
        x_new += np.dot(self._P2, self._residual(x_new, u) - n_x)
        return x_new

    def advance(self, x: np.ndarray, u: np.ndarray, n_steps: int) -> np.ndarray:
        """n_steps steps with u held constant (e.g. the substeps of one control period)."""
        if n_steps < 0:
            raise ValueError(f"n_steps must be >= 0, got {n_steps}")
        x = np.array(x, dtype=float)
        u = np.asarray(u, dtype=float)
        gamma_u = np.dot(self.Gamma, u)  # u is held, so this is paid once per call
        for _ in range(n_steps):
            x = self._step(x, u, gamma_u)
        return x


Accelerations = Callable[[float, float, float, float], tuple[float, float]]


class TwoDofExponentialIntegrator:
    """ExponentialIntegrator's ETD2RK for a plant of two degrees of freedom, on Python floats.

    The state is x = [q1, q2, v1, v2] and the plant xdot = f(x, u) = [v1, v2, F(x, u)]:
    positions, their velocities, and accelerations F. With A its linearisation (whose
    position rows are [0 I]), the residual of ExponentialIntegrator is N = f - A x - B u, and
    its two stages, written with f itself, read

        a       = x_n + h phi1(hA) f(x_n)                                  (ETD1 predictor)
        x_{n+1} = a + h phi2(hA) (f(a) - f(x_n) - A (a - x_n))             (corrector)

    because e^{hA} - h phi1(hA) A = I and B u cancels in both. This is the same scheme, equal
    term for term in exact arithmetic (tests hold the two to each other); what is gained is
    cost. In the corrector the position rows of f(a) - f(x_n) - A (a - x_n) are zero (f's
    position rows are the velocities, A's are [0 I]), so only F is evaluated, twice a step.
    At four states a numpy call costs more than the arithmetic it does, so the step is
    written out on floats, with every matrix entry bound once per call of advance().

    `accelerations_at(u)` gives F with u held, as a function of (q1, q2, v1, v2).
    """

    def __init__(self, A: np.ndarray, accelerations_at: Callable[[Sequence[float]], Accelerations],
                 step_s: float) -> None:
        A = np.asarray(A, dtype=float)
        if A.shape != (4, 4) or not np.array_equal(A[:2], [[0, 0, 1, 0], [0, 0, 0, 1]]):
            raise ValueError(f"A must be 4x4 with position rows [0 I] (x = [q1, q2, v1, v2]), got {A.shape}")
        if not step_s > 0.0:
            raise ValueError(f"step_s must be positive, got {step_s}")
        self.step_s = float(step_s)
        self._accelerations_at = accelerations_at
        _, P1, P2 = phi_matrices(A, self.step_s)
        self._P1 = tuple(tuple(row) for row in P1.tolist())  # h phi1(hA), times f = [v, F]
        self._P2_acc = tuple(tuple(row[2:]) for row in P2.tolist())  # h phi2(hA), acceleration columns
        self._A_acc = tuple(tuple(row) for row in A[2:].tolist())  # the acceleration rows of A

    def step(self, x: Sequence[float], u: Sequence[float]) -> tuple[float, float, float, float]:
        """One step of length step_s from x with u held constant."""
        return self.advance(x, u, 1)

    def advance(self, x: Sequence[float], u: Sequence[float], n_steps: int) -> tuple[float, float, float, float]:
        """n_steps steps with u held constant (e.g. the substeps of one control period)."""
        if n_steps < 0:
            raise ValueError(f"n_steps must be >= 0, got {n_steps}")
        F = self._accelerations_at(u)
        (p00, p01, p02, p03), (p10, p11, p12, p13), (p20, p21, p22, p23), (p30, p31, p32, p33) = self._P1
        (w02, w03), (w12, w13), (w22, w23), (w32, w33) = self._P2_acc
        (k20, k21, k22, k23), (k30, k31, k32, k33) = self._A_acc
        q1, q2, v1, v2 = (float(value) for value in x)
        for _ in range(n_steps):
            F1, F2 = F(q1, q2, v1, v2)
            # a = x + P1 f(x), f(x) = [v1, v2, F1, F2]
            a0 = q1 + (p00 * v1 + p01 * v2 + p02 * F1 + p03 * F2)
            a1 = q2 + (p10 * v1 + p11 * v2 + p12 * F1 + p13 * F2)
            a2 = v1 + (p20 * v1 + p21 * v2 + p22 * F1 + p23 * F2)
            a3 = v2 + (p30 * v1 + p31 * v2 + p32 * F1 + p33 * F2)
            G1, G2 = F(a0, a1, a2, a3)
            # e = F(a) - F(x) - A_acc (a - x): the acceleration rows of N(a) - N(x)
            d0, d1, d2, d3 = a0 - q1, a1 - q2, a2 - v1, a3 - v2
            e1 = (G1 - F1) - (k20 * d0 + k21 * d1 + k22 * d2 + k23 * d3)
            e2 = (G2 - F2) - (k30 * d0 + k31 * d1 + k32 * d2 + k33 * d3)
            q1 = a0 + (w02 * e1 + w03 * e2)
            q2 = a1 + (w12 * e1 + w13 * e2)
            v1 = a2 + (w22 * e1 + w23 * e2)
            v2 = a3 + (w32 * e1 + w33 * e2)
        return q1, q2, v1, v2
