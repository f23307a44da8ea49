"""The dual stage's fine controller (paper 002, section 4.2.2): mixed-sensitivity H-infinity on
the home model of eq (10) with the weights of eq (12), reduced to third order element by
element, discretised at the loop period.

The design model works in um (x, y), mrad (alpha) and volts: eq (10)'s printed gains times the
unit scale chosen for the rig (its units are lost in the extraction). In SI the gains are
about 1e-7 m/V and the Riccati equations behind hinfsyn become badly scaled.

Synthesis (python-control's mixsyn over slycot) minimises gamma = ||[Wp S; Wu K S; Wt T]||_inf.
The paper states its target as condition (13), ||Wp S||_inf + ||Wt T||_inf < 1. With the weights
as printed that cannot hold for any controller, and `condition_13_bound` says why: at zero
frequency the loop tracks (|S(0)| <= gamma / |Wp(0)| ~ 1e-4, so T(0) ~ I), and |Wt(0)| =
285/219 = 1.30, so ||Wt T|| >= 1.30 alone; at high frequency a strictly proper loop has S -> I,
and ||Wp S|| >= 0.667.

The control weight Wu is ours (the paper has none): hinfsyn needs one (D12 of full rank; the
plant is strictly proper). Wu = eps (s/w_a + 1)/(s/w_b + 1) is small in the loop's band and rises
above w_a, so the controller rolls off before the loop's Nyquist frequency: a constant eps leaves
modes far above it that Tustin's rule folds onto z = -1. The full controller still has some
(hinfsyn's numerics, |p| ~ 1e10 rad/s); each element's reduction to third order by singular
perturbation (balred "matchdc": the fast states replaced by their steady state, the gain at low
frequency kept, where the integral action lives) removes them.
"""

from __future__ import annotations

from dataclasses import dataclass

import control as ct
import numpy as np

AXES = ("x", "y", "alpha")
GRID_RAD_S = np.logspace(-3, 5, 4000)  # where the norms are evaluated: far below and above the band


@dataclass(frozen=True)
class FineModel:
    """Eq (10) in design units: numerators[i][j] / (s^2 + a1 s + a0), pose axis i per volt j."""

    numerators: np.ndarray  # um or mrad per volt, times s^0 (the printed gains times the unit scale)
    a1: float
    a0: float

    def transfer_matrix(self) -> ct.TransferFunction:
        return ct.tf([[[n] for n in row] for row in self.numerators], [[[1.0, self.a1, self.a0]] * 3] * 3)

    def state_space(self) -> ct.StateSpace:
        return ct.minreal(ct.ss(self.transfer_matrix()), verbose=False)


@dataclass(frozen=True)
class Weights:
    """Eq (12): diagonal Wp and Wt, (num, den) per axis, and the regularising control weight."""

    performance: tuple[tuple[list[float], list[float]], ...]  # Wp
    robustness: tuple[tuple[list[float], list[float]], ...]  # Wt
    control: float  # eps: Wu's gain in the band, V per um (or mrad)
    control_corner_hz: tuple[float, float]  # (w_a, w_b) / 2 pi: where Wu starts and stops rising

    def Wp(self) -> ct.TransferFunction:
        return diagonal(self.performance)

    def Wt(self) -> ct.TransferFunction:
        return diagonal(self.robustness)

    def Wu(self) -> ct.TransferFunction:
        w_a, w_b = (2 * np.pi * f for f in self.control_corner_hz)
        return diagonal(((list(self.control * np.array([1 / w_a, 1.0])), [1 / w_b, 1.0]),) * 3)


def diagonal(entries: tuple[tuple[list[float], list[float]], ...]) -> ct.TransferFunction:
    n = len(entries)
    num = [[entries[i][0] if i == j else [0.0] for j in range(n)] for i in range(n)]
    den = [[entries[i][1] if i == j else [1.0] for j in range(n)] for i in range(n)]
    return ct.tf(num, den)


@dataclass(frozen=True)
class FineDesign:
    """The synthesised controller and what the design reports."""

    full: ct.StateSpace  # the H-infinity controller, error (design units) -> volts
    reduced: list[list[ct.TransferFunction]]  # each element truncated to `order`
    gamma: float
    norm_WpS: float  # of the reduced controller's loop on the design model
    norm_WtT: float
    condition_13_lower_bound: float  # no controller can do better than this

    @property
    def condition_13_holds(self) -> bool:
        return self.norm_WpS + self.norm_WtT < 1.0


def synthesise(model: FineModel, weights: Weights, order: int = 3) -> FineDesign:
    G = model.state_space()
    K, _closed, info = ct.mixsyn(G, ct.ss(weights.Wp()), ct.ss(weights.Wu()), ct.ss(weights.Wt()))
    reduced = [[reduce_element(K[i, j], order) for j in range(3)] for i in range(3)]
    S, T = sensitivities(G, matrix_of(reduced))
    return FineDesign(full=K, reduced=reduced, gamma=float(info[0]),
                      norm_WpS=hinf_norm(ct.ss(weights.Wp()) * S), norm_WtT=hinf_norm(ct.ss(weights.Wt()) * T),
                      condition_13_lower_bound=condition_13_bound(weights))


def reduce_element(element: ct.StateSpace, order: int) -> ct.TransferFunction:
    """One SISO element of the controller, reduced to `order` in balanced coordinates by
    singular perturbation (the paper's "model truncation technique"); an element already of
    lower order is kept as it is."""
    minimal = ct.minreal(element, verbose=False)
    if minimal.nstates <= order:
        return ct.tf(minimal)
    return ct.tf(ct.balred(minimal, order, method="matchdc"))


def matrix_of(elements: list[list[ct.TransferFunction]]) -> ct.StateSpace:
    """The 3 x 3 controller of its elements, one realisation each (block diagonal)."""
    blocks = [[ct.ss(e) for e in row] for row in elements]
    n = [[b.nstates for b in row] for row in blocks]
    total = sum(map(sum, n))
    A, B, C, D = np.zeros((total, total)), np.zeros((total, 3)), np.zeros((3, total)), np.zeros((3, 3))
    k = 0
    for i, row in enumerate(blocks):
        for j, b in enumerate(row):
            s = slice(k, k + b.nstates)
            A[s, s], B[s, j], C[i, s], D[i, j] = b.A, b.B[:, 0], b.C[0, :], b.D[0, 0]
            k += b.nstates
    return ct.ss(A, B, C, D)


def sensitivities(G: ct.StateSpace, K: ct.StateSpace) -> tuple[ct.StateSpace, ct.StateSpace]:
    """S = (I + G K)^-1 and T = G K (I + G K)^-1 at the plant's output (eq (11))."""
    identity = ct.ss([], [], [], np.eye(3))
    loop = G * K
    return ct.feedback(identity, loop), ct.feedback(loop, identity)


def hinf_norm(system: ct.StateSpace, grid: np.ndarray = GRID_RAD_S) -> float:
    """The largest singular value over the frequency grid (continuous or discrete)."""
    s = 1j * grid if system.dt in (0, None) else np.exp(1j * grid[grid < np.pi / system.dt] * system.dt)
    response = system(s)
    return float(max(np.linalg.svd(response[:, :, k], compute_uv=False)[0] for k in range(response.shape[2])))


def condition_13_bound(weights: Weights) -> float:
    """A lower bound of ||Wp S|| + ||Wt T|| over every stabilising controller with integral-like
    tracking, for diagonal weights: ||Wt T|| >= max_i |Wt_ii(0)| (T(0) = I) and
    ||Wp S|| >= max_i |Wp_ii(inf)| (S -> I for a strictly proper loop)."""
    Wt_dc = max(abs(np.polyval(num, 0.0) / np.polyval(den, 0.0)) for num, den in weights.robustness)
    Wp_hf = max(abs(num[0] / den[0]) if len(num) == len(den) else 0.0 for num, den in weights.performance)
    return Wt_dc + Wp_hf


def discretise(design: FineDesign, period_s: float) -> ct.StateSpace:
    """The reduced controller at the loop period, by Tustin's rule (prewarped at the 35 Hz band
    of eq (12)'s Wt, where the loop's phase matters most)."""
    return ct.c2d(matrix_of(design.reduced), period_s, method="tustin", prewarp_frequency=2 * np.pi * 35.0)


def closed_loop(model: FineModel, controller: ct.StateSpace, delay_periods: int) -> ct.StateSpace:
    """T of the discrete loop: the model under zero-order hold at the controller's period, each
    command `delay_periods` late (the bus's), the discrete controller."""
    period = controller.dt
    G = ct.c2d(model.state_space(), period, "zoh")
    if delay_periods:
        n = 3 * delay_periods
        A, B, C = np.eye(n, k=-3), np.zeros((n, 3)), np.zeros((3, n))
        B[:3], C[:, -3:] = np.eye(3), np.eye(3)
        G = G * ct.ss(A, B, C, np.zeros((3, 3)), period)
    return ct.feedback(G * controller, ct.ss([], [], [], np.eye(3), period))


def spectral_radius(system: ct.StateSpace) -> float:
    """The largest pole magnitude of a discrete system: below 1, stable."""
    return float(max(abs(ct.poles(system))))
