"""What every rig's identification config shares: the excitation plan of an [identification] table."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from canwire.config import ConfigError, Section
from controller.identification.excitation import Multisine, SteppedSine, log_frequency_grid

EXCITATIONS = ("multisine", "stepped_sine")


@dataclass(frozen=True)
class ExcitationPlan:
    """What every rig's identification shares: the excitation, its lines, how long it runs and
    which samples are analysed. The segment is one multisine period; a stepped sine dwells
    settle + analysed segments on each line in turn."""

    kind: str  # one of EXCITATIONS
    multisine_period_s: float  # the segment
    settle_periods: int  # discarded segments: the transient from rest (stepped: from the last line)
    periods: int  # analysed segments, averaged by Welch (>= 2 for a coherence)
    freqs_hz: np.ndarray
    amplitudes: dict[str, float]  # per line, per plant input

    @property
    def dwell_s(self) -> float:
        """One run of settle + analysed segments: the whole multisine, one line of the stepped sine."""
        return (self.settle_periods + self.periods) * self.multisine_period_s

    def excitation(self, input_: str) -> Multisine | SteppedSine:
        if self.kind == "stepped_sine":
            return SteppedSine(self.freqs_hz, self.amplitudes[input_], self.dwell_s)
        return Multisine(self.freqs_hz, self.amplitudes[input_], self.multisine_period_s)

    @property
    def experiment_s(self) -> float:
        return self.dwell_s * (self.freqs_hz.size if self.kind == "stepped_sine" else 1)

    def windows(self, sample_period_s: float) -> list[tuple[np.ndarray, slice]]:
        """The analysed samples of an experiment's trace, with the lines they hold."""
        segment = round(self.multisine_period_s / sample_period_s)
        dwell = (self.settle_periods + self.periods) * segment

        def analysed(start: int) -> slice:
            return slice(start + self.settle_periods * segment, start + dwell)

        if self.kind == "stepped_sine":
            return [(self.freqs_hz[k:k + 1], analysed(k * dwell)) for k in range(self.freqs_hz.size)]
        return [(self.freqs_hz, analysed(0))]

    def phase_at(self, t: float) -> str:
        """Where an experiment is at time t, for progress lines."""
        segment = int(t / self.multisine_period_s + 1e-9) % (self.settle_periods + self.periods)  # t = n T, rounded
        phase = "settling" if segment < self.settle_periods else "measuring"
        if self.kind == "stepped_sine":
            k = min(int(t / self.dwell_s + 1e-9), self.freqs_hz.size - 1)
            return f"line {k + 1}/{self.freqs_hz.size} ({self.freqs_hz[k]:g} Hz), {phase}"
        return phase


def load_excitation_plan(s: Section, period_s: float, inputs: tuple[str, ...], overrides: dict) -> dict:
    """The ExcitationPlan fields of an [identification] table; overrides: periods, settle_periods."""
    multisine_period = s.positive("multisine_period_s")
    if abs(multisine_period / period_s - round(multisine_period / period_s)) > 1e-9:
        raise s.error("multisine_period_s", f"must be a whole number of loop periods ({period_s} s), got {multisine_period}")
    f_max = s.positive("f_max_hz")
    if f_max >= 0.5 / period_s:
        raise s.error("f_max_hz", f"must be below the Nyquist frequency {0.5 / period_s} Hz, got {f_max}")
    fields = dict(
        kind=s.choice("excitation", EXCITATIONS, EXCITATIONS[0]),
        multisine_period_s=multisine_period,
        settle_periods=override(overrides, "settle_periods", lambda: s.positive("settle_periods", int)),
        periods=override(overrides, "periods", lambda: s.positive("periods", int)),
        freqs_hz=log_frequency_grid(s.positive("f_min_hz"), f_max, s.positive("lines_per_decade", int), 1.0 / multisine_period),
        amplitudes={name: s.section("amplitude").positive(name) for name in inputs},
    )
    if fields["periods"] < 2:
        raise s.error("periods", f"must be at least 2 (coherence needs averaging), got {fields['periods']}")
    if not math.isfinite((fields["settle_periods"] + fields["periods"]) * multisine_period):
        raise ConfigError(f"{s.path}: identification: experiment length is not finite")
    return fields


def override(overrides: dict, key: str, read):
    value = overrides.get(key)
    return read() if value is None else value


