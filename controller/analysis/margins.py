"""Stability margins of the fine-stage loops on the full coupled model, sampled-data effects included.

Loop at a time (each loop opened with the other one closed), for diag(c1, c2) on
Q(s) = G(s) K (K the precompensator (25), identity by default):

    L1 = c1 (q11 - q12 c2 q21 / (1 + c2 q22))     (x loop, theta loop closed)
    L2 = c2 (q22 - q21 c1 q12 / (1 + c1 q11))     (theta loop, x loop closed)

where every c_i is the sampled-data actuation path: the Tustin controller at z = exp(j w T),
times the zero-order hold (1 - exp(-j w T)) / (j w T), times the loop delay exp(-j w D)
(D = time from sampling to the command taking effect). Aliasing is neglected (the plant
rolls off as 1/s^2 well below Nyquist). The same numbers on the nominal plants (26)/(27)
show what the coupling costs.

Margins on a log grid up to Nyquist, crossings refined with brentq:
  gain margin: at each phase crossover (L on the negative real axis) -20 log10 |L|; the one
    nearest 0 dB is reported (negative: a gain *decrease* of that much destabilises).
  phase margin: at each gain crossover 180 deg + angle L wrapped to (-180, 180]; the one
    nearest 0 is reported.
  |S| peak and its frequency; bandwidth: the first frequency where |T| < -3 dB.
A margin that does not exist on the grid (no crossing) is None.

Margins alone do not prove the MIMO loop stable, so `mimo_stability` discretises a state-space
realisation of G exactly (ZOH, with the fractional delay as a split input and whole samples
of delay as extra states), closes it with both discrete PIDs and returns the spectral radius.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from typing import Callable, Sequence

import numpy as np
from scipy import signal
from scipy.optimize import brentq, minimize_scalar

from controller.laws.pid import PidGains, discretize_pid
from controller.models.fine_stage import (
    FineStageModelParams,
    coupled_plant_tf,
    frequency_response,
    nominal_theta_plant,
    nominal_x_plant,
)

Loop = Callable[[np.ndarray], np.ndarray]  # frequencies [Hz] -> complex L(j 2 pi f)

_F_MIN_HZ = 0.01
_POINTS_PER_DECADE = 2000
_INV_SQRT2 = 1.0 / math.sqrt(2.0)


@dataclass(frozen=True)
class LoopMargins:
    """Margins of one loop; None where the margin is infinite or undefined."""

    gain_margin_db: float | None
    gain_margin_hz: float | None
    phase_margin_deg: float | None
    phase_margin_hz: float | None
    sensitivity_peak_db: float
    sensitivity_peak_hz: float
    bandwidth_hz: float | None  # first frequency with |T| below -3 dB

    def to_dict(self) -> dict[str, float | None]:
        return asdict(self)


@dataclass(frozen=True)
class PairMargins:
    """The x loop (c1) and the theta loop (c2)."""

    x: LoopMargins
    theta: LoopMargins

    def to_dict(self) -> dict[str, dict[str, float | None]]:
        return {"x": self.x.to_dict(), "theta": self.theta.to_dict()}


@dataclass(frozen=True)
class MimoStability:
    spectral_radius: float
    stable: bool
    n_states: int

    def to_dict(self) -> dict[str, float | bool | int]:
        return asdict(self)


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


# --- generic loop margins ---------------------------------------------------------------


def log_grid(
    f_max_hz: float, f_min_hz: float = _F_MIN_HZ, points_per_decade: int = _POINTS_PER_DECADE
) -> np.ndarray:
    """Log-spaced frequencies [Hz] from f_min to f_max inclusive."""
    if not 0 < f_min_hz < f_max_hz:
        raise ValueError("need 0 < f_min < f_max")
    n = max(int(points_per_decade * math.log10(f_max_hz / f_min_hz)), 2) + 1
    return np.logspace(math.log10(f_min_hz), math.log10(f_max_hz), n)


def _scalar(loop: Loop, f: float) -> complex:
    return complex(loop(np.array([f]))[0])


def _sign_changes(values: np.ndarray) -> np.ndarray:
    s = np.sign(values)
    return np.nonzero(s[:-1] * s[1:] < 0)[0]


def _refine(func: Callable[[float], float], lo: float, hi: float) -> float:
    return float(brentq(func, lo, hi, xtol=1e-12 * hi, rtol=1e-12))


def _wrap_deg(angle: float) -> float:
    wrapped = (angle + 180.0) % 360.0 - 180.0
    return 180.0 if wrapped == -180.0 else wrapped


def _gain_margin(loop: Loop, f: np.ndarray, L: np.ndarray) -> tuple[float | None, float | None]:
    best: tuple[float | None, float | None] = (None, None)
    for i in _sign_changes(L.imag):
        if L[i].real >= 0 and L[i + 1].real >= 0:
            continue  # crossing the positive real axis
        fc = _refine(lambda x: _scalar(loop, x).imag, f[i], f[i + 1])
        Lc = _scalar(loop, fc)
        if Lc.real >= 0:
            continue
        gm = -20.0 * math.log10(abs(Lc))
        if best[0] is None or abs(gm) < abs(best[0]):
            best = (gm, fc)
    return best


def _phase_margin(loop: Loop, f: np.ndarray, L: np.ndarray) -> tuple[float | None, float | None]:
    best: tuple[float | None, float | None] = (None, None)
    for i in _sign_changes(np.log(np.abs(L))):
        fc = _refine(lambda x: math.log(abs(_scalar(loop, x))), f[i], f[i + 1])
        pm = _wrap_deg(180.0 + math.degrees(np.angle(_scalar(loop, fc))))
        if best[0] is None or abs(pm) < abs(best[0]):
            best = (pm, fc)
    return best


def _sensitivity_peak(loop: Loop, f: np.ndarray, L: np.ndarray) -> tuple[float, float]:
    s_mag = np.abs(1.0 / (1.0 + L))
    i = int(np.argmax(s_mag))
    lo, hi = f[max(i - 1, 0)], f[min(i + 1, f.size - 1)]
    res = minimize_scalar(
        lambda lf: -abs(1.0 / (1.0 + _scalar(loop, 10.0**lf))),
        bounds=(math.log10(lo), math.log10(hi)),
        method="bounded",
        options={"xatol": 1e-10},
    )
    peak, fp = (-res.fun, 10.0**res.x) if -res.fun > s_mag[i] else (s_mag[i], f[i])
    return 20.0 * math.log10(peak), float(fp)


def _bandwidth(loop: Loop, f: np.ndarray, L: np.ndarray) -> float | None:
    t_mag = np.abs(L / (1.0 + L))
    below = np.nonzero(t_mag < _INV_SQRT2)[0]
    if below.size == 0:
        return None
    i = int(below[0])
    if i == 0:
        return float(f[0])

    def excess(x: float) -> float:
        Lx = _scalar(loop, x)
        return abs(Lx / (1.0 + Lx)) - _INV_SQRT2

    return _refine(excess, f[i - 1], f[i])


def loop_margins(
    loop: Loop,
    f_max_hz: float,
    f_min_hz: float = _F_MIN_HZ,
    points_per_decade: int = _POINTS_PER_DECADE,
) -> LoopMargins:
    """Gain/phase margins, |S| peak and T bandwidth of a SISO loop on a log grid to f_max."""
    f = log_grid(f_max_hz, f_min_hz, points_per_decade)
    L = np.asarray(loop(f), dtype=complex)
    gm, gm_f = _gain_margin(loop, f, L)
    pm, pm_f = _phase_margin(loop, f, L)
    s_db, s_f = _sensitivity_peak(loop, f, L)
    return LoopMargins(
        gain_margin_db=gm,
        gain_margin_hz=gm_f,
        phase_margin_deg=pm,
        phase_margin_hz=pm_f,
        sensitivity_peak_db=s_db,
        sensitivity_peak_hz=s_f,
        bandwidth_hz=_bandwidth(loop, f, L),
    )


# --- the fine stage's sampled-data loops ----------------------------------------------------


def _check_timing(period: float, delay: float) -> None:
    if period <= 0:
        raise ValueError("the sampling period must be positive")
    if delay < 0:
        raise ValueError("the loop delay cannot be negative")


def actuation_response(gains: PidGains, period: float, delay: float, freqs_hz: np.ndarray) -> np.ndarray:
    """Tustin C(exp(j w T)) times ZOH times exp(-j w D): controller output to plant input."""
    _check_timing(period, delay)
    w = 2.0 * math.pi * np.asarray(freqs_hz, dtype=float)
    num, den = discretize_pid(gains, period)
    z = np.exp(1j * w * period)
    wT = w * period
    # (1 - e^{-jwT})/(jwT) = e^{-jwT/2} sinc(wT/2): no 0/0 at w = 0
    zoh = np.exp(-0.5j * wT) * np.sinc(wT / (2.0 * math.pi))
    return np.polyval(num, z) / np.polyval(den, z) * zoh * np.exp(-1j * w * delay)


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


def discretize_with_delay(
    A: np.ndarray, B: np.ndarray, period: float, delay: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """Exact ZOH discretisation with an input delay D = n T + d, 0 <= d < T.

    x[k+1] = Ad x[k] + B_late u[k-n] + B_early u[k-n-1]: over [kT, kT+d) the older command
    still holds, over [kT+d, (k+1)T) the newer one.
    """
    _check_timing(period, delay)
    n_full = int(math.floor(delay / period + 1e-12))
    frac = max(delay - n_full * period, 0.0)
    if frac < 1e-12 * period:
        frac = 0.0
    C0 = np.zeros((1, A.shape[0]))
    D0 = np.zeros((1, B.shape[1]))

    def zoh(h: float) -> tuple[np.ndarray, np.ndarray]:
        Ah, Bh, *_ = signal.cont2discrete((A, B, C0, D0), h, method="zoh")
        return Ah, Bh

    Ad, B_full = zoh(period)
    if frac == 0.0:
        return Ad, B_full, np.zeros_like(B_full), n_full
    A_rest, B_late = zoh(period - frac)
    _, B_frac = zoh(frac)
    return Ad, B_late, A_rest @ B_frac, n_full


def _controller_ss(gains: PidGains, period: float) -> tuple[np.ndarray, ...]:
    num, den = discretize_pid(gains, period)
    return signal.tf2ss(num, den)


def _block_diag(*blocks: np.ndarray) -> np.ndarray:
    rows = sum(b.shape[0] for b in blocks)
    cols = sum(b.shape[1] for b in blocks)
    out = np.zeros((rows, cols))
    r = c = 0
    for b in blocks:
        out[r : r + b.shape[0], c : c + b.shape[1]] = b
        r, c = r + b.shape[0], c + b.shape[1]
    return out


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
    ctrl = [_controller_ss(g, period) for g in (gains_x, gains_theta)]
    Ac = _block_diag(*(c[0] for c in ctrl))
    Bc = _block_diag(*(c[1] for c in ctrl))
    Cc = _block_diag(*(c[2] for c in ctrl))
    Dc = _block_diag(*(c[3] for c in ctrl))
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
