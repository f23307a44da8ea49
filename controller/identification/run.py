"""Running identification experiments through the controller's one scheduler.

Per virtual actuation point L_fx, one experiment per plant input: a ControlLoop run (connect,
CiA 402 enable, the excitation for settle + analysed periods, disable) whose trace gives
the excitation, the commanded plant inputs and the measured outputs.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, replace
from typing import Callable

import numpy as np

from canwire.pacing import Pacing
from controller.bus_io import ControllerBus
from controller.config import ControllerConfig
from controller.identification.config import INPUTS, OUTPUTS, ExcitationPlan, IdentificationConfig
from controller.identification.estimate import Experiment, FrequencyResponse, estimate_over_windows, fill_gaps
from controller.identification.law import EXCITE, IdentificationLaw, excitation_reference
from controller.law import FineStageLaw, build_decoupler, design_gains
from controller.laws.decoupling import Decoupler
from controller.laws.pid import DiscretePid
from controller.loop import ControlLoop, Outcome, RunResult, Trace

log = logging.getLogger("canrig.identify")


class IdentificationFailed(RuntimeError):
    def __init__(self, outcome: Outcome, reason: str):
        super().__init__(f"{outcome.value}: {reason}")
        self.outcome = outcome


@dataclass
class Identified:
    operating_point: float  # the fine stage's L_fx; the XY table has one (its bias) and records 0
    response: FrequencyResponse
    runs: list[RunResult]
    gaps_filled: int  # measured samples missing (incomplete feedback) and interpolated


def config_at(config: ControllerConfig, ident: IdentificationConfig, L_fx: float) -> ControllerConfig:
    """The controller config of one experiment: this L_fx, and the experiment's length as its duration."""
    return replace(
        config,
        actuation=replace(config.actuation, L_fx=L_fx),
        scenario=replace(config.scenario, duration_s=ident.experiment_s),
    )


def stabiliser(config: ControllerConfig, decoupler: Decoupler) -> FineStageLaw:
    gains_x, gains_theta = design_gains(config)
    period = config.timing.period_s
    return FineStageLaw(
        DiscretePid(gains_x, period, -config.loop_x.limit, config.loop_x.limit),
        DiscretePid(gains_theta, period, -config.loop_theta.limit, config.loop_theta.limit),
        decoupler,
    )


def identify(
    config: ControllerConfig,
    ident: IdentificationConfig,
    bus: ControllerBus,
    pacing: Pacing,
    L_fx: float,
    should_stop: Callable[[], bool] = lambda: False,
) -> Identified:
    cfg = config_at(config, ident, L_fx)
    decoupler = build_decoupler(cfg)
    runs = []
    for excited in INPUTS:
        law = IdentificationLaw(decoupler, stabiliser(cfg, decoupler) if ident.closed_loop else None)
        loop = ControlLoop(
            cfg, bus, law, excitation_reference(excited, ident.excitation(excited)), pacing,
            should_stop=should_stop, progress=progress_logger(ident, f"L_fx = {L_fx:.3f} m, exciting {excited}"),
        )
        run = loop.run()
        if run.outcome is not Outcome.COMPLETED:
            raise IdentificationFailed(run.outcome, run.reason)
        runs.append(run)
    period = cfg.timing.period_s
    response, gaps = estimate_over_windows(
        lambda window: [experiment_from_trace(run.trace, excited, decoupler, window) for run, excited in zip(runs, INPUTS)],
        ident.windows(period), period, round(ident.multisine_period_s / period),
    )
    return Identified(L_fx, response, runs, gaps)


def experiment_from_trace(trace: Trace, excited: str, decoupler: Decoupler, window: slice) -> tuple[Experiment, int]:
    """One analysed window of a run: excitation, plant inputs (from the setpoints sent), outputs."""
    c = {role: np.asarray(v, dtype=float)[window] for role, v in trace.commands.items()}
    f_x, tau_y = decoupler.efforts(c["f_x1"], c["f_x2"], c["tau_y"])  # what the drives were told
    outputs, missing = {}, 0
    for name in OUTPUTS:
        outputs[name], gaps = fill_gaps(np.asarray(trace.measured[name], dtype=float)[window])
        missing += gaps
    excitation = np.asarray(trace.references[EXCITE[excited]], dtype=float)[window]
    if excitation.size != window.stop - window.start:
        raise IdentificationFailed(Outcome.COMPLETED, f"trace holds {excitation.size} samples of the window, "
                                                      f"expected {window.stop - window.start}")
    return Experiment(excited, excitation, {"f_x": f_x, "tau_y": tau_y}, outputs), missing


def progress_logger(ident: ExcitationPlan, label: str) -> Callable[[float, float], None]:
    """One log line per segment (a multisine period): long sweeps show where they are."""
    segment = ident.multisine_period_s
    total = round(ident.experiment_s / segment)
    state = {"next": 0.0}

    def progress(t: float, duration: float) -> None:
        if t + 1e-9 >= state["next"]:
            log.info("%s: segment %d/%d, %s", label, int(round(t / segment)) + 1, total, ident.phase_at(t))
            state["next"] += segment

    return progress
