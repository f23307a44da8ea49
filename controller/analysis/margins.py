"""Stability margins of a sampled-data loop: gain and phase margins, |S| peak, bandwidth.

Margins on a log grid up to Nyquist, crossings refined with brentq:
  gain margin: at each phase crossover (L on the negative real axis) -20 log10 |L|; the one
    nearest 0 dB is reported (negative: a gain *decrease* of that much destabilises).
  phase margin: at each gain crossover 180 deg + angle L wrapped to (-180, 180]; the one
    nearest 0 is reported.
  |S| peak and its frequency; bandwidth: the first frequency where |T| < -3 dB.
A margin that does not exist on the grid (no crossing) is None.

The actuation path of a digital loop, `actuation_response`: the Tustin controller at
z = exp(j w T), times the zero-order hold (1 - exp(-j w T)) / (j w T), times the loop delay
exp(-j w D) (D = time from sampling to the command taking effect). `discretize_with_delay`
is the exact ZOH discretisation with that delay, for state-space checks of any rig.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Callable

import numpy as np
from scipy import signal
from scipy.optimize import brentq, minimize_scalar

from controller.laws.pid import PidGains, discretize_pid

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
class MimoStability:
    spectral_radius: float
    stable: bool
    n_states: int

    def to_dict(self) -> dict[str, float | bool | int]:
        return asdict(self)


# --- loop margins ---------------------------------------------------------------------------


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


# --- the sampled-data actuation path -------------------------------------------------------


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


def delayed_gain_loop_radius(A: np.ndarray, B: np.ndarray, C: np.ndarray, gain: float, period: float,
                             delay: float) -> float:
    """Spectral radius of a plant (A, B, C; one input, one output) sampled each period under
    u[k] = -gain y[k], the command taking effect `delay` after its sample (ZOH, as
    discretize_with_delay); the loop is stable iff it is < 1."""
    Ad, B_late, B_early, n = discretize_with_delay(A, B, period, delay)
    nx, m = A.shape[0], n + 1  # the state, and the inputs u[k-1] ... u[k-n-1] still to take effect
    M = np.zeros((nx + m, nx + m))
    feedback = -gain * np.asarray(C, dtype=float).reshape(1, nx)  # u[k] as a row on the state
    now = np.hstack([feedback, np.zeros((1, m))])

    def past(j: int) -> np.ndarray:  # u[k-j] as a row on the loop's state
        row = np.zeros((1, nx + m))
        row[0, nx + j - 1] = 1.0
        return row

    newer = now if n == 0 else past(n)  # u[k-n], then u[k-n-1]: the two inputs of this period
    M[:nx] = np.hstack([Ad, np.zeros((nx, m))]) + B_late @ newer + B_early @ past(n + 1)
    M[nx:nx + 1] = now
    for j in range(1, m):
        M[nx + j:nx + j + 1] = past(j)
    return float(np.max(np.abs(np.linalg.eigvals(M))))


def controller_state_space(gains: PidGains, period: float) -> tuple[np.ndarray, ...]:
    num, den = discretize_pid(gains, period)
    return signal.tf2ss(num, den)


def block_diag(*blocks: np.ndarray) -> np.ndarray:
    rows = sum(b.shape[0] for b in blocks)
    cols = sum(b.shape[1] for b in blocks)
    out = np.zeros((rows, cols))
    r = c = 0
    for b in blocks:
        out[r : r + b.shape[0], c : c + b.shape[1]] = b
        r, c = r + b.shape[0], c + b.shape[1]
    return out


