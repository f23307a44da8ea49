"""The identification law: an excitation added at the plant inputs, optionally around the
stabilising PIDs, then the same decoupler the step scenario uses.

The excitation arrives through the Reference protocol (keys `excite_<input>`), so the loop's
trace records it beside the measurements, and the law stays pure: t and values in,
setpoints out.
"""

from __future__ import annotations

from typing import Callable

from controller.identification.config import INPUTS
from controller.identification.excitation import Multisine, SteppedSine
from controller.law import FineStageLaw
from controller.laws.decoupling import Decoupler

EXCITE = {name: f"excite_{name}" for name in INPUTS}


class IdentificationLaw:
    def __init__(self, decoupler: Decoupler, stabiliser: FineStageLaw | None = None):
        self.decoupler = decoupler
        self.stabiliser = stabiliser

    def reset(self) -> None:
        if self.stabiliser is not None:
            self.stabiliser.reset()

    def update(self, t: float, references: dict[str, float], measurements: dict[str, float]) -> dict[str, float]:
        f_x, tau_y = (0.0, 0.0) if self.stabiliser is None else self.stabiliser.efforts(t, references, measurements)
        f_x1, f_x2, tau_cmd = self.decoupler.apply(f_x + references[EXCITE["f_x"]], tau_y + references[EXCITE["tau_y"]])
        return {"f_x1": f_x1, "f_x2": f_x2, "tau_y": tau_cmd}


def excitation_reference(excited: str, excitation: Multisine | SteppedSine) -> Callable[[float], dict[str, float]]:
    """Zero references for the stabiliser; the excitation on one input, zero on the others."""

    def reference(t: float) -> dict[str, float]:
        refs = {"x_m": 0.0, "theta_y": 0.0}
        refs.update({EXCITE[name]: (excitation(t) if name == excited else 0.0) for name in INPUTS})
        return refs

    return reference
