"""Virtual actuation point of the fine stage: thrust distribution (21)-(22), precompensator (25).

Two VCMs at heights L_fx1 and L_fx2 above the CoR share the x force: f_x1 = a f_x,
f_x2 = (1 - a) f_x (21), which acts like a single force at L_fx = a L_fx1 + (1 - a) L_fx2 (22).

The precompensator K = [[1, 0], [k21, 1]] (25) adds k21 f_x to the torque command. In G(s) the
actuation height enters g11 and g21 only, and linearly, with slopes g12 and g22 (eqs (15)-(18)):
g11(L + k) = g11(L) + k g12 and g21(L + k) = g21(L) + k g22. The first column of G K is exactly
g_1 + k21 g_2, so G(s) K at a physical height L_phys equals G(s) at L_phys + k21 (Fig. 10's
parallel connection), for every s: `precompensator_k21` returns k21 = L_fx - L_phys.
tests/test_decoupling.py checks this on the model at many frequencies.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum
from typing import Mapping

import numpy as np

_RATIO_TOL = 1e-12  # rounding slack at the ends of [0, 1]


def thrust_ratio(L_fx: float, L_fx1: float, L_fx2: float) -> float:
    """Distribution ratio a of eq (22) that places the virtual actuation point at L_fx."""
    if L_fx1 == L_fx2:
        raise ValueError("the two actuators are at the same height: L_fx cannot be moved")
    a = (L_fx - L_fx2) / (L_fx1 - L_fx2)
    if not -_RATIO_TOL <= a <= 1.0 + _RATIO_TOL:
        lo, hi = sorted((L_fx1, L_fx2))
        raise ValueError(
            f"L_fx = {L_fx} m needs thrust ratio a = {a:.4g}, outside [0, 1]: the two "
            f"actuators can only place the virtual point within [{lo}, {hi}] m"
        )
    return min(max(a, 0.0), 1.0)


def distribute_thrust(f_x: float, a: float) -> tuple[float, float]:
    """Eq (21): (f_x1, f_x2) = (a f_x, (1 - a) f_x)."""
    if not 0.0 <= a <= 1.0:
        raise ValueError(f"thrust ratio a = {a} is outside [0, 1]")
    return a * f_x, (1.0 - a) * f_x


def actuation_height(a: float, L_fx1: float, L_fx2: float) -> float:
    """Eq (22): the virtual actuation height of ratio a."""
    return a * L_fx1 + (1.0 - a) * L_fx2


def precompensator_k21(L_fx: float, L_phys: float) -> float:
    """k21 of eq (25) that makes the physical actuation height L_phys act as L_fx."""
    return L_fx - L_phys


def precompensator_matrix(k21: float) -> np.ndarray:
    """K of eq (25): (f_x, tau_cmd) = K (f_x, tau_y)."""
    return np.array([[1.0, 0.0], [k21, 1.0]])


def apply_precompensator(f_x: float, tau_y: float, k21: float) -> tuple[float, float]:
    """(f_x, tau_y + k21 f_x)."""
    return f_x, tau_y + k21 * f_x


class DecouplingMode(str, Enum):
    THRUST_DISTRIBUTION = "thrust_distribution"
    PRECOMPENSATOR = "precompensator"


@dataclass(frozen=True)
class Decoupler:
    """Maps the controllers' (f_x, tau_y) to the drives' (f_x1, f_x2, tau_cmd).

    thrust_distribution: a places the virtual point at L_fx itself, k21 = 0.
    precompensator: a is fixed (the physical point L_phys), k21 = L_fx - L_phys moves it.
    """

    mode: DecouplingMode
    a: float
    k21: float
    L_fx: float  # the effective (virtual) actuation height
    L_phys: float  # where the distributed force really acts

    @classmethod
    def thrust_distribution(cls, L_fx: float, L_fx1: float, L_fx2: float) -> "Decoupler":
        a = thrust_ratio(L_fx, L_fx1, L_fx2)
        return cls(DecouplingMode.THRUST_DISTRIBUTION, a, 0.0, L_fx, actuation_height(a, L_fx1, L_fx2))

    @classmethod
    def precompensator(cls, L_fx: float, a: float, L_fx1: float, L_fx2: float) -> "Decoupler":
        if not 0.0 <= a <= 1.0:
            raise ValueError(f"thrust ratio a = {a} is outside [0, 1]")
        L_phys = actuation_height(a, L_fx1, L_fx2)
        return cls(DecouplingMode.PRECOMPENSATOR, a, precompensator_k21(L_fx, L_phys), L_fx, L_phys)

    @classmethod
    def from_config(cls, cfg: Mapping[str, object]) -> "Decoupler":
        """From a config table.

        {mode = "thrust_distribution", L_fx, L_fx1, L_fx2} or
        {mode = "precompensator", a, L_fx1, L_fx2, and L_fx (target) or k21}.
        """
        try:
            mode = DecouplingMode(cfg.get("mode"))
        except ValueError:
            modes = [m.value for m in DecouplingMode]
            raise ValueError(f"decoupling mode must be one of {modes}, not {cfg.get('mode')!r}") from None
        keys = set(cfg) - {"mode"}
        if mode is DecouplingMode.THRUST_DISTRIBUTION:
            _check_keys(mode, keys, {"L_fx", "L_fx1", "L_fx2"})
            return cls.thrust_distribution(*(_num(cfg, k) for k in ("L_fx", "L_fx1", "L_fx2")))
        target = "k21" if "k21" in keys else "L_fx"
        _check_keys(mode, keys, {"a", "L_fx1", "L_fx2", target})
        a, L1, L2 = (_num(cfg, k) for k in ("a", "L_fx1", "L_fx2"))
        if target == "k21":
            return cls.precompensator(actuation_height(a, L1, L2) + _num(cfg, "k21"), a, L1, L2)
        return cls.precompensator(_num(cfg, "L_fx"), a, L1, L2)

    def apply(self, f_x: float, tau_y: float) -> tuple[float, float, float]:
        """(f_x, tau_y) from the controllers -> (f_x1, f_x2, tau_cmd) for the drives."""
        f_x1, f_x2 = distribute_thrust(f_x, self.a)
        return f_x1, f_x2, tau_y + self.k21 * f_x

    def efforts(self, f_x1: float, f_x2: float, tau_cmd: float) -> tuple[float, float]:
        """The inverse of `apply`: the (f_x, tau_y) that the drive setpoints amount to."""
        f_x = f_x1 + f_x2
        return f_x, tau_cmd - self.k21 * f_x


def _num(cfg: Mapping[str, object], key: str) -> float:
    value = cfg[key]
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"decoupling config: {key} must be a number, not {value!r}")
    return float(value)


def _check_keys(mode: DecouplingMode, keys: set[str], expected: set[str]) -> None:
    if keys != expected:
        raise ValueError(
            f"decoupling config ({mode.value}): unknown keys {sorted(keys - expected)}, "
            f"missing keys {sorted(expected - keys)}"
        )
