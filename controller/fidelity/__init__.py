"""Fidelity checks: an identified frequency response against a rig's analytic model.

A rig registers a `FidelityCase` factory under a name: given the controller config and the
operating point (for the fine stage, L_fx), it returns the model's frequency response as the
sampled loop sees it (zero-order hold and loop delay included) and the tolerance it must meet.
`compare` is the same for every rig. Each rig's `fidelity` module (controller/rigs/<rig>/fidelity.py)
calls `register` when the rig's package is imported.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from controller.analysis.margins import discretize_with_delay
from controller.config import BusMap
from controller.identification.estimate import FrequencyResponse


@dataclass(frozen=True)
class Tolerance:
    max_db: float
    max_deg: float
    f_min_hz: float
    f_max_hz: float


@dataclass(frozen=True)
class FidelityCase:
    name: str
    inputs: tuple[str, ...]
    outputs: tuple[str, ...]
    tolerance: Tolerance
    response: Callable[[np.ndarray], np.ndarray]  # freqs_hz -> complex (n_f, n_outputs, n_inputs)
    # (output, input) pairs the model speaks for; empty: all. The XY table's axes are
    # independent, so its model has nothing to say of x from u_y but that it is zero.
    pairs: tuple[tuple[str, str], ...] = ()

    def checked_pairs(self) -> list[tuple[int, int, str, str]]:
        """(output index, input index, output, input) of each pair the model is compared on."""
        pairs = self.pairs or tuple((out, inp) for out in self.outputs for inp in self.inputs)
        return [(self.outputs.index(out), self.inputs.index(inp), out, inp) for out, inp in pairs]


CaseFactory = Callable[[BusMap, float], FidelityCase]  # (the rig's controller config, operating point)
_REGISTRY: dict[str, tuple[CaseFactory, type[BusMap]]] = {}


def register(name: str, factory: CaseFactory, config_type: type[BusMap]) -> None:
    """`config_type`: the controller config of the rig the model is of (another rig's is refused)."""
    _REGISTRY[name] = (factory, config_type)


def _load_builtin() -> None:
    import controller.rigs  # noqa: F401  (each rig's package registers its model on import)


def fidelity_case(name: str, config: BusMap, operating_point: float) -> FidelityCase:
    _load_builtin()
    if name not in _REGISTRY:
        raise ValueError(f"unknown fidelity model {name!r}; known: {', '.join(sorted(_REGISTRY))}")
    factory, config_type = _REGISTRY[name]
    if not isinstance(config, config_type):
        raise ValueError(f"fidelity model {name!r} is of another rig than {config.path.name} configures")
    return factory(config, operating_point)


def known_cases() -> list[str]:
    _load_builtin()
    return sorted(_REGISTRY)


def db_error(measured: np.ndarray, model: np.ndarray) -> np.ndarray:
    return 20.0 * np.log10(np.abs(measured) / np.abs(model))


def deg_error(measured: np.ndarray, model: np.ndarray) -> np.ndarray:
    """Phase of measured / model in degrees, wrapped to (-180, 180]."""
    return np.degrees(np.angle(measured / model))


def compare(measured: FrequencyResponse, case: FidelityCase) -> dict:
    """Per input/output pair: worst |dB| and |deg| error within the tolerance's band, and a verdict."""
    tol = case.tolerance
    band = (measured.freqs_hz >= tol.f_min_hz - 1e-9) & (measured.freqs_hz <= tol.f_max_hz + 1e-9)
    if not band.any():
        raise ValueError(f"no identified frequency within {tol.f_min_hz}-{tol.f_max_hz} Hz")
    f = measured.freqs_hz[band]
    model = case.response(f)
    pairs = {}
    for i, j, out, inp in case.checked_pairs():
        m = measured.pair(out, inp)[band]
        e_db, e_deg = np.abs(db_error(m, model[:, i, j])), np.abs(deg_error(m, model[:, i, j]))
        pairs[f"{out}/{inp}"] = {
            "max_abs_db": float(e_db.max()),
            "at_hz_db": float(f[e_db.argmax()]),
            "max_abs_deg": float(e_deg.max()),
            "at_hz_deg": float(f[e_deg.argmax()]),
            "passed": bool(e_db.max() <= tol.max_db and e_deg.max() <= tol.max_deg),
        }
    return {
        "model": case.name,
        "tolerance": vars(tol),
        "pairs": pairs,
        "passed": all(p["passed"] for p in pairs.values()),
    }


def sampled_state_space_response(
    A: np.ndarray, B: np.ndarray, C: np.ndarray, period_s: float, delay_s: float, freqs_hz: np.ndarray
) -> np.ndarray:
    """The continuous (A, B, C) as a sampled loop sees it, at z = e^{j w T}: exact zero-order hold,
    the loop delay D = n T + d as an input delay,
    G_d(z) = C (zI - A_d)^{-1} (B_late + B_early z^{-1}) z^{-n}. Shape (n_f, outputs, inputs)."""
    Ad, B_late, B_early, n = discretize_with_delay(A, B, period_s, delay_s)
    z = np.exp(2j * np.pi * np.asarray(freqs_hz, dtype=float) * period_s)
    eye = np.eye(Ad.shape[0])
    out = np.empty((z.size, C.shape[0], B.shape[1]), dtype=complex)
    for k, zk in enumerate(z):
        out[k] = C @ np.linalg.solve(zk * eye - Ad, B_late + B_early / zk) * zk ** (-n)
    return out
