"""The dual stage's fine controller for a config: synthesised, reduced and discretised once per
process (half a second of Riccati equations), then shared by every law built on that config."""

from __future__ import annotations

import warnings

import control as ct

from controller.rigs.dual_stage.config import DualStageControllerConfig
from controller.rigs.dual_stage.fine_design import FineDesign, discretise, synthesise

_DESIGNS: dict[tuple, tuple[FineDesign, ct.StateSpace]] = {}


def _key(config: DualStageControllerConfig) -> tuple:
    w = config.weights
    return (config.fine_model.numerators.tobytes(), config.fine_model.a1, config.fine_model.a0, repr(w.performance),
            repr(w.robustness), w.control, w.control_corner_hz, config.fine_order, config.timing.period_s)


def fine_design(config: DualStageControllerConfig) -> tuple[FineDesign, ct.StateSpace]:
    """(the design with its report, the controller discretised at the loop period)."""
    key = _key(config)
    if key not in _DESIGNS:
        with warnings.catch_warnings():  # python-control 0.10's own use of its deprecated connect()
            warnings.simplefilter("ignore", FutureWarning)
            design = synthesise(config.fine_model, config.weights, config.fine_order)
        _DESIGNS[key] = (design, discretise(design, config.timing.period_s))
    return _DESIGNS[key]


def fine_controller(config: DualStageControllerConfig) -> ct.StateSpace:
    return fine_design(config)[1]
