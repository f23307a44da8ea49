"""What every rig's identification run shares: its outcome, its failure, and progress lines."""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Callable, Iterable

import numpy as np

from controller.identification.config import ExcitationPlan
from controller.identification.estimate import FrequencyResponse
from controller.loop import Outcome, RunResult, Trace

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
    gaps_filled: int  # measured samples interpolated, actual values a command stood in for (feedback missing)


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


def on_slot_grid(trace: Trace, period_s: float, n_slots: int, reference: Callable[[float], dict[str, float]]) -> Trace:
    """A realtime trace with a row for each of the run's n_slots slots, so that row k is time
    k T as the analysis assumes. A slot the loop skipped had no SYNC: nothing was sampled (the
    measurements NaN, interpolated later), no command was sent (the previous one's row held),
    and each drive went on applying what it applied (its actual held, as a CiA 402 drive in
    cyclic synchronous mode does without a SYNC); its reference is the run's at that time, so a
    periodic excitation stays periodic. A lockstep trace, which skips nothing, comes back as it is."""
    rows = np.round(np.asarray(trace.t, dtype=float) / period_s).astype(int)
    if rows.size == n_slots and np.array_equal(rows, np.arange(n_slots)):
        return trace
    keep = rows < n_slots  # a last cycle the loop was late for lands past the run
    rows = rows[keep]
    present = np.zeros(n_slots, dtype=bool)
    present[rows] = True
    # each slot's source row: its own, or the last one before it (held values)
    last_row = np.maximum.accumulate(np.where(present, np.arange(n_slots), -1))
    source = np.searchsorted(rows, np.maximum(last_row, 0))

    def spread(values: list[float], hold: bool) -> list[float]:
        kept = np.asarray(values, dtype=float)[keep]
        grid = kept[source] if hold else np.full(n_slots, np.nan)
        grid[present] = kept
        return grid.tolist()

    t = [k * period_s for k in range(n_slots)]
    regridded = Trace(t=t, fresh=(present & np.asarray(trace.fresh, dtype=bool)[keep][source]).tolist())
    references = [reference(tk) for tk in t]
    regridded.references = {key: [r[key] for r in references] for key in trace.references}
    regridded.measured = {key: spread(v, hold=False) for key, v in trace.measured.items()}
    regridded.true = {key: spread(v, hold=False) for key, v in trace.true.items()}
    regridded.commands = {key: spread(v, hold=True) for key, v in trace.commands.items()}
    regridded.actuals = {key: spread(v, hold=True) for key, v in trace.actuals.items()}
    return regridded


def applied_setpoints(trace: Trace, window: slice, roles: Iterable[str] | None = None) -> tuple[dict[str, np.ndarray], int]:
    """The plant inputs of a window's cycles, by drive: what each drive applied of the command
    sent in cycle k, which its feedback at SYNC k + 1 reports as its actual value (the command
    itself for a drive whose map names no actual value). A command that reached its drive after
    the SYNC it was meant for, or never, is then the value the plant really had, not the one
    the controller sent. Where that feedback is missing (the cycle after the window, a frame
    that did not arrive) the command stands in; returns the count of the frames that did not
    arrive. `roles`: the drives wanted (all the trace commands by default)."""
    applied, lost = {}, 0
    for role in trace.commands if roles is None else roles:
        commands = np.asarray(trace.commands[role], dtype=float)[window]
        if role not in trace.actuals:
            applied[role] = commands
            continue
        actual = np.asarray(trace.actuals[role], dtype=float)[window.start + 1:window.stop + 1]
        lost += int((~np.isfinite(actual)).sum())
        actual = np.concatenate([actual, np.full(commands.size - actual.size, np.nan)])  # the run's last command
        applied[role] = np.where(np.isfinite(actual), actual, commands)
    return applied, lost
