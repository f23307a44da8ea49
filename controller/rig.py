"""What a controller-side rig folder (controller/rigs/<rig>/) offers the spine.

A rig registers one `ControllerRig` in controller/rigs/__init__.py: how to read its config, the
jobs it offers the controller daemon (`Job`: a step, a move, a circle, an identification, ...,
each with its parameters; the daemon runs them on request from a host over the bus), how it
holds the rig between jobs, and its identification (the experiments, the model check and the
outputs, which the rig-independent `canrig identify` and the `identify` job run). The spine
calls these and never names a rig.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Protocol

from canwire.pacing import Pacing
from controller.bus_io import ControllerBus
from controller.config import BusMap
from controller.identification.config import ExcitationPlan
from controller.identification.report import verdict
from controller.identification.run import IdentificationFailed, Identified
from controller.loop import Law, Reference, RunResult

StopRequested = Callable[[], bool]


@dataclass(frozen=True)
class Identification:
    """A rig's frequency-response identification through the bus."""

    # Adds the rig's own flags to the identification parser; returns their dests (None when not given).
    add_arguments: Callable[[argparse.ArgumentParser], tuple[str, ...]]
    # Reads and checks the rig's controller and identification configs: every problem fails here.
    load: Callable[[argparse.Namespace], tuple[BusMap, ExcitationPlan]]
    describe: Callable[[BusMap, ExcitationPlan], str]  # one log line: what is about to be excited
    run: Callable[[BusMap, ExcitationPlan, ControllerBus, Pacing, StopRequested], list[Identified]]
    # Writes JSON, CSV and plots under args.out; returns the report (with "passed").
    write: Callable[[argparse.Namespace, BusMap, ExcitationPlan, Pacing, list[Identified], ControllerBus], dict]


@dataclass(frozen=True)
class Parameter:
    """One parameter of a job, as the request carries it (the signal is the config's mapping)."""

    key: str
    unit: str = ""
    minimum: float | None = None  # a value outside [minimum, maximum] is refused
    maximum: float | None = None
    choices: tuple[str, ...] = ()  # an enumerated parameter: its names in the DBC's value table


class JobContext(Protocol):
    """What the daemon gives a running job."""

    config: BusMap
    bus: ControllerBus
    pacing: Pacing
    out: Path  # the job's results folder (exists)
    should_stop: StopRequested
    identification: tuple[BusMap, ExcitationPlan, argparse.Namespace] | None  # the identify job's plan
    prepared: Any  # what the job's `prepare` returned

    def closed_loop(self, law: Law, reference: Reference, duration_s: float) -> RunResult:
        """The law closed on the drives as they are (enabled, holding), for `duration_s`."""

    def measured(self) -> dict[str, float]:
        """The latest valid measurement of every sensor role."""

    def held_reference(self) -> dict[str, float]:
        """What the rig holds now (the last job's final reference; else the measured position)."""

    def held_law(self) -> tuple[Law, Reference, float] | None:
        """The law holding the rig and the law time it is at, if one has run (None: at rest, fresh)."""

    def expect_cycles(self, cycles: int) -> None:
        """For the status's progress: how many more cycles the job will take."""

    def set_progress(self, fraction: float) -> None: ...


@dataclass
class JobOutcome:
    passed: bool  # the job did what it is for (an identification: within the model's tolerance)
    verdict: str  # one line for the host, e.g. "x overshoot 0.07 %, ..."
    results: dict  # written as results.json in the job's folder
    # What holds the rig after the job: the job's own law at its final reference (bumpless), and
    # the law time it stopped at; None: the rig's `hold` at the position reached.
    hold: tuple[Law, Reference, float] | None = None
    # The job ran loops of its own that disabled the drives at their end (an identification):
    # the daemon enables them again before holding.
    reenable: bool = False
    # The work after the loop (a design analysis, plots, the trace file), returning the final
    # (passed, verdict, results): in realtime the daemon runs it in a child process while it
    # holds the rig (SYNC must not pause for a second of numpy and matplotlib), else inline.
    report: Callable[[], tuple[bool, str, dict]] | None = None


class ContinuedLaw:
    """A law that goes on from where it is (bumpless transfer: its integrators keep the effort
    that holds the rig): no reset at the job's start, its time continues after t0."""

    def __init__(self, law: Law, t0: float):
        self.law, self.t0 = law, t0

    def reset(self) -> None:
        pass

    def update(self, t: float, references: dict[str, float], measurements: dict[str, float]) -> dict[str, float]:
        return self.law.update(self.t0 + t, references, measurements)


class JobFailed(RuntimeError):
    """A job that could not finish (feedback lost, a drive fault, an experiment that failed)."""

    def __init__(self, outcome_value: str, reason: str):
        super().__init__(f"{outcome_value}: {reason}")
        self.outcome_value = outcome_value
        self.reason = reason


@dataclass(frozen=True)
class Job:
    name: str  # as the DBC's value table of the request's job signal names it
    summary: str
    parameters: tuple[Parameter, ...]
    run: Callable[[JobContext, dict[str, Any]], JobOutcome]
    # Checks that need the config (e.g. an actuation point the decoupler can reach): a reason to
    # refuse the request with parameter_out_of_range, or None.
    check: Callable[[BusMap, dict[str, Any]], str | None] = lambda _config, _params: None
    # Work before the loop starts (the law, a config with the job's parameters): must be cheap,
    # as SYNC waits for it in realtime (leave analyses to the outcome's `report`); a ValueError
    # refuses the request. Its result is the context's `prepared`.
    prepare: Callable[[BusMap, dict[str, Any]], Any] | None = None
    resets_faults: bool = False  # `reset`: the one job taken in fault


def identification_plan(ctx: JobContext) -> tuple[BusMap, ExcitationPlan, argparse.Namespace]:
    """The identify job's config, plan and arguments (the daemon's --identification), or JobFailed."""
    if ctx.identification is None:
        raise JobFailed("job_failed", "no identification config: start the daemon with --identification")
    return ctx.identification


def run_identification_job(ctx: JobContext, identification: Identification, plan: ExcitationPlan,
                           cycles: int) -> JobOutcome:
    """Every rig's identify job once it has its plan: the experiments through the bus (`cycles`
    of them, for the progress), the report in the job's folder, the drives enabled again after."""
    config, _, args = identification_plan(ctx)
    ctx.expect_cycles(cycles)
    try:
        identified = identification.run(config, plan, ctx.bus, ctx.pacing, ctx.should_stop)
    except IdentificationFailed as exc:
        raise JobFailed(exc.outcome.value, str(exc)) from None
    report = identification.write(argparse.Namespace(**{**vars(args), "out": str(ctx.out)}), config, plan,
                                  ctx.pacing, identified, ctx.bus)
    return JobOutcome(report["passed"], verdict(report), report, reenable=True)


def _reset(_context: "JobContext", _parameters: dict[str, Any]) -> JobOutcome:
    return JobOutcome(True, "drives reset and enabled", {}, reenable=True)


# Every rig's `reset`: fault reset and the enable sequence again (the daemon's loop does it).
RESET = Job("reset", "fault reset and re-enable the drives; the one job taken in fault", (), _reset, resets_faults=True)


@dataclass(frozen=True)
class ControllerRig:
    name: str
    title: str  # for help texts and logs, e.g. "fine stage (paper 000)"
    load_config: Callable[[str, float | None], BusMap]  # (path, period override)
    jobs: tuple[Job, ...]
    # The law and constant reference that hold the rig where it is (given the measured sensor
    # roles): before the first job, and after a job that leaves no law of its own.
    hold: Callable[[BusMap, dict[str, float]], tuple[Law, Reference]]
    identification: Identification
