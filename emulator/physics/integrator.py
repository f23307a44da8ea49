"""Fixed-step exponential integrator for xdot = A x + B u + N(x, u), u held over each step.

The linear part is discretised exactly (zero-order hold on u); the nonlinear residual N is
handled by ETD2RK (Cox & Matthews, J. Comput. Phys. 176, 430-455, 2002):

    a       = Phi x_n + Gamma u + h phi1(hA) N(x_n, u)                  (ETD1 predictor)
    x_{n+1} = a + h phi2(hA) (N(a, u) - N(x_n, u))                     (second-order corrector)

with phi1(z) = (e^z - 1)/z and phi2(z) = (e^z - 1 - z)/z^2. With N == 0 a step is exactly
Phi x + Gamma u, the ZOH solution. Second order in h for a smooth N; it is exact for the
stiff linear part whatever its eigenvalues, which is why it is used instead of plain RK.
"""

from __future__ import annotations

from typing import Callable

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
