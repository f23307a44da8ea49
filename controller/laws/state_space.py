"""A discrete linear controller in state-space form, x' = A x + B e, u = C x + D e: what a
synthesis tool (H-infinity, LQG, loop shaping) hands over once discretised at the loop period."""

from __future__ import annotations

import numpy as np


class DiscreteStateSpace:
    def __init__(self, A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray) -> None:
        self.A, self.B, self.C, self.D = (np.array(m, dtype=float) for m in (A, B, C, D))
        n = self.A.shape[0]
        if self.A.shape != (n, n) or self.B.shape[0] != n or self.C.shape[1] != n or self.D.shape != (self.C.shape[0], self.B.shape[1]):
            raise ValueError(f"inconsistent state-space shapes: A {self.A.shape}, B {self.B.shape}, "
                             f"C {self.C.shape}, D {self.D.shape}")
        self.state = np.zeros(n)

    def reset(self) -> None:
        self.state[:] = 0.0

    def step(self, error: np.ndarray) -> np.ndarray:
        """The output for this sample's input, and the state advanced to the next sample."""
        output = self.C @ self.state + self.D @ error
        self.state = self.A @ self.state + self.B @ error
        return output
