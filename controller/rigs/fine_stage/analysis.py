"""Stability margins of the fine-stage loops on the full coupled model, sampled-data effects included.

Loop at a time (each loop opened with the other one closed), for diag(c1, c2) on
Q(s) = G(s) K (K the precompensator (25), identity by default):

    L1 = c1 (q11 - q12 c2 q21 / (1 + c2 q22))     (x loop, theta loop closed)
    L2 = c2 (q22 - q21 c1 q12 / (1 + c1 q11))     (theta loop, x loop closed)

where every c_i is the sampled-data actuation path (controller/analysis/margins.py). Aliasing
is neglected (the plant rolls off as 1/s^2 well below Nyquist). The same numbers on the
nominal plants (26)/(27) show what the coupling costs.

Margins alone do not prove the MIMO loop stable, so `mimo_stability` discretises a state-space
realisation of G exactly (ZOH, with the fractional delay as a split input and whole samples
of delay as extra states), closes it with both discrete PIDs and returns the spectral radius.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from controller.analysis.margins import (
    Loop,
    LoopMargins,
    MimoStability,
    block_diag,
    controller_state_space,
    actuation_response,
    discretize_with_delay,
    loop_margins,
)
from controller.laws.pid import PidGains
from controller.rigs.fine_stage.model import (
    FineStageModelParams,
    coupled_plant_tf,
    frequency_response,
    nominal_theta_plant,
    nominal_x_plant,
)


@dataclass(frozen=True)
class PairMargins:
    """The x loop (c1) and the theta loop (c2)."""

    x: LoopMargins
    theta: LoopMargins

    def to_dict(self) -> dict[str, dict[str, float | None]]:
        return {"x": self.x.to_dict(), "theta": self.theta.to_dict()}


@dataclass(frozen=True)
class FineStageAnalysis:
    """Everything for one operating point; `to_json` for reports."""

    L_fx: float
    k21: float
    period: float
    delay: float
    nominal: PairMargins
    coupled: PairMargins
    mimo: MimoStability

    def to_dict(self) -> dict[str, object]:
        return {
            "L_fx": self.L_fx,
            "k21": self.k21,
            "period": self.period,
            "delay": self.delay,
            "nominal": self.nominal.to_dict(),
            "coupled": self.coupled.to_dict(),
            "mimo": self.mimo.to_dict(),
        }

    def to_json(self, **kwargs: object) -> str:
        return json.dumps(self.to_dict(), **kwargs)


# --- the fine stage's sampled-data loops ------------------------------------------------


def precompensated_response(
    p: FineStageModelParams, L_fx: float, k21: float, freqs_hz: np.ndarray
) -> np.ndarray:
    """Q(j w) = G(j w) K with K = [[1, 0], [k21, 1]] (eq (25)); shape (n, 2, 2)."""
    K = np.array([[1.0, 0.0], [k21, 1.0]])
    return frequency_response(p, L_fx, np.asarray(freqs_hz, dtype=float)) @ K


def coupled_loops(
    p: FineStageModelParams,
    L_fx: float,
    gains_x: PidGains,
    gains_theta: PidGains,
    period: float,
    delay: float,
    k21: float = 0.0,
) -> tuple[Loop, Loop]:
    """(L1, L2) on the full coupled Q = G K, each with the other loop closed."""

    def parts(f: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        Q = precompensated_response(p, L_fx, k21, f)
        c1 = actuation_response(gains_x, period, delay, f)
        return Q, c1, actuation_response(gains_theta, period, delay, f)

    def loop_x(f: np.ndarray) -> np.ndarray:
        Q, c1, c2 = parts(f)
        return c1 * (Q[:, 0, 0] - Q[:, 0, 1] * c2 * Q[:, 1, 0] / (1.0 + c2 * Q[:, 1, 1]))

    def loop_theta(f: np.ndarray) -> np.ndarray:
        Q, c1, c2 = parts(f)
        return c2 * (Q[:, 1, 1] - Q[:, 1, 0] * c1 * Q[:, 0, 1] / (1.0 + c1 * Q[:, 0, 0]))

    return loop_x, loop_theta


def nominal_loops(
    p: FineStageModelParams, gains_x: PidGains, gains_theta: PidGains, period: float, delay: float
) -> tuple[Loop, Loop]:
    """The same sampled-data loops on the nominal plants (26) and (27)."""

    def make(gains: PidGains, den: np.ndarray) -> Loop:
        def loop(f: np.ndarray) -> np.ndarray:
            s = 2j * math.pi * np.asarray(f, dtype=float)
            return actuation_response(gains, period, delay, f) / np.polyval(den, s)

        return loop

    return make(gains_x, nominal_x_plant(p)[1]), make(gains_theta, nominal_theta_plant(p)[1])


def _pair(loops: tuple[Loop, Loop], period: float) -> PairMargins:
    nyquist = 0.5 / period
    return PairMargins(x=loop_margins(loops[0], nyquist), theta=loop_margins(loops[1], nyquist))


def coupled_margins(
    p: FineStageModelParams,
    L_fx: float,
    gains_x: PidGains,
    gains_theta: PidGains,
    period: float,
    delay: float,
    k21: float = 0.0,
) -> PairMargins:
    return _pair(coupled_loops(p, L_fx, gains_x, gains_theta, period, delay, k21), period)


def nominal_margins(
    p: FineStageModelParams, gains_x: PidGains, gains_theta: PidGains, period: float, delay: float
) -> PairMargins:
    return _pair(nominal_loops(p, gains_x, gains_theta, period, delay), period)


# --- MIMO discrete-time closed loop -------------------------------------------------------------


def coupled_state_space(p: FineStageModelParams, L_fx: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A minimal (4-state) realisation (A, B, C) of G(s), built from the model's transfer functions.

    Row theta (g21, g22) in observable canonical form is exact; the x row is then the output
    c x with c solved from the polynomial identities x_k/u_j = (P_k n2j - Q_kj d)/d of that form.
    """
    tf = coupled_plant_tf(p, L_fx)
    den = tf["g22"][1]
    a = den[1:] / den[0]  # monic s^4 + a1 s^3 + ... + a4
    n = a.size

    def padded(key: str) -> np.ndarray:
        num = tf[key][0] / den[0]
        return np.concatenate([np.zeros(n - num.size), num])

    b = np.column_stack([padded("g21"), padded("g22")])  # (4, 2): numerators s^3..s^0
    A = np.zeros((n, n))
    A[:, 0] = -a
    A[: n - 1, 1:] = np.eye(n - 1)
    d = np.concatenate([[1.0], a])
    # x_k = P_k(s) y - Q_k(s) u with P_k = s^(k-1) + a1 s^(k-2) + ..., Q_k = b1 s^(k-2) + ...
    basis = np.zeros((2 * n, n))
    for k in range(n):
        P = d[: k + 1]
        for j in range(2):
            Qk = b[:k, j]
            poly = np.polysub(np.polymul(P, b[:, j]), np.polymul(Qk, d) if k else [0.0])
            poly = np.concatenate([np.zeros(n), poly])[-n:]  # higher terms cancel exactly
            basis[j * n : (j + 1) * n, k] = poly
    target = np.concatenate([padded("g11"), padded("g12")])
    c_x, *_ = np.linalg.lstsq(basis, target, rcond=None)
    if np.linalg.norm(basis @ c_x - target) > 1e-9 * np.linalg.norm(target):
        raise ValueError("G(s) has no 4-state realisation of this form (McMillan degree > 4?)")
    C = np.vstack([c_x, np.eye(1, n)])
    return A, b, C


def closed_loop_matrix(
    p: FineStageModelParams,
    L_fx: float,
    gains_x: PidGains,
    gains_theta: PidGains,
    period: float,
    delay: float,
    k21: float = 0.0,
) -> np.ndarray:
    """State matrix of the discrete MIMO loop; state = [plant, controllers, past commands]."""
    A, B, C = coupled_state_space(p, L_fx)
    Ad, B_late, B_early, n_full = discretize_with_delay(A, B, period, delay)
    K = np.array([[1.0, 0.0], [k21, 1.0]])
    ctrl = [controller_state_space(g, period) for g in (gains_x, gains_theta)]
    Ac = block_diag(*(c[0] for c in ctrl))
    Bc = block_diag(*(c[1] for c in ctrl))
    Cc = block_diag(*(c[2] for c in ctrl))
    Dc = block_diag(*(c[3] for c in ctrl))
    nx, nc, nu = Ad.shape[0], Ac.shape[0], 2
    m = n_full + 1  # past commands a[k-1] .. a[k-m]
    N = nx + nc + nu * m
    # the actuator command a[k] = K u[k], u = Cc xc + Dc e, e = -y = -C x (zero reference)
    now = np.zeros((nu, N))
    now[:, :nx] = -K @ Dc @ C
    now[:, nx : nx + nc] = K @ Cc

    def past(j: int) -> np.ndarray:  # a[k-j] as a row block
        if j == 0:
            return now
        sel = np.zeros((nu, N))
        start = nx + nc + nu * (j - 1)
        sel[:, start : start + nu] = np.eye(nu)
        return sel

    M = np.zeros((N, N))
    M[:nx, :nx] = Ad
    M[:nx] += B_late @ past(n_full) + B_early @ past(n_full + 1)
    M[nx : nx + nc, :nx] = -Bc @ C
    M[nx : nx + nc, nx : nx + nc] = Ac
    M[nx + nc : nx + nc + nu] = now
    for j in range(1, m):
        M[nx + nc + nu * j : nx + nc + nu * (j + 1)] = past(j)
    return M


def mimo_stability(
    p: FineStageModelParams,
    L_fx: float,
    gains_x: PidGains,
    gains_theta: PidGains,
    period: float,
    delay: float,
    k21: float = 0.0,
) -> MimoStability:
    """Spectral radius of the full coupled discrete closed loop (stable iff < 1)."""
    M = closed_loop_matrix(p, L_fx, gains_x, gains_theta, period, delay, k21)
    rho = float(np.max(np.abs(np.linalg.eigvals(M))))
    return MimoStability(spectral_radius=rho, stable=rho < 1.0, n_states=M.shape[0])


def analyse_fine_stage(
    p: FineStageModelParams,
    L_fx: float,
    gains_x: PidGains,
    gains_theta: PidGains,
    period: float,
    delay: float,
    k21: float = 0.0,
) -> FineStageAnalysis:
    """Nominal and full-coupled margins plus the MIMO check at one operating point."""
    return FineStageAnalysis(
        L_fx=L_fx,
        k21=k21,
        period=period,
        delay=delay,
        nominal=nominal_margins(p, gains_x, gains_theta, period, delay),
        coupled=coupled_margins(p, L_fx, gains_x, gains_theta, period, delay, k21),
        mimo=mimo_stability(p, L_fx, gains_x, gains_theta, period, delay, k21),
    )


def margins_table(analyses: Sequence[FineStageAnalysis]) -> list[dict[str, object]]:
    """Flat rows (one per analysis and loop) for reports."""
    rows: list[dict[str, object]] = []
    for an in analyses:
        for model, pair in (("nominal", an.nominal), ("coupled", an.coupled)):
            for name, lm in (("x", pair.x), ("theta", pair.theta)):
                row = {"L_fx": an.L_fx, "delay": an.delay, "model": model, "loop": name}
                rows.append({**row, **lm.to_dict()})
    return rows
