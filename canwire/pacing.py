"""The two pacings both daemons share: the same frames, two ways of advancing time."""

from __future__ import annotations

import enum


class Pacing(enum.Enum):
    REALTIME = "realtime"  # SYNC every period by the wall clock; the plant integrates against it
    LOCKSTEP = "lockstep"  # each SYNC advances the plant exactly one period: deterministic runs
