"""Fidelity checks: an identified frequency response against a rig's analytic model.

A rig registers a `FidelityCase` factory under a name: given the controller config and the
operating point (for the fine stage, L_fx), it returns the model's frequency response as the
sampled loop sees it (zero-order hold and loop delay included) and the tolerance it must meet.
`compare` is the same for every rig. A later rig (the XY table's K/(s(tau s + 1)) below
friction break-away) adds its own module that calls `register`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from controller.config import ControllerConfig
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


CaseFactory = Callable[[ControllerConfig, float], FidelityCase]
_REGISTRY: dict[str, CaseFactory] = {}


def register(name: str, factory: CaseFactory) -> None:
    _REGISTRY[name] = factory


def _load_builtin() -> None:
    from controller.fidelity import fine_stage  # noqa: F401  (each rig's module registers itself)


def fidelity_case(name: str, config: ControllerConfig, operating_point: float) -> FidelityCase:
    _load_builtin()
    if name not in _REGISTRY:
        raise ValueError(f"unknown fidelity model {name!r}; known: {', '.join(sorted(_REGISTRY))}")
    return _REGISTRY[name](config, operating_point)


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
    for i, out in enumerate(case.outputs):
        for j, inp in enumerate(case.inputs):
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
