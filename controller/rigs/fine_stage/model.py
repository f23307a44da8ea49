"""The controller's design model of the fine stage: the linear G(s) of paper 000.

This is what a control engineer knows about the machine, written from the paper's
eqs (15)-(19) and the nominal plants (26)-(27). It is independent of the emulator's
nonlinear physics on purpose: tests compare the two, so each checks the other.

G(s) (eq 20) has outputs (x_m, theta_y) in rows and inputs (f_x, tau_y) in columns:
    g11 = x_m / f_x  (15)     g12 = x_m / tau_y  (17)
    g21 = theta_y / f_x (16)  g22 = theta_y / tau_y (18)
all over the common denominator (19). Polynomials are numpy arrays in s, highest power first.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Mapping

import numpy as np

STANDARD_GRAVITY = 9.81  # m/s^2


@dataclass(frozen=True)
class FineStageModelParams:
    """Table 1 of paper 000 (SI units)."""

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
    def from_mapping(cls, values: Mapping[str, float]) -> "FineStageModelParams":
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - names)
        if unknown:
            raise ValueError(f"unknown fine-stage parameter(s): {', '.join(unknown)}")
        missing = sorted(f.name for f in fields(cls) if f.name != "g" and f.name not in values)
        if missing:
            raise ValueError(f"missing fine-stage parameter(s): {', '.join(missing)}")
        return cls(**{k: float(v) for k, v in values.items()})


def common_denominator(p: FineStageModelParams) -> np.ndarray:
    """Eq (19): det of the linearised mass-damper-spring system."""
    M1, M2, L = p.M_x1, p.M_x2, p.L_g2
    J_eff = p.J_thy + M2 * L**2
    K_eff = p.K_thy - L * M2 * p.g  # gravity destabilises the pitch (inverted pendulum)
    return np.array(
        [
            (M1 + M2) * p.J_thy + M1 * M2 * L**2,
            (M1 + M2) * p.C_thy + J_eff * p.C_x1,
            J_eff * p.K_x1 + (M1 + M2) * K_eff + p.C_thy * p.C_x1,
            p.C_thy * p.K_x1 + p.C_x1 * K_eff,
            p.K_x1 * K_eff,
        ]
    )


def coupled_plant_tf(p: FineStageModelParams, L_fx: float) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Eqs (15)-(18) over (19) for a (virtual) actuation point at height L_fx."""
    M1, M2, L, Lm = p.M_x1, p.M_x2, p.L_g2, p.L_m
    den = common_denominator(p)
    g11 = np.array(
        [
            p.J_thy + L_fx * Lm * M1 - (L_fx - L) * (L - Lm) * M2,
            p.C_thy + L_fx * Lm * p.C_x1,
            p.K_thy + L_fx * Lm * p.K_x1 - L * M2 * p.g,
        ]
    )
    g21 = np.array([L_fx * M1 + (L_fx - L) * M2, L_fx * p.C_x1, L_fx * p.K_x1])
    g12 = np.array([Lm * M1 + (Lm - L) * M2, Lm * p.C_x1, Lm * p.K_x1])
    g22 = np.array([M1 + M2, p.C_x1, p.K_x1])
    return {"g11": (g11, den), "g12": (g12, den), "g21": (g21, den), "g22": (g22, den)}


def frequency_response(p: FineStageModelParams, L_fx: float, freqs_hz: np.ndarray) -> np.ndarray:
    """G(j 2 pi f) as an array of shape (len(freqs), 2, 2): [[g11, g12], [g21, g22]]."""
    s = 2j * np.pi * np.asarray(freqs_hz, dtype=float)
    tf = coupled_plant_tf(p, L_fx)
    G = np.empty((s.size, 2, 2), dtype=complex)
    for (row, col), key in {(0, 0): "g11", (0, 1): "g12", (1, 0): "g21", (1, 1): "g22"}.items():
        num, den = tf[key]
        G[:, row, col] = np.polyval(num, s) / np.polyval(den, s)
    return G


def nominal_x_plant(p: FineStageModelParams) -> tuple[np.ndarray, np.ndarray]:
    """Eq (26): g11n = 1 / ((M_x1 + M_x2) s^2 + C_x1 s + K_x1)."""
    return np.array([1.0]), np.array([p.M_x1 + p.M_x2, p.C_x1, p.K_x1])


def nominal_theta_plant(p: FineStageModelParams) -> tuple[np.ndarray, np.ndarray]:
    """Eq (27): g22n = 1 / (J_thy s^2 + C_thy s + K_thy)."""
    return np.array([1.0]), np.array([p.J_thy, p.C_thy, p.K_thy])
