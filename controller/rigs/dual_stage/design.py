"""The dual stage's fine controller for a config: synthesised, reduced and discretised once per
process (half a second of Riccati equations), then shared by every law built on that config."""

from __future__ import annotations

import warnings

import control as ct

from canwire.config import ConfigError
from controller.rigs.dual_stage.config import DualStageControllerConfig
from controller.rigs.dual_stage.fine_design import FineDesign, closed_loop, discretise, spectral_radius, synthesise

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


def refuse_unstable(config: DualStageControllerConfig) -> None:
    """A design whose own loop, with the config's analysis delay (the bus's), is unstable on its
    model is refused at start: it would only run away on the machine."""
    controller = fine_controller(config)
    delay_periods = round(config.timing.analysis_loop_delay_s / config.timing.period_s)
    radius = spectral_radius(closed_loop(config.fine_model, controller, delay_periods))
    if radius >= 1.0:
        raise ConfigError(f"{config.path}: fine.weights: the H-infinity design's loop is unstable on eq (10) with "
                          f"{delay_periods} period(s) of delay (timing.analysis_loop_delay_s): pole radius {radius:.3f}")


def fine_controller(config: DualStageControllerConfig) -> ct.StateSpace:
    return fine_design(config)[1]
