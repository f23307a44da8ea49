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
from controller.identification.config import INPUTS, OUTPUTS, IdentificationConfig, MultisineExperiment
from controller.identification.estimate import Experiment, FrequencyResponse, estimate_frequency_response, fill_gaps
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
    experiments, runs, gaps = [], [], 0
    for excited in INPUTS:
        law = IdentificationLaw(decoupler, stabiliser(cfg, decoupler) if ident.closed_loop else None)
        loop = ControlLoop(
            cfg, bus, law, excitation_reference(excited, ident.excitation(excited)), pacing,
            should_stop=should_stop, progress=progress_logger(ident, f"L_fx = {L_fx:.3f} m, exciting {excited}"),
        )
        run = loop.run()
        if run.outcome is not Outcome.COMPLETED:
            raise IdentificationFailed(run.outcome, run.reason)
        experiment, missing = experiment_from_trace(run.trace, excited, decoupler, ident, cfg.timing.period_s)
        experiments.append(experiment)
        runs.append(run)
        gaps += missing
    segment = round(ident.multisine_period_s / cfg.timing.period_s)
    response = estimate_frequency_response(experiments, ident.freqs_hz, cfg.timing.period_s, segment)
    return Identified(L_fx, response, runs, gaps)


def experiment_from_trace(
    trace: Trace, excited: str, decoupler: Decoupler, ident: IdentificationConfig, period_s: float
) -> tuple[Experiment, int]:
    """The analysed periods of a run: excitation, plant inputs (from the setpoints sent), outputs."""
    n = round(ident.multisine_period_s / period_s)
    window = slice(ident.settle_periods * n, (ident.settle_periods + ident.periods) * n)
    c = {role: np.asarray(v, dtype=float)[window] for role, v in trace.commands.items()}
    f_x, tau_y = decoupler.efforts(c["f_x1"], c["f_x2"], c["tau_y"])  # what the drives were told
    outputs, missing = {}, 0
    for name in OUTPUTS:
        outputs[name], gaps = fill_gaps(np.asarray(trace.measured[name], dtype=float)[window])
        missing += gaps
    excitation = np.asarray(trace.references[EXCITE[excited]], dtype=float)[window]
    if excitation.size != ident.periods * n:
        raise IdentificationFailed(Outcome.COMPLETED, f"trace holds {excitation.size} samples, expected {ident.periods * n}")
    return Experiment(excited, excitation, {"f_x": f_x, "tau_y": tau_y}, outputs), missing


def progress_logger(ident: MultisineExperiment, label: str) -> Callable[[float, float], None]:
    """One log line per multisine period: long sweeps show where they are."""
    period = ident.multisine_period_s
    state = {"next": 0.0}

    def progress(t: float, duration: float) -> None:
        if t + 1e-9 >= state["next"]:
            done = int(round(t / period))
            total = ident.settle_periods + ident.periods
            phase = "settling" if done < ident.settle_periods else "measuring"
            log.info("%s: period %d/%d (%s)", label, done + 1, total, phase)
            state["next"] += period

    return progress
