"""What every rig's identification run shares: its outcome, its failure, and progress lines."""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Callable

from controller.identification.config import ExcitationPlan
from controller.identification.estimate import FrequencyResponse
from controller.loop import Outcome, RunResult

log = logging.getLogger("canrig.identify")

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
