"""Frequency-response identification of a drive that must keep moving one way for its model to
hold (the XY table's axes above their stiction, paper 003; a geared motor whose gear stays
locked on one flank, paper 001).

One experiment per excited drive, open loop: the excited drive gets a bias command plus the
excitation, the bias keeping it moving one way (each rig checks its own condition at start);
every other drive gets zero. The position then grows without bound (a ramp plus the periodic
response), which a spectrum of one period would smear over every line; the increment
y[k] - y[k-1] is periodic (the ramp becomes a constant, on the DC bin only). So G is estimated
on the increments with the shared joint input-output estimator, and G = G_increment / (1 - z^-1)
exactly, at z = e^{j w T}.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable

import numpy as np

from canwire.daemon import write_json
from canwire.pacing import Pacing
from controller.bus_io import ControllerBus
from controller.config import BusMap
from controller.fidelity import fidelity_case
from controller.identification.config import ExcitationPlan
from controller.identification.estimate import Experiment, FrequencyResponse, estimate_over_windows, fill_gaps
from controller.identification.excitation import Multisine, SteppedSine
from controller.identification.report import common_report, summary, write_csv
from controller.identification.run import Identified, IdentificationFailed, applied_setpoints, on_slot_grid, progress_logger
from controller.loop import ControlLoop, Outcome, Trace


def excite_name(drive: str) -> str:
    """The reference that carries a drive's excitation in the trace."""
    return f"excite_{drive}"


@dataclass(frozen=True)
class SlidingExperiment:
    drives: tuple[str, ...]  # the drive roles, each excited in turn (the others at zero)
    outputs: tuple[str, ...]  # the position roles the response is measured on
    bias: dict[str, float]  # per drive: the command that keeps it moving one way
    command_steps: dict[str, float]  # per drive: its setpoint's step on the bus (the DBC factor)
    label: Callable[[str], str] = lambda drive: f"exciting {drive}"  # for the progress lines


class SlidingExcitationLaw:
    """Open loop: the excited drive at its bias plus the excitation, rounded to the setpoint's
    step on the bus (so the trace holds what the drive received); every other drive at zero."""

    def __init__(self, drives: tuple[str, ...], excited_drive: str, bias: float, command_step: float):
        self.drives, self.excited_drive = drives, excited_drive
        self.bias = bias
        self.command_step = command_step

    def reset(self) -> None:
        pass

    def update(self, t: float, references: dict[str, float], measurements: dict[str, float]) -> dict[str, float]:
        excitation = references[excite_name(self.excited_drive)]
        command = round((self.bias + excitation) / self.command_step) * self.command_step
        return {drive: (command if drive == self.excited_drive else 0.0) for drive in self.drives}


def excitation_reference(drives: tuple[str, ...], excited_drive: str,
                         excitation: Multisine | SteppedSine) -> Callable[[float], dict[str, float]]:
    def reference(t: float) -> dict[str, float]:
        return {excite_name(drive): (excitation(t) if drive == excited_drive else 0.0) for drive in drives}

    return reference


def identify_sliding(config: BusMap, plan: ExcitationPlan, experiment: SlidingExperiment, bus: ControllerBus,
                     pacing: Pacing, should_stop: Callable[[], bool] = lambda: False) -> Identified:
    """Every drive's experiment through the bus, then G from the increments (module docstring)."""
    period = config.timing.period_s
    run_config = replace(config, scenario=replace(config.scenario, duration_s=plan.experiment_s))
    runs, traces = [], []
    for drive in experiment.drives:
        law = SlidingExcitationLaw(experiment.drives, drive, experiment.bias[drive], experiment.command_steps[drive])
        reference = excitation_reference(experiment.drives, drive, plan.excitation(drive))
        loop = ControlLoop(run_config, bus, law, reference,
                           pacing, should_stop=should_stop, progress=progress_logger(plan, experiment.label(drive)))
        run = loop.run()
        if run.outcome is not Outcome.COMPLETED:
            raise IdentificationFailed(run.outcome, run.reason)
        runs.append(run)
        traces.append(on_slot_grid(run.trace, period, round(plan.experiment_s / period), reference))
    increments, gaps = estimate_over_windows(
        lambda window: [experiment_from_trace(trace, experiment, drive, window)
                        for trace, drive in zip(traces, experiment.drives)],
        plan.windows(period), period, round(plan.multisine_period_s / period),
    )
    return Identified(0.0, positions_from_increments(increments, period), runs, gaps)


def experiment_from_trace(trace: Trace, experiment: SlidingExperiment, excited_drive: str,
                          window: slice) -> tuple[Experiment, int]:
    """One analysed window: excitation, the setpoints as the drives applied them, and the position
    increments (the sample before the window is kept, so that the first increment is inside it)."""
    inputs, missing = applied_setpoints(trace, window, experiment.drives)
    outputs = {}
    for position in experiment.outputs:
        filled, gaps = fill_gaps(np.asarray(trace.measured[position], dtype=float)[window.start - 1:window.stop])
        outputs[position] = np.diff(filled)
        missing += gaps
    excitation = np.asarray(trace.references[excite_name(excited_drive)], dtype=float)[window]
    if excitation.size != window.stop - window.start:
        raise IdentificationFailed(Outcome.COMPLETED, f"trace holds {excitation.size} samples of the window, "
                                                      f"expected {window.stop - window.start}")
    return Experiment(excited_drive, excitation, inputs, outputs), missing


def positions_from_increments(increments: FrequencyResponse, period_s: float) -> FrequencyResponse:
    """Y = (Y[k] - Y[k-1]) / (1 - z^-1): exact for sampled sequences, no approximation of s."""
    z = np.exp(2j * np.pi * increments.freqs_hz * period_s)
    return replace(increments, G=increments.G / (1.0 - 1.0 / z)[:, None, None])


def write_sliding_report(args: argparse.Namespace, config: BusMap, plan: ExcitationPlan, pacing: Pacing,
                         identified: list[Identified], cbus: ControllerBus, fidelity: str, stem: str, title: str,
                         units: dict[str, str], **facts: object) -> dict:
    """A sliding identification's outputs under args.out: frf_<stem>.csv, bode_<stem>.png (unless
    --no-plots) and identification.json; returns the report (with "passed"). `facts`: the rig's
    own operating point (its bias, its travel), in the report and the run's entry."""
    out = Path(args.out)
    (item,) = identified
    case = fidelity_case(fidelity, config, item.operating_point)
    entry = summary(item.response, case, item.gaps_filled, **facts)
    write_csv(entry, out / f"frf_{stem}.csv")
    if not args.no_plots:
        from controller.identification.plot import plot_bode  # matplotlib only when plots are asked for

        plot_bode(entry, case, f"{title} ({pacing.value})", out / f"bode_{stem}.png", units=units)
    report = {**common_report(config, plan, pacing, identified, cbus), **facts,
              "fidelity": entry["fidelity"], "passed": entry["fidelity"]["passed"]}
    write_json(out / "identification.json", {**report, "runs": [entry]})
    return report
