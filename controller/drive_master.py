"""The master side of CiA 402: read a drive's state from its statusword, pick the controlword.

Written from the CiA 402 tables, independently of the emulator's drive (a real drive
answers the same bits). The enable sequence walks shutdown -> switch on -> enable
operation; a faulted drive is reset first (a rising edge of controlword bit 7).
"""

from __future__ import annotations

import enum


class DriveStatus(enum.Enum):
    NOT_READY_TO_SWITCH_ON = "not_ready_to_switch_on"
    SWITCH_ON_DISABLED = "switch_on_disabled"
    READY_TO_SWITCH_ON = "ready_to_switch_on"
    SWITCHED_ON = "switched_on"
    OPERATION_ENABLED = "operation_enabled"
    QUICK_STOP_ACTIVE = "quick_stop_active"
    FAULT_REACTION_ACTIVE = "fault_reaction_active"
    FAULT = "fault"
    UNKNOWN = "unknown"


# (mask, value) pairs of the CiA 402 statusword table, in the order they must be tried.
_STATUS_PATTERNS = (
    (0x4F, 0x00, DriveStatus.NOT_READY_TO_SWITCH_ON),
    (0x4F, 0x40, DriveStatus.SWITCH_ON_DISABLED),
    (0x6F, 0x21, DriveStatus.READY_TO_SWITCH_ON),
    (0x6F, 0x23, DriveStatus.SWITCHED_ON),
    (0x6F, 0x27, DriveStatus.OPERATION_ENABLED),
    (0x6F, 0x07, DriveStatus.QUICK_STOP_ACTIVE),
    (0x4F, 0x0F, DriveStatus.FAULT_REACTION_ACTIVE),
    (0x4F, 0x08, DriveStatus.FAULT),
)

CW_DISABLE_VOLTAGE = 0x00
CW_SHUTDOWN = 0x06
CW_SWITCH_ON = 0x07  # also "disable operation" from OPERATION_ENABLED
CW_ENABLE_OPERATION = 0x0F
CW_FAULT_RESET = 0x80

SW_INTERNAL_LIMIT_ACTIVE = 1 << 11


def drive_status(statusword: int) -> DriveStatus:
    for mask, value, status in _STATUS_PATTERNS:
        if statusword & mask == value:
            return status
    return DriveStatus.UNKNOWN


def controlword_towards_enabled(status: DriveStatus, last_controlword: int) -> int:
    """The next controlword that moves a drive in `status` towards OPERATION_ENABLED."""
    if status is DriveStatus.FAULT:
        # bit 7 must rise: send it only after a cycle without it
        return CW_DISABLE_VOLTAGE if last_controlword & CW_FAULT_RESET else CW_FAULT_RESET
    if status is DriveStatus.READY_TO_SWITCH_ON:
        return CW_SWITCH_ON
    if status in (DriveStatus.SWITCHED_ON, DriveStatus.OPERATION_ENABLED):
        return CW_ENABLE_OPERATION
    return CW_SHUTDOWN


def controlword_towards_disabled(status: DriveStatus) -> int:
    """Disable operation first (output off, power stage still on), then remove voltage."""
    if status is DriveStatus.OPERATION_ENABLED:
        return CW_SWITCH_ON
    return CW_DISABLE_VOLTAGE


def is_disabled(status: DriveStatus) -> bool:
    return status in (DriveStatus.SWITCH_ON_DISABLED, DriveStatus.FAULT)
