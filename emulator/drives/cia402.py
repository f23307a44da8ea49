"""CiA 402 drive state machine of one emulated force/torque drive channel.

Time is always passed in (seconds, any monotonic origin); nothing here reads a clock,
so a run is reproducible and tests can hit exact boundaries.

Quick stop uses quick stop option code 2 ("slow down on quick stop ramp, then
transit to SWITCH ON DISABLED") with a zero-length ramp: a force/torque output
drops to zero at once, and the next update() takes transition 12. With codes 0..4
transition 16 (QUICK STOP ACTIVE -> OPERATION ENABLED) does not exist, so it is
not in the table.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass


class DriveState(enum.Enum):
    NOT_READY_TO_SWITCH_ON = enum.auto()
    SWITCH_ON_DISABLED = enum.auto()
    READY_TO_SWITCH_ON = enum.auto()
    SWITCHED_ON = enum.auto()
    OPERATION_ENABLED = enum.auto()
    QUICK_STOP_ACTIVE = enum.auto()
    FAULT_REACTION_ACTIVE = enum.auto()
    FAULT = enum.auto()


class Command(enum.Enum):
    SHUTDOWN = enum.auto()
    SWITCH_ON = enum.auto()
    ENABLE_OPERATION = enum.auto()
    DISABLE_VOLTAGE = enum.auto()
    QUICK_STOP = enum.auto()
    DISABLE_OPERATION = enum.auto()
    FAULT_RESET = enum.auto()


# --- statusword -------------------------------------------------------------

SW_READY_TO_SWITCH_ON = 1 << 0
SW_SWITCHED_ON = 1 << 1
SW_OPERATION_ENABLED = 1 << 2
SW_FAULT = 1 << 3
SW_VOLTAGE_ENABLED = 1 << 4
SW_QUICK_STOP = 1 << 5  # active low: 0 means a quick stop is in progress
SW_SWITCH_ON_DISABLED = 1 << 6
SW_REMOTE = 1 << 9
SW_INTERNAL_LIMIT_ACTIVE = 1 << 11

# Bits 0..3 and 6 from the CiA 402 statusword table. Where the table leaves bit 5
# as "x" we set it (no quick stop in progress), so it reads 0 only in
# QUICK_STOP_ACTIVE; masters decode those states with mask 0x4F, which ignores it.
_STATE_BITS: dict[DriveState, int] = {
    DriveState.NOT_READY_TO_SWITCH_ON: 0x0000 | SW_QUICK_STOP,
    DriveState.SWITCH_ON_DISABLED: SW_SWITCH_ON_DISABLED | SW_QUICK_STOP,
    DriveState.READY_TO_SWITCH_ON: 0x0001 | SW_VOLTAGE_ENABLED | SW_QUICK_STOP,
    DriveState.SWITCHED_ON: 0x0003 | SW_VOLTAGE_ENABLED | SW_QUICK_STOP,
    DriveState.OPERATION_ENABLED: 0x0007 | SW_VOLTAGE_ENABLED | SW_QUICK_STOP,
    DriveState.QUICK_STOP_ACTIVE: 0x0007 | SW_VOLTAGE_ENABLED,
    DriveState.FAULT_REACTION_ACTIVE: 0x000F | SW_QUICK_STOP,
    DriveState.FAULT: SW_FAULT | SW_QUICK_STOP,
}


def statusword(state: DriveState, limit_active: bool) -> int:
    """CiA 402 statusword (object 0x6041) for `state`; bit 9 (remote) is always set."""
    word = _STATE_BITS[state] | SW_REMOTE
    if limit_active:
        word |= SW_INTERNAL_LIMIT_ACTIVE
    return word


# --- controlword ------------------------------------------------------------

CW_FAULT_RESET = 1 << 7


def decode_controlword(controlword: int, previous: int, state: DriveState) -> Command | None:
    """The device control command in `controlword` (object 0x6040), per the CiA 402 table.

    Only bits 0..3 and 7 matter; bits 4..6 and 8.. are mode specific or halt and
    are ignored here. Fault reset is the 0->1 edge of bit 7 against `previous`.
    While bit 7 stays high there is no command: every other command of the table
    has bit 7 = 0, so a master must drop bit 7 after a reset.
    0x07 means "switch on" except in OPERATION_ENABLED, where the same bits mean
    "disable operation" (the table gives both commands the pattern 0 0111).
    """
    if controlword & CW_FAULT_RESET:
        return None if previous & CW_FAULT_RESET else Command.FAULT_RESET
    low = controlword & 0x0F
    if not low & 0x02:  # x x 0 x
        return Command.DISABLE_VOLTAGE
    if not low & 0x04:  # x 0 1 x
        return Command.QUICK_STOP
    if not low & 0x01:  # x 1 1 0
        return Command.SHUTDOWN
    if low == 0x0F:  # 1 1 1 1 (also the combined "switch on + enable operation")
        return Command.ENABLE_OPERATION
    if state is DriveState.OPERATION_ENABLED:  # 0 1 1 1
        return Command.DISABLE_OPERATION
    return Command.SWITCH_ON


_S = DriveState
_C = Command

# Commanded transitions; a (state, command) pair absent here is ignored, as real
# drives do. Automatic ones are in Drive: 0/1 power-up, 12 end of quick stop,
# 13 fault, 14 end of fault reaction.
TRANSITIONS: dict[tuple[DriveState, Command], DriveState] = {
    (_S.SWITCH_ON_DISABLED, _C.SHUTDOWN): _S.READY_TO_SWITCH_ON,  # 2
    (_S.READY_TO_SWITCH_ON, _C.SWITCH_ON): _S.SWITCHED_ON,  # 3
    # 0x0F from READY: transition 3 then the automatic 4 of "switch on + enable".
    (_S.READY_TO_SWITCH_ON, _C.ENABLE_OPERATION): _S.OPERATION_ENABLED,  # 3 + 4
    (_S.SWITCHED_ON, _C.ENABLE_OPERATION): _S.OPERATION_ENABLED,  # 4
    (_S.OPERATION_ENABLED, _C.DISABLE_OPERATION): _S.SWITCHED_ON,  # 5
    (_S.SWITCHED_ON, _C.SHUTDOWN): _S.READY_TO_SWITCH_ON,  # 6
    (_S.READY_TO_SWITCH_ON, _C.DISABLE_VOLTAGE): _S.SWITCH_ON_DISABLED,  # 7
    (_S.READY_TO_SWITCH_ON, _C.QUICK_STOP): _S.SWITCH_ON_DISABLED,  # 7
    (_S.OPERATION_ENABLED, _C.SHUTDOWN): _S.READY_TO_SWITCH_ON,  # 8
    (_S.OPERATION_ENABLED, _C.DISABLE_VOLTAGE): _S.SWITCH_ON_DISABLED,  # 9
    (_S.SWITCHED_ON, _C.DISABLE_VOLTAGE): _S.SWITCH_ON_DISABLED,  # 10
    (_S.SWITCHED_ON, _C.QUICK_STOP): _S.SWITCH_ON_DISABLED,  # 10
    (_S.OPERATION_ENABLED, _C.QUICK_STOP): _S.QUICK_STOP_ACTIVE,  # 11
    (_S.QUICK_STOP_ACTIVE, _C.DISABLE_VOLTAGE): _S.SWITCH_ON_DISABLED,  # 12
    (_S.FAULT, _C.FAULT_RESET): _S.SWITCH_ON_DISABLED,  # 15
    # 16 (QUICK_STOP_ACTIVE + enable operation) omitted: not with option code 2.
}


# --- emergency --------------------------------------------------------------


@dataclass(frozen=True)
class Emergency:
    """One EMCY event (CiA 301): error code and error register (object 0x1001)."""

    error_code: int
    error_register: int


EMCY_RPDO_TIMEOUT = Emergency(error_code=0x8250, error_register=0x11)  # generic + comm.
EMCY_ERROR_RESET = Emergency(error_code=0x0000, error_register=0x00)
# CiA 301 "CAN-ID collision": another node produces on an ID of this node's bus (canwire/busfault.py)
EMCY_ID_COLLISION = Emergency(error_code=0x8150, error_register=0x11)
EMCY_HEARTBEAT_LOST = Emergency(error_code=0x8130, error_register=0x11)  # CiA 301: life guard or heartbeat error

_WATCHDOG_ARMED = frozenset(
    {_S.READY_TO_SWITCH_ON, _S.SWITCHED_ON, _S.OPERATION_ENABLED, _S.QUICK_STOP_ACTIVE}
)
_FAULTED = frozenset({_S.FAULT_REACTION_ACTIVE, _S.FAULT})

# Fraction of a period by which a command may be late beyond the deadline and still
# count as on time: absorbs float rounding of t (e.g. 8*0.001 - 3*0.001 > 0.005).
_WATCHDOG_TOLERANCE = 1e-6


# --- drive ------------------------------------------------------------------


class Drive:
    """One emulated drive channel: CiA 402 states, a clamped setpoint, a command watchdog.

    Watchdog: armed in READY_TO_SWITCH_ON, SWITCHED_ON, OPERATION_ENABLED and
    QUICK_STOP_ACTIVE. update(t) faults when t - t_last > watchdog_cycles * period_s,
    t_last being the time of the last valid command: a command exactly
    watchdog_cycles periods old is still on time. With one command and one update per
    period, watchdog_cycles consecutive missing commands are tolerated and the update
    of the cycle whose command is the (watchdog_cycles + 1)-th missing one faults.
    """

    def __init__(self, limit: float, watchdog_cycles: int, period_s: float) -> None:
        if not (math.isfinite(limit) and limit > 0):
            raise ValueError(f"limit must be finite and positive, got {limit}")
        if watchdog_cycles < 1:
            raise ValueError(f"watchdog_cycles must be >= 1, got {watchdog_cycles}")
        if not (math.isfinite(period_s) and period_s > 0):
            raise ValueError(f"period_s must be finite and positive, got {period_s}")
        self._limit = float(limit)
        self._timeout_s = watchdog_cycles * period_s
        self._tolerance_s = _WATCHDOG_TOLERANCE * period_s
        self._state = DriveState.NOT_READY_TO_SWITCH_ON
        self._setpoint = 0.0
        self._previous_controlword = 0
        self._last_command_t: float | None = None
        self._pending: list[Emergency] = []

    @property
    def state(self) -> DriveState:
        return self._state

    @property
    def limit_active(self) -> bool:
        """True when output() is saturated at +-limit (only possible when enabled)."""
        return self._state is DriveState.OPERATION_ENABLED and abs(self._setpoint) > self._limit

    def statusword(self) -> int:
        return statusword(self._state, self.limit_active)

    def output(self) -> float:
        """The setpoint clamped to +-limit when OPERATION_ENABLED, else exactly 0.0."""
        if self._state is not DriveState.OPERATION_ENABLED or math.isnan(self._setpoint):
            return 0.0
        return min(max(self._setpoint, -self._limit), self._limit)

    def on_command(self, t: float, controlword: int, setpoint: float) -> None:
        """A valid command frame arrived at time t: apply its controlword, keep its setpoint."""
        self._last_command_t = t
        self._setpoint = float(setpoint)
        command = decode_controlword(controlword, self._previous_controlword, self._state)
        self._previous_controlword = controlword
        if command is None:
            return
        new_state = TRANSITIONS.get((self._state, command), self._state)
        if self._state is DriveState.FAULT and new_state is not DriveState.FAULT:
            self._pending.append(EMCY_ERROR_RESET)
        self._state = new_state

    def fault(self, emergency: Emergency) -> None:
        """Transition 13 from any non-fault state; `emergency` comes out of the next update()."""
        if self._state in _FAULTED:
            return
        self._state = DriveState.FAULT_REACTION_ACTIVE
        self._pending.append(emergency)

    def update(self, t: float) -> list[Emergency]:
        """Run the watchdog and the automatic transitions at time t; return EMCYs raised."""
        self._step(t)
        raised, self._pending = self._pending, []
        return raised

    def _step(self, t: float) -> None:
        state = self._state
        if state is DriveState.NOT_READY_TO_SWITCH_ON:
            self._state = DriveState.SWITCH_ON_DISABLED  # 0/1: self-test done
        elif state is DriveState.FAULT_REACTION_ACTIVE:
            self._state = DriveState.FAULT  # 14: output already zero
        elif self._watchdog_expired(t):
            self.fault(EMCY_RPDO_TIMEOUT)  # 13
        elif state is DriveState.QUICK_STOP_ACTIVE:
            self._state = DriveState.SWITCH_ON_DISABLED  # 12: zero-length ramp done

    def _watchdog_expired(self, t: float) -> bool:
        if self._state not in _WATCHDOG_ARMED or self._last_command_t is None:
            return False
        return t - self._last_command_t > self._timeout_s + self._tolerance_s
