import math

import pytest

from emulator.drives.cia402 import (
    TRANSITIONS,
    Command,
    Drive,
    DriveState,
    Emergency,
    decode_controlword,
    statusword,
)

S = DriveState
C = Command

PERIOD = 0.001
CYCLES = 5
LIMIT = 2.0
T0 = 0.0

RPDO_TIMEOUT = Emergency(error_code=0x8250, error_register=0x11)
ERROR_RESET = Emergency(error_code=0x0000, error_register=0x00)
SOME_FAULT = Emergency(error_code=0x5000, error_register=0x01)

# How to reach each state from power-up with public calls only: updates, controlwords
# and an injected fault.
# None of these leaves bit 7 set, so a following 0x80 is a rising edge.
PATHS: dict[DriveState, list] = {
    S.NOT_READY_TO_SWITCH_ON: [],
    S.SWITCH_ON_DISABLED: ["update"],
    S.READY_TO_SWITCH_ON: ["update", 0x06],
    S.SWITCHED_ON: ["update", 0x06, 0x07],
    S.OPERATION_ENABLED: ["update", 0x06, 0x07, 0x0F],
    S.QUICK_STOP_ACTIVE: ["update", 0x06, 0x07, 0x0F, 0x02],
    S.FAULT_REACTION_ACTIVE: ["update", 0x06, 0x07, 0x0F, "fault"],
    S.FAULT: ["update", 0x06, 0x07, 0x0F, "fault", "update"],
}


def drive_in(state: DriveState, setpoint: float = 1.0) -> Drive:
    """A drive brought to `state` at time T0 (all steps at the same instant)."""
    drive = Drive(limit=LIMIT, watchdog_cycles=CYCLES, period_s=PERIOD)
    for step in PATHS[state]:
        if step == "update":
            drive.update(T0)
        elif step == "fault":
            drive.fault(SOME_FAULT)
        else:
            drive.on_command(T0, step, setpoint)
    assert drive.state is state
    return drive


# --- transition table, case by case --------------------------------------------

DV, QS, SD, SO, EO, FR = 0x00, 0x02, 0x06, 0x07, 0x0F, 0x80

# (from_state, controlword, expected_state); unlisted effects are "ignored".
TABLE_CASES = [
    # NOT_READY_TO_SWITCH_ON: no commanded transition at all
    (S.NOT_READY_TO_SWITCH_ON, DV, S.NOT_READY_TO_SWITCH_ON),
    (S.NOT_READY_TO_SWITCH_ON, QS, S.NOT_READY_TO_SWITCH_ON),
    (S.NOT_READY_TO_SWITCH_ON, SD, S.NOT_READY_TO_SWITCH_ON),
    (S.NOT_READY_TO_SWITCH_ON, SO, S.NOT_READY_TO_SWITCH_ON),
    (S.NOT_READY_TO_SWITCH_ON, EO, S.NOT_READY_TO_SWITCH_ON),
    (S.NOT_READY_TO_SWITCH_ON, FR, S.NOT_READY_TO_SWITCH_ON),
    # SWITCH_ON_DISABLED
    (S.SWITCH_ON_DISABLED, DV, S.SWITCH_ON_DISABLED),
    (S.SWITCH_ON_DISABLED, QS, S.SWITCH_ON_DISABLED),
    (S.SWITCH_ON_DISABLED, SD, S.READY_TO_SWITCH_ON),  # 2
    (S.SWITCH_ON_DISABLED, SO, S.SWITCH_ON_DISABLED),
    (S.SWITCH_ON_DISABLED, EO, S.SWITCH_ON_DISABLED),
    (S.SWITCH_ON_DISABLED, FR, S.SWITCH_ON_DISABLED),
    # READY_TO_SWITCH_ON
    (S.READY_TO_SWITCH_ON, DV, S.SWITCH_ON_DISABLED),  # 7
    (S.READY_TO_SWITCH_ON, QS, S.SWITCH_ON_DISABLED),  # 7
    (S.READY_TO_SWITCH_ON, SD, S.READY_TO_SWITCH_ON),
    (S.READY_TO_SWITCH_ON, SO, S.SWITCHED_ON),  # 3
    (S.READY_TO_SWITCH_ON, EO, S.OPERATION_ENABLED),  # 3 + 4
    (S.READY_TO_SWITCH_ON, FR, S.READY_TO_SWITCH_ON),
    # SWITCHED_ON
    (S.SWITCHED_ON, DV, S.SWITCH_ON_DISABLED),  # 10
    (S.SWITCHED_ON, QS, S.SWITCH_ON_DISABLED),  # 10
    (S.SWITCHED_ON, SD, S.READY_TO_SWITCH_ON),  # 6
    (S.SWITCHED_ON, SO, S.SWITCHED_ON),
    (S.SWITCHED_ON, EO, S.OPERATION_ENABLED),  # 4
    (S.SWITCHED_ON, FR, S.SWITCHED_ON),
    # OPERATION_ENABLED
    (S.OPERATION_ENABLED, DV, S.SWITCH_ON_DISABLED),  # 9
    (S.OPERATION_ENABLED, QS, S.QUICK_STOP_ACTIVE),  # 11
    (S.OPERATION_ENABLED, SD, S.READY_TO_SWITCH_ON),  # 8
    (S.OPERATION_ENABLED, SO, S.SWITCHED_ON),  # 5 (disable operation)
    (S.OPERATION_ENABLED, EO, S.OPERATION_ENABLED),
    (S.OPERATION_ENABLED, FR, S.OPERATION_ENABLED),
    # QUICK_STOP_ACTIVE (option code 2: no transition 16)
    (S.QUICK_STOP_ACTIVE, DV, S.SWITCH_ON_DISABLED),  # 12
    (S.QUICK_STOP_ACTIVE, QS, S.QUICK_STOP_ACTIVE),
    (S.QUICK_STOP_ACTIVE, SD, S.QUICK_STOP_ACTIVE),
    (S.QUICK_STOP_ACTIVE, SO, S.QUICK_STOP_ACTIVE),
    (S.QUICK_STOP_ACTIVE, EO, S.QUICK_STOP_ACTIVE),
    (S.QUICK_STOP_ACTIVE, FR, S.QUICK_STOP_ACTIVE),
    # FAULT_REACTION_ACTIVE: deaf to commands
    (S.FAULT_REACTION_ACTIVE, DV, S.FAULT_REACTION_ACTIVE),
    (S.FAULT_REACTION_ACTIVE, QS, S.FAULT_REACTION_ACTIVE),
    (S.FAULT_REACTION_ACTIVE, SD, S.FAULT_REACTION_ACTIVE),
    (S.FAULT_REACTION_ACTIVE, SO, S.FAULT_REACTION_ACTIVE),
    (S.FAULT_REACTION_ACTIVE, EO, S.FAULT_REACTION_ACTIVE),
    (S.FAULT_REACTION_ACTIVE, FR, S.FAULT_REACTION_ACTIVE),
    # FAULT: only a fault reset
    (S.FAULT, DV, S.FAULT),
    (S.FAULT, QS, S.FAULT),
    (S.FAULT, SD, S.FAULT),
    (S.FAULT, SO, S.FAULT),
    (S.FAULT, EO, S.FAULT),
    (S.FAULT, FR, S.SWITCH_ON_DISABLED),  # 15
]


def test_table_cases_cover_every_state_and_command() -> None:
    pairs = {(state, cw) for state, cw, _ in TABLE_CASES}
    assert pairs == {(s, cw) for s in S for cw in (DV, QS, SD, SO, EO, FR)}


@pytest.mark.parametrize("from_state, controlword, expected", TABLE_CASES)
def test_transition(from_state: DriveState, controlword: int, expected: DriveState) -> None:
    drive = drive_in(from_state)
    drive.on_command(T0, controlword, 1.0)  # ignored commands must not raise
    assert drive.state is expected


EXPECTED_TRANSITIONS = {
    (S.SWITCH_ON_DISABLED, C.SHUTDOWN): S.READY_TO_SWITCH_ON,
    (S.READY_TO_SWITCH_ON, C.SWITCH_ON): S.SWITCHED_ON,
    (S.READY_TO_SWITCH_ON, C.ENABLE_OPERATION): S.OPERATION_ENABLED,
    (S.SWITCHED_ON, C.ENABLE_OPERATION): S.OPERATION_ENABLED,
    (S.OPERATION_ENABLED, C.DISABLE_OPERATION): S.SWITCHED_ON,
    (S.SWITCHED_ON, C.SHUTDOWN): S.READY_TO_SWITCH_ON,
    (S.READY_TO_SWITCH_ON, C.DISABLE_VOLTAGE): S.SWITCH_ON_DISABLED,
    (S.READY_TO_SWITCH_ON, C.QUICK_STOP): S.SWITCH_ON_DISABLED,
    (S.OPERATION_ENABLED, C.SHUTDOWN): S.READY_TO_SWITCH_ON,
    (S.OPERATION_ENABLED, C.DISABLE_VOLTAGE): S.SWITCH_ON_DISABLED,
    (S.SWITCHED_ON, C.DISABLE_VOLTAGE): S.SWITCH_ON_DISABLED,
    (S.SWITCHED_ON, C.QUICK_STOP): S.SWITCH_ON_DISABLED,
    (S.OPERATION_ENABLED, C.QUICK_STOP): S.QUICK_STOP_ACTIVE,
    (S.QUICK_STOP_ACTIVE, C.DISABLE_VOLTAGE): S.SWITCH_ON_DISABLED,
    (S.FAULT, C.FAULT_RESET): S.SWITCH_ON_DISABLED,
}


def test_transition_table_is_exactly_the_standard_one() -> None:
    assert TRANSITIONS == EXPECTED_TRANSITIONS


# --- controlword decoding --------------------------------------------------------


@pytest.mark.parametrize(
    "low, expected",
    [
        (0x0, C.DISABLE_VOLTAGE), (0x1, C.DISABLE_VOLTAGE), (0x4, C.DISABLE_VOLTAGE),
        (0x5, C.DISABLE_VOLTAGE), (0x8, C.DISABLE_VOLTAGE), (0x9, C.DISABLE_VOLTAGE),
        (0xC, C.DISABLE_VOLTAGE), (0xD, C.DISABLE_VOLTAGE),
        (0x2, C.QUICK_STOP), (0x3, C.QUICK_STOP), (0xA, C.QUICK_STOP), (0xB, C.QUICK_STOP),
        (0x6, C.SHUTDOWN), (0xE, C.SHUTDOWN),
        (0x7, C.SWITCH_ON),
        (0xF, C.ENABLE_OPERATION),
    ],
)
def test_decode_low_nibble(low: int, expected: Command) -> None:
    assert decode_controlword(low, 0, S.READY_TO_SWITCH_ON) is expected
    # Bits 4..6 (mode specific) and 8 (halt) and above do not change the command.
    assert decode_controlword(low | 0x0170 | 0x8000, 0, S.READY_TO_SWITCH_ON) is expected


def test_decode_0x07_is_disable_operation_when_enabled() -> None:
    assert decode_controlword(0x07, 0x0F, S.OPERATION_ENABLED) is C.DISABLE_OPERATION
    assert decode_controlword(0x07, 0x06, S.READY_TO_SWITCH_ON) is C.SWITCH_ON


@pytest.mark.parametrize("low", range(16))
def test_decode_fault_reset_is_the_rising_edge_of_bit7(low: int) -> None:
    assert decode_controlword(0x80 | low, 0x00, S.FAULT) is C.FAULT_RESET
    assert decode_controlword(0x80 | low, 0x80, S.FAULT) is None  # held high: no command


def test_power_up_full_enable_sequence() -> None:
    drive = Drive(limit=LIMIT, watchdog_cycles=CYCLES, period_s=PERIOD)
    assert drive.state is S.NOT_READY_TO_SWITCH_ON
    assert drive.update(0.0) == []  # 0/1
    assert drive.state is S.SWITCH_ON_DISABLED
    steps = [(0x06, S.READY_TO_SWITCH_ON, 0x0231), (0x07, S.SWITCHED_ON, 0x0233),
             (0x0F, S.OPERATION_ENABLED, 0x0237)]
    for k, (cw, state, sw) in enumerate(steps, start=1):
        drive.on_command(k * PERIOD, cw, 1.25)
        assert drive.update(k * PERIOD) == []
        assert drive.state is state
        assert drive.statusword() == sw
    assert drive.output() == 1.25


def test_commands_before_power_up_completes_are_ignored() -> None:
    drive = Drive(limit=LIMIT, watchdog_cycles=CYCLES, period_s=PERIOD)
    drive.on_command(0.0, 0x06, 1.0)
    assert drive.state is S.NOT_READY_TO_SWITCH_ON
    drive.update(0.0)
    assert drive.state is S.SWITCH_ON_DISABLED


# --- statusword --------------------------------------------------------------------

STATUSWORDS = {
    S.NOT_READY_TO_SWITCH_ON: 0x0220,
    S.SWITCH_ON_DISABLED: 0x0260,
    S.READY_TO_SWITCH_ON: 0x0231,
    S.SWITCHED_ON: 0x0233,
    S.OPERATION_ENABLED: 0x0237,
    S.QUICK_STOP_ACTIVE: 0x0217,
    S.FAULT_REACTION_ACTIVE: 0x022F,
    S.FAULT: 0x0228,
}

# How a CiA 402 master recognises the state (statusword table, bits 0..3, 5, 6).
MASTER_DECODE = {
    S.NOT_READY_TO_SWITCH_ON: (0x4F, 0x00),
    S.SWITCH_ON_DISABLED: (0x4F, 0x40),
    S.READY_TO_SWITCH_ON: (0x6F, 0x21),
    S.SWITCHED_ON: (0x6F, 0x23),
    S.OPERATION_ENABLED: (0x6F, 0x27),
    S.QUICK_STOP_ACTIVE: (0x6F, 0x07),
    S.FAULT_REACTION_ACTIVE: (0x4F, 0x0F),
    S.FAULT: (0x4F, 0x08),
}


@pytest.mark.parametrize("state", list(S))
def test_statusword_value(state: DriveState) -> None:
    assert statusword(state, False) == STATUSWORDS[state]
    assert statusword(state, True) == STATUSWORDS[state] | 0x0800


@pytest.mark.parametrize("state", list(S))
def test_statusword_decodes_to_its_state_and_only_it(state: DriveState) -> None:
    word = statusword(state, False)
    matches = [s for s, (mask, value) in MASTER_DECODE.items() if word & mask == value]
    assert matches == [state]


@pytest.mark.parametrize("state", list(S))
def test_statusword_common_bits(state: DriveState) -> None:
    word = statusword(state, False)
    assert word & 0x0200  # remote
    voltage = state in {S.READY_TO_SWITCH_ON, S.SWITCHED_ON, S.OPERATION_ENABLED,
                        S.QUICK_STOP_ACTIVE}
    assert bool(word & 0x0010) == voltage
    assert bool(word & 0x0020) == (state is not S.QUICK_STOP_ACTIVE)  # active low


@pytest.mark.parametrize("state", list(S))
def test_drive_statusword_matches_function(state: DriveState) -> None:
    assert drive_in(state).statusword() == STATUSWORDS[state]


# --- output and limit ----------------------------------------------------------------


@pytest.mark.parametrize("state", [s for s in S if s is not S.OPERATION_ENABLED])
@pytest.mark.parametrize("setpoint", [1.5, -1.5, 1e9, -math.inf])
def test_output_exactly_zero_when_not_enabled(state: DriveState, setpoint: float) -> None:
    drive = drive_in(state, setpoint=setpoint)
    out = drive.output()
    assert out == 0.0 and math.copysign(1.0, out) == 1.0  # +0.0, not -0.0
    assert not drive.limit_active
    assert not drive.statusword() & 0x0800


@pytest.mark.parametrize(
    "setpoint, expected, limited",
    [
        (0.0, 0.0, False),
        (1.5, 1.5, False),
        (-1.5, -1.5, False),
        (LIMIT, LIMIT, False),  # at the limit is not beyond it
        (-LIMIT, -LIMIT, False),
        (2.5, LIMIT, True),
        (-7.0, -LIMIT, True),
        (math.inf, LIMIT, True),
        (-math.inf, -LIMIT, True),
    ],
)
def test_limit_clamping_and_bit11(setpoint: float, expected: float, limited: bool) -> None:
    drive = drive_in(S.OPERATION_ENABLED)
    drive.on_command(T0, 0x0F, setpoint)
    assert drive.output() == expected
    assert drive.limit_active is limited
    assert bool(drive.statusword() & 0x0800) is limited
    assert drive.statusword() & ~0x0800 == 0x0237


def test_limit_flag_follows_the_latest_setpoint() -> None:
    drive = drive_in(S.OPERATION_ENABLED)
    drive.on_command(T0, 0x0F, 5.0)
    assert drive.limit_active
    drive.on_command(T0 + PERIOD, 0x0F, 0.5)
    assert not drive.limit_active
    assert drive.output() == 0.5


def test_nan_setpoint_gives_zero_output() -> None:
    drive = drive_in(S.OPERATION_ENABLED)
    drive.on_command(T0, 0x0F, math.nan)
    assert drive.output() == 0.0


def test_disable_then_reenable_uses_new_setpoint() -> None:
    drive = drive_in(S.OPERATION_ENABLED, setpoint=1.0)
    drive.on_command(T0, 0x07, 1.0)
    assert drive.state is S.SWITCHED_ON and drive.output() == 0.0
    drive.on_command(T0, 0x0F, -0.75)
    assert drive.output() == -0.75


# --- quick stop and faults -------------------------------------------------------------


def test_quick_stop_zeroes_output_then_goes_to_switch_on_disabled() -> None:
    drive = drive_in(S.OPERATION_ENABLED, setpoint=1.0)
    drive.on_command(T0, 0x02, 1.0)
    assert drive.state is S.QUICK_STOP_ACTIVE
    assert drive.output() == 0.0
    assert drive.update(T0) == []
    assert drive.state is S.SWITCH_ON_DISABLED  # option code 2


@pytest.mark.parametrize("state", [s for s in S if s not in (S.FAULT_REACTION_ACTIVE, S.FAULT)])
def test_fault_from_any_state(state: DriveState) -> None:
    drive = drive_in(state, setpoint=1.0)
    drive.fault(SOME_FAULT)  # 13
    assert drive.state is S.FAULT_REACTION_ACTIVE
    assert drive.output() == 0.0
    assert drive.update(T0) == [SOME_FAULT]
    assert drive.state is S.FAULT  # 14, on the next update
    assert drive.update(T0) == []


def test_fault_while_faulted_is_ignored() -> None:
    drive = drive_in(S.FAULT)
    drive.fault(RPDO_TIMEOUT)
    assert drive.state is S.FAULT
    assert drive.update(T0) == []


# --- watchdog ----------------------------------------------------------------------------


def enabled_drive_with_last_command_at(k0: int) -> Drive:
    drive = Drive(limit=LIMIT, watchdog_cycles=CYCLES, period_s=PERIOD)
    drive.update(0.0)
    for cw in (0x06, 0x07, 0x0F):
        drive.on_command(k0 * PERIOD, cw, 1.0)
    return drive


@pytest.mark.parametrize("k0", [0, 3, 7, 100, 999, 123_457])
def test_watchdog_boundary_n_periods_ok(k0: int) -> None:
    drive = enabled_drive_with_last_command_at(k0)
    assert drive.update((k0 + CYCLES) * PERIOD) == []
    assert drive.state is S.OPERATION_ENABLED


@pytest.mark.parametrize("k0", [0, 3, 7, 100, 999, 123_457])
def test_watchdog_boundary_n_plus_one_periods_faults(k0: int) -> None:
    drive = enabled_drive_with_last_command_at(k0)
    assert drive.update((k0 + CYCLES + 1) * PERIOD) == [RPDO_TIMEOUT]
    assert drive.state is S.FAULT_REACTION_ACTIVE
    assert drive.output() == 0.0


def test_watchdog_tolerance_only_absorbs_rounding() -> None:
    late = enabled_drive_with_last_command_at(0)
    assert late.update(CYCLES * PERIOD * (1 + 1e-3)) == [RPDO_TIMEOUT]
    rounded = enabled_drive_with_last_command_at(0)
    assert rounded.update(CYCLES * PERIOD * (1 + 1e-9)) == []


def test_watchdog_in_a_cyclic_loop_tolerates_n_missing_commands() -> None:
    drive = drive_in(S.OPERATION_ENABLED)
    k = 0
    for k in range(1, 50):  # healthy: one command, then one update, each period
        drive.on_command(k * PERIOD, 0x0F, 1.0)
        assert drive.update(k * PERIOD) == []
    last = k
    for missed in range(1, CYCLES + 1):
        assert drive.update((last + missed) * PERIOD) == [], missed
    assert drive.update((last + CYCLES + 1) * PERIOD) == [RPDO_TIMEOUT]
    assert drive.update((last + CYCLES + 2) * PERIOD) == []
    assert drive.state is S.FAULT


@pytest.mark.parametrize(
    "state", [S.READY_TO_SWITCH_ON, S.SWITCHED_ON, S.OPERATION_ENABLED, S.QUICK_STOP_ACTIVE]
)
def test_watchdog_armed_states_fault_on_timeout(state: DriveState) -> None:
    drive = drive_in(state)
    assert drive.update(T0 + (CYCLES + 1) * PERIOD) == [RPDO_TIMEOUT]
    assert drive.state is S.FAULT_REACTION_ACTIVE
    assert drive.output() == 0.0
    assert drive.update(T0 + (CYCLES + 2) * PERIOD) == []
    assert drive.state is S.FAULT


@pytest.mark.parametrize("state", [S.SWITCH_ON_DISABLED, S.FAULT])
def test_watchdog_disarmed(state: DriveState) -> None:
    drive = drive_in(state)
    for t in (T0 + (CYCLES + 1) * PERIOD, T0 + 1000.0):
        assert drive.update(t) == []
        assert drive.state is state


def test_watchdog_disarmed_at_power_up() -> None:
    drive = Drive(limit=LIMIT, watchdog_cycles=CYCLES, period_s=PERIOD)
    assert drive.update(1000.0) == []  # long boot: no command yet, no fault
    assert drive.state is S.SWITCH_ON_DISABLED


def test_watchdog_disarmed_after_leaving_armed_states() -> None:
    drive = drive_in(S.OPERATION_ENABLED)
    drive.on_command(T0, 0x00, 0.0)  # disable voltage -> SWITCH_ON_DISABLED
    assert drive.update(T0 + 10.0) == []
    assert drive.state is S.SWITCH_ON_DISABLED


def test_any_valid_frame_feeds_the_watchdog_even_an_ignored_command() -> None:
    drive = drive_in(S.READY_TO_SWITCH_ON)
    for k in range(1, 100):
        drive.on_command(T0 + k * PERIOD, 0x06, 0.0)  # no transition, still a valid frame
        assert drive.update(T0 + k * PERIOD) == []
    assert drive.state is S.READY_TO_SWITCH_ON


def test_quick_stop_ends_normally_before_the_watchdog_fires() -> None:
    drive = drive_in(S.QUICK_STOP_ACTIVE)
    assert drive.update(T0 + CYCLES * PERIOD) == []
    assert drive.state is S.SWITCH_ON_DISABLED


# --- EMCY and fault reset ------------------------------------------------------------------


def timed_out_drive() -> Drive:
    drive = drive_in(S.OPERATION_ENABLED)
    assert drive.update(T0 + (CYCLES + 1) * PERIOD) == [RPDO_TIMEOUT]
    assert drive.update(T0 + (CYCLES + 2) * PERIOD) == []
    assert drive.state is S.FAULT
    return drive


def test_timeout_emcy_raised_exactly_once() -> None:
    drive = timed_out_drive()
    for k in range(10):
        assert drive.update(T0 + (CYCLES + 3 + k) * PERIOD) == []


def test_fault_reset_raises_error_reset_emcy_once() -> None:
    drive = timed_out_drive()
    t = T0 + 10 * CYCLES * PERIOD
    drive.on_command(t, 0x80, 0.0)
    assert drive.state is S.SWITCH_ON_DISABLED
    assert drive.update(t) == [ERROR_RESET]
    assert drive.update(t + PERIOD) == []


def test_fault_reset_requires_a_rising_edge() -> None:
    drive = drive_in(S.OPERATION_ENABLED)
    drive.on_command(T0, 0x8F, 1.0)  # bit 7 goes high while enabled: ignored reset
    assert drive.state is S.OPERATION_ENABLED
    drive.fault(SOME_FAULT)
    drive.update(T0)
    assert drive.state is S.FAULT
    drive.on_command(T0 + PERIOD, 0x80, 0.0)  # bit 7 still high: no edge
    drive.on_command(T0 + 2 * PERIOD, 0x80, 0.0)
    assert drive.state is S.FAULT
    drive.on_command(T0 + 3 * PERIOD, 0x00, 0.0)  # drop bit 7 (disable voltage: ignored)
    assert drive.state is S.FAULT
    drive.on_command(T0 + 4 * PERIOD, 0x80, 0.0)  # rising edge
    assert drive.state is S.SWITCH_ON_DISABLED
    assert drive.update(T0 + 4 * PERIOD) == [ERROR_RESET]


def test_reset_during_fault_reaction_is_ignored_and_consumes_the_edge() -> None:
    drive = drive_in(S.FAULT_REACTION_ACTIVE)
    drive.on_command(T0, 0x80, 0.0)
    assert drive.state is S.FAULT_REACTION_ACTIVE
    assert drive.update(T0) == [SOME_FAULT]
    assert drive.state is S.FAULT
    drive.on_command(T0 + PERIOD, 0x80, 0.0)  # held high
    assert drive.state is S.FAULT


def test_recover_after_reset_and_watchdog_rearms() -> None:
    drive = timed_out_drive()
    t = 1.0
    drive.on_command(t, 0x80, 0.0)
    for cw in (0x06, 0x07, 0x0F):
        drive.on_command(t, cw, 0.5)
    assert drive.update(t) == [ERROR_RESET]
    assert drive.state is S.OPERATION_ENABLED and drive.output() == 0.5
    assert drive.update(t + CYCLES * PERIOD) == []
    assert drive.update(t + (CYCLES + 1) * PERIOD) == [RPDO_TIMEOUT]


# --- construction ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    "limit, cycles, period",
    [(0.0, 5, 0.001), (-1.0, 5, 0.001), (math.inf, 5, 0.001), (math.nan, 5, 0.001),
     (1.0, 0, 0.001), (1.0, 5, 0.0), (1.0, 5, -0.001), (1.0, 5, math.nan)],
)
def test_constructor_rejects_bad_arguments(limit: float, cycles: int, period: float) -> None:
    with pytest.raises(ValueError):
        Drive(limit=limit, watchdog_cycles=cycles, period_s=period)
