"""The controller's ControlLoop against a real EmulatorService, in lockstep on a virtual bus.

The emulator runs `service.run(should_stop)` in a background thread; the controller runs in
the test thread. In lockstep each controller cycle is one SYNC and one rig period, so cycle
numbers are exact and nothing depends on the wall clock (timeouts only bound a silent bus).
Faults are injected from the emulator thread, between frames, through its should_stop hook.

Also here: the CiA 402 master (controller/drive_master.py) against the emulated drive's own
statuswords and state machine (tests may import both packages; the packages may not).
"""

from __future__ import annotations

import copy
import dataclasses
import math
import threading
import time
import uuid
from pathlib import Path
from typing import Callable

import can
import numpy as np
import pytest

from canwire.codec import BusCodec
from canwire.nmt import NmtCommand
from controller.bus_io import ControllerBus, CycleFeedback
from controller.rigs.fine_stage.config import ControllerConfig, load_controller_config
from controller.drive_master import (
    CW_DISABLE_VOLTAGE,
    CW_ENABLE_OPERATION,
    CW_FAULT_RESET,
    CW_SHUTDOWN,
    CW_SWITCH_ON,
    DriveStatus,
    controlword_towards_disabled,
    controlword_towards_enabled,
    drive_status,
    is_disabled,
)
from controller.rigs.fine_stage.law import build_fine_stage_law, step_reference
from controller.loop import ControlLoop, Outcome, Pacing, RunResult
from controller.results import emcy_report
from emulator.config import EmulatorConfig, load_emulator_config
from emulator.drives.cia402 import Drive, DriveState, Emergency, statusword
from emulator.service import EmulatorService
from emulator.service import Pacing as EmulatorPacing
from test_cia402 import drive_in  # the same public-call paths to each drive state

ROOT = Path(__file__).resolve().parent.parent
RIG = ROOT / "rigs" / "fine_stage"
DURATION_S = 0.3
# Connect takes one SYNC (every node answers the first), enable four (0x06, 0x07, 0x0F, then
# the cycle whose feedback shows OPERATION_ENABLED): the closed loop's row i is SYNC i + 6.
SYNCS_BEFORE_CLOSED_LOOP = 5


# ---- fixtures ---------------------------------------------------------------------------------


def _with_timing(config: ControllerConfig, **timing) -> ControllerConfig:
    return dataclasses.replace(config, timing=dataclasses.replace(config.timing, **timing))


@pytest.fixture(scope="module")
def emulator_config() -> EmulatorConfig:
    return load_emulator_config(RIG / "emulator.toml")


@pytest.fixture(scope="module")
def controller_config() -> ControllerConfig:
    # A silent emulator costs this much wall time per cycle; a live one answers in well under 1 ms.
    return _with_timing(load_controller_config(RIG / "controller.toml", duration_s=DURATION_S),
                        lockstep_feedback_timeout_s=0.5)


@pytest.fixture(scope="module")
def law_template(controller_config):
    law, _design = build_fine_stage_law(controller_config)  # the margin analysis is slow: once
    return law


@pytest.fixture(scope="module")
def role_to_drive(emulator_config, controller_config) -> dict[str, str]:
    """Controller role -> emulator drive name, matched by the command message they share."""
    by_message = {d.command_message: d.name for d in emulator_config.drives}
    return {role: by_message[d.command_message] for role, d in controller_config.drives.items()}


class DropCommands:
    """The controller's bus, losing every command frame from its `from_sync`-th SYNC on."""

    def __init__(self, bus: can.BusABC, config: ControllerConfig, from_sync: int):
        self.bus = bus
        self.from_sync = from_sync
        self.sync_id = config.db.get_message_by_name(config.sync_message).frame_id
        self.command_ids = {config.db.get_message_by_name(d.command_message).frame_id for d in config.drives.values()}
        self.syncs = 0
        self.dropped = 0

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if msg.arbitration_id == self.sync_id:
            self.syncs += 1
        elif msg.arbitration_id in self.command_ids and self.syncs >= self.from_sync:
            self.dropped += 1
            return
        self.bus.send(msg, timeout)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        return self.bus.recv(timeout)


class Rig:
    """An emulator thread and a controller on one fresh virtual channel, plus a listener."""

    def __init__(
        self,
        emulator_config: EmulatorConfig,
        controller_config: ControllerConfig,
        law,
        emulator_hook: Callable[[EmulatorService], bool] | None = None,
        wrap_controller_bus: Callable[[can.BusABC], object] | None = None,
        faults: list | None = None,
    ):
        self.config = controller_config
        self.law = copy.deepcopy(law)
        channel = f"test-loop-{uuid.uuid4().hex}"
        self.emulator_bus = can.Bus(interface="virtual", channel=channel)
        self.controller_raw_bus = can.Bus(interface="virtual", channel=channel)
        self.listener = can.Bus(interface="virtual", channel=channel)
        self.service = EmulatorService(emulator_config, self.emulator_bus, EmulatorPacing.LOCKSTEP, faults=faults)
        bus = wrap_controller_bus(self.controller_raw_bus) if wrap_controller_bus else self.controller_raw_bus
        self.controller_bus = ControllerBus(controller_config, bus)
        self.hook = emulator_hook
        self.loop: ControlLoop | None = None
        self.emulator_error: BaseException | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, name="emulator", daemon=True)
        self._listened: list[can.Message] = []

    def _serve(self) -> None:
        try:
            self.service.run(lambda: self._stop.is_set() or bool(self.hook and self.hook(self.service)))
        except BaseException as exc:  # surfaced by stop_emulator()
            self.emulator_error = exc

    def start(self) -> "Rig":
        self._thread.start()
        return self

    def run(self, should_stop: Callable[[], bool] = lambda: False, config: ControllerConfig | None = None) -> RunResult:
        config = config or self.config
        self.loop = ControlLoop(
            config, self.controller_bus, self.law, step_reference(config.scenario), Pacing.LOCKSTEP, should_stop
        )
        return self.loop.run()

    def stop_emulator(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=10)
        assert not self._thread.is_alive(), "emulator thread did not stop"
        assert self.emulator_error is None, f"emulator thread raised {self.emulator_error!r}"

    def frames(self) -> list[can.Message]:
        """Every frame that went over the bus so far, in order."""
        while (frame := self.listener.recv(timeout=0)) is not None:
            self._listened.append(frame)
        return self._listened

    def sync_frames(self) -> int:
        sync_id = self.config.db.get_message_by_name(self.config.sync_message).frame_id
        return sum(1 for f in self.frames() if f.arbitration_id == sync_id)

    def commands(self) -> dict[str, list[tuple[int, float]]]:
        """Every command frame that went over the bus, by role: (controlword, setpoint)."""
        self.frames()
        by_id = {}
        for role, d in self.config.drives.items():
            message = self.config.db.get_message_by_name(d.command_message)
            by_id[message.frame_id] = (role, message, d)
        out: dict[str, list[tuple[int, float]]] = {role: [] for role in self.config.drives}
        for frame in self._listened:
            if frame.arbitration_id in by_id:
                role, message, d = by_id[frame.arbitration_id]
                signals = message.decode(bytes(frame.data), decode_choices=False)
                out[role].append((int(signals[d.controlword_signal]), float(signals[d.setpoint_signal])))
        return out

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=10)
        for bus in (self.listener, self.controller_raw_bus, self.emulator_bus):
            bus.shutdown()


@pytest.fixture
def make_rig(emulator_config, controller_config, law_template):
    rigs: list[Rig] = []

    def make(**kwargs) -> Rig:
        rig = Rig(emulator_config, kwargs.pop("controller_config", controller_config), law_template, **kwargs)
        rigs.append(rig)
        return rig.start()

    yield make
    for rig in rigs:
        rig.close()


def _dedupe(words: list[int]) -> list[int]:
    return [w for i, w in enumerate(words) if i == 0 or words[i - 1] != w]


def _disabling(controlword: int) -> bool:
    """No "enable operation" (bit 3) and no fault reset: the drive's output is off."""
    return not controlword & 0x08 and not controlword & CW_FAULT_RESET


# ---- a clean run --------------------------------------------------------------------------------


def test_clean_lockstep_run_completes_disabled_and_on_target(make_rig, controller_config, role_to_drive) -> None:
    rig = make_rig()
    run = rig.run()
    rig.stop_emulator()

    n_cycles = round(DURATION_S / controller_config.timing.period_s)
    assert run.outcome is Outcome.COMPLETED, run.reason
    assert run.reason == f"{n_cycles} closed-loop cycles"
    assert len(run.trace.t) == n_cycles
    assert all(run.trace.fresh)
    assert run.timing.incomplete_feedback == 0
    assert run.emergencies == []

    # The drives end disabled, as the emulator sees them.
    report = rig.service.report()
    assert report["drive_states"] == {name: "SWITCH_ON_DISABLED" for name in role_to_drive.values()}
    assert report["sync_count"] == rig.sync_frames()  # every SYNC answered, none lost
    last = {role: frames[-1] for role, frames in rig.commands().items()}
    assert last == {role: (CW_DISABLE_VOLTAGE, 0.0) for role in controller_config.drives}

    # x reaches the 100 um step within 2 % by the end, measured and true; theta_y stays near 0.
    step = controller_config.scenario.step_m
    assert step == pytest.approx(100e-6)
    band = controller_config.scenario.x_settle_band
    assert band == pytest.approx(0.02)
    assert abs(run.trace.measured["x_m"][-1] - step) <= band * step
    assert abs(run.trace.true["x_m"][-1] - step) <= band * step
    assert max(abs(v) for v in run.trace.true["theta_y"]) < 1e-4

    # No frame errors on either side.
    assert report["frames"]["errors"] == {}
    assert dict(rig.controller_bus.codec.stats.errors) == {}


class SteppedClock:
    """A realtime loop's clock that moves only when the loop sleeps, or when a test makes the
    process late (`stall`): which slots a run skips is then exact."""

    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now

    def sleep(self, seconds: float) -> None:
        self.now += max(seconds, 0.0)

    def stall(self, seconds: float) -> None:
        self.now += seconds


def test_a_realtime_slot_the_loop_is_late_for_is_skipped_and_the_run_keeps_the_slot_time(make_rig, controller_config) -> None:
    """A realtime loop away 3.5 periods after the cycle at 0.1 s: the next two slots are
    skipped, the reference and the trace go on at the slots' times (the plant's time went on),
    and the run ends at its duration with two rows fewer, saying so."""
    rig = make_rig()
    period = controller_config.timing.period_s
    clock = SteppedClock()

    def stall_once(t: float, _duration: float) -> None:
        if abs(t - 0.1) < 1e-9:
            clock.stall(3.5 * period)

    loop = ControlLoop(controller_config, rig.controller_bus, rig.law, step_reference(controller_config.scenario),
                       Pacing.REALTIME, clock=clock, sleep=clock.sleep, progress=stall_once)
    run = loop.run()
    rig.stop_emulator()

    n_slots = round(DURATION_S / period)
    assert run.outcome is Outcome.COMPLETED, run.reason
    assert run.reason == f"{n_slots - 2} closed-loop cycles (2 slots skipped)"
    slots = np.round(np.asarray(run.trace.t) / period).astype(int)
    assert slots.tolist() == [k for k in range(n_slots) if k not in (101, 102)]
    assert run.timing.skipped_slots == 2 and run.trace.last_t(period) == pytest.approx((n_slots - 1) * period)


def test_true_and_measured_x_are_the_same_sample(make_rig) -> None:
    rig = make_rig()
    run = rig.run()
    rig.stop_emulator()
    # Regression: the TRUTH frames follow the drive feedback on the bus, so a collect() that
    # stopped at the last drive answer used to read them a cycle late (true lagged measured).
    measured, true = run.trace.measured["x_m"], run.trace.true["x_m"]
    assert max(true) > 50e-6
    # The sensor quantises to 1 nm, the truth to 0.1 nm: the same sample agrees within 1 nm.
    assert max(abs(m - t) for m, t in zip(measured, true)) <= 1e-9


def test_a_slow_first_answer_is_waited_for_in_lockstep(make_rig, controller_config) -> None:
    """Regression: the connect phase waited 50 ms per SYNC, so on a slow machine (the CI's VM)
    the first answer was taken for the second SYNC's and the run stayed one answer behind."""
    clean = make_rig().run()
    slow_start = threading.Event()

    def answer_the_first_sync_late(_service: EmulatorService) -> bool:
        if not slow_start.is_set():
            slow_start.set()
            time.sleep(0.2)  # longer than the old 50 ms, within the 0.5 s lockstep timeout
        return False

    rig = make_rig(emulator_hook=answer_the_first_sync_late)
    run = rig.run()
    rig.stop_emulator()
    assert run.outcome is Outcome.COMPLETED, run.reason
    assert rig.service.sync_count == rig.sync_frames()
    assert run.trace.true == clean.trace.true  # the same run, SYNC for SYNC
    assert run.timing.late_frames == 0


# ---- stale feedback -----------------------------------------------------------------------------


def test_stale_feedback_holds_the_last_command_then_feedback_lost(make_rig, controller_config) -> None:
    # Each silent cycle waits the lockstep timeout: a short hold keeps the test short. The
    # heartbeat consumer, which would notice the gone emulator first, is given longer.
    hold = 5
    config = _with_timing(controller_config, lockstep_feedback_timeout_s=0.2, stale_feedback_cycles=hold,
                          heartbeat_consumer_s=60.0)
    stop_after = SYNCS_BEFORE_CLOSED_LOOP + 30  # the emulator answers 30 closed-loop SYNCs, then is gone
    rig = make_rig(controller_config=config, emulator_hook=lambda service: service.sync_count >= stop_after)
    run = rig.run()
    rig.stop_emulator()

    assert run.outcome is Outcome.FEEDBACK_LOST, run.reason
    roles = list(config.drives) + list(config.sensors)
    assert run.reason == f"no valid feedback from {', '.join(roles)} for {hold} cycles"
    for role in roles:
        assert role in run.reason
    assert rig.service.sync_count == stop_after

    # The trace: 30 fresh rows, then `hold` stale rows with the last fresh command held.
    trace = run.trace
    fresh_rows = stop_after - SYNCS_BEFORE_CLOSED_LOOP
    assert trace.fresh == [True] * fresh_rows + [False] * hold
    last_fresh = {role: values[fresh_rows - 1] for role, values in trace.commands.items()}
    assert any(abs(v) > 0 for v in last_fresh.values())
    for i in range(fresh_rows, fresh_rows + hold):
        assert {role: values[i] for role, values in trace.commands.items()} == last_fresh
        assert all(math.isnan(values[i]) for values in trace.measured.values())

    # On the bus: the held command went out `hold` more times, then only zero setpoints with
    # a disabling controlword. The master cannot see the drives' states any more, so it
    # removes voltage at once (0x00) rather than stepping down, until its bounded wait ends.
    sent = rig.commands()
    for role, frames in sent.items():
        scale = config.db.get_message_by_name(config.drives[role].command_message).get_signal_by_name(
            config.drives[role].setpoint_signal
        ).scale
        first_disable = next(i for i, (cw, _) in enumerate(frames) if _disabling(cw) and i > 5)
        held = frames[first_disable - hold - 1 : first_disable]
        assert len(set(held)) == 1, (role, held)
        assert held[0][0] == CW_ENABLE_OPERATION
        assert held[0][1] == pytest.approx(last_fresh[role], abs=scale)
        tail = frames[first_disable:]
        assert tail and all(_disabling(cw) and sp == 0.0 for cw, sp in tail), (role, tail)
        assert frames[-1] == (CW_DISABLE_VOLTAGE, 0.0)


# ---- a drive fault mid-run ----------------------------------------------------------------------

FAULT_AT_SYNC = SYNCS_BEFORE_CLOSED_LOOP + 35
OVERCURRENT = Emergency(error_code=0x2310, error_register=0x03)


def test_a_gone_emulator_is_noticed_by_its_heartbeats_within_the_first_silent_cycle(make_rig, controller_config) -> None:
    """Lockstep waits long for an answer (here 5 s a SYNC, 20 SYNCs held): the drives'
    heartbeats, which stop with the emulator, end the wait at the consumer time instead."""
    config = _with_timing(controller_config, lockstep_feedback_timeout_s=5.0, stale_feedback_cycles=20)
    stop_after = SYNCS_BEFORE_CLOSED_LOOP + 30
    rig = make_rig(controller_config=config, emulator_hook=lambda service: service.sync_count >= stop_after)
    run = rig.run()
    rig.stop_emulator()
    assert run.outcome is Outcome.FEEDBACK_LOST, run.reason
    assert run.reason.startswith(f"no heartbeat from {', '.join(config.drives)} within the consumer time (0.5 s)")
    assert run.trace.fresh == [True] * 30 + [False]  # one silent cycle, cut short, not 20 of 5 s


def test_injected_drive_fault_stops_the_run_naming_the_drive(make_rig, role_to_drive) -> None:
    injected = []

    def fault_once(service: EmulatorService) -> bool:  # in the emulator thread, between frames
        if service.sync_count == FAULT_AT_SYNC and not injected:
            service.rig.drives[role_to_drive["f_x1"]].fault(OVERCURRENT)
            injected.append(service.sync_count)
        return False

    rig = make_rig(emulator_hook=fault_once)
    run = rig.run()
    rig.stop_emulator()

    assert injected == [FAULT_AT_SYNC]
    assert run.outcome is Outcome.DRIVE_FAULT, run.reason
    assert run.reason == "drive fault on f_x1"
    assert run.emergencies == [("f_x1", OVERCURRENT.error_code, OVERCURRENT.error_register)]
    # Seen at the very next SYNC: FAULT_REACTION_ACTIVE -> FAULT and the EMCY with it.
    assert len(run.trace.t) == FAULT_AT_SYNC + 1 - SYNCS_BEFORE_CLOSED_LOOP
    states = rig.service.report()["drive_states"]
    assert states == {role_to_drive["f_x1"]: "FAULT", role_to_drive["f_x2"]: "SWITCH_ON_DISABLED",
                      role_to_drive["tau_y"]: "SWITCH_ON_DISABLED"}
    sent = rig.commands()
    assert sent["f_x1"][-1] == (CW_DISABLE_VOLTAGE, 0.0)
    assert all(frames[-1] == (CW_DISABLE_VOLTAGE, 0.0) for frames in sent.values())


def test_command_watchdog_fault_stops_the_run_naming_every_drive(
    make_rig, emulator_config, controller_config, role_to_drive
) -> None:
    drop_from = SYNCS_BEFORE_CLOSED_LOOP + 20
    w = emulator_config.drives[0].watchdog_cycles
    assert {d.watchdog_cycles for d in emulator_config.drives} == {w}
    assert drop_from + w < SYNCS_BEFORE_CLOSED_LOOP + round(DURATION_S / controller_config.timing.period_s)
    wrapper: list[DropCommands] = []

    def wrap(bus: can.BusABC) -> DropCommands:
        wrapper.append(DropCommands(bus, controller_config, drop_from))
        return wrapper[0]

    rig = make_rig(wrap_controller_bus=wrap)
    run = rig.run()
    rig.stop_emulator()

    assert run.outcome is Outcome.DRIVE_FAULT, run.reason
    assert run.reason == "drive fault on f_x1, f_x2, tau_y"
    assert sorted(run.emergencies) == sorted((role, 0x8250, 0x11) for role in controller_config.drives)
    # The last command that arrived answered SYNC drop_from - 1; the drives tolerate
    # watchdog_cycles silent SYNCs and fault at the next. A command delayed by a full period
    # lands just after that tick's watchdog check, which tolerates one SYNC more: on the rig's
    # modelled bus every command takes effect at the next SYNC, a full period after its own.
    assert rig.service.report()["bus_model"]["command_effect_after_periods"].keys() == {1}
    extra = 1
    assert len(run.trace.t) == drop_from + w + extra - SYNCS_BEFORE_CLOSED_LOOP
    assert all(run.trace.fresh)
    assert wrapper[0].dropped > 0
    assert rig.service.report()["drive_states"] == {name: "FAULT" for name in role_to_drive.values()}
    assert rig.service.report()["frames"]["errors"] == {}


# ---- the enable sequence from a faulted drive -----------------------------------------------------


def test_enable_sequence_resets_a_drive_that_starts_in_fault(make_rig, controller_config, role_to_drive) -> None:
    short = dataclasses.replace(controller_config, scenario=dataclasses.replace(controller_config.scenario, duration_s=0.05))
    some_fault = Emergency(error_code=0x5000, error_register=0x01)
    rig = make_rig(controller_config=short)
    # Before the first SYNC (the thread only waits for frames): the drive's first update
    # takes it to FAULT and sends the EMCY.
    rig.service.rig.drives[role_to_drive["f_x1"]].fault(some_fault)
    run = rig.run()
    rig.stop_emulator()

    assert run.outcome is Outcome.COMPLETED, run.reason
    assert run.emergencies == [("f_x1", 0x5000, 0x01), ("f_x1", 0x0000, 0x00)]
    # The results report the fault as the emergency and the 0x0000 that follows it as its reset.
    assert emcy_report(run.emergencies) == {
        "emergencies": [{"drive": "f_x1", "error_code": "0x5000", "error_register": "0x01"}], "error_resets": ["f_x1"]}
    words = {role: _dedupe([cw for cw, _ in frames]) for role, frames in rig.commands().items()}
    # Reset (rising edge of bit 7), then shutdown, switch on, enable; at the end disable.
    assert words["f_x1"] == [CW_FAULT_RESET, CW_SHUTDOWN, CW_SWITCH_ON, CW_ENABLE_OPERATION, CW_SWITCH_ON,
                             CW_DISABLE_VOLTAGE]
    for role in ("f_x2", "tau_y"):
        assert words[role] == [CW_SHUTDOWN, CW_SWITCH_ON, CW_ENABLE_OPERATION, CW_SWITCH_ON, CW_DISABLE_VOLTAGE]
    assert rig.service.report()["drive_states"] == {name: "SWITCH_ON_DISABLED" for name in role_to_drive.values()}


# ---- stop requests ------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "phase, reason",
    [("connect", "stop requested while connecting"), ("enable", "stop requested while enabling"),
     ("scenario", "stop requested during the scenario")],
)
def test_stop_request_gives_stopped_and_disabled_drives(make_rig, role_to_drive, phase, reason) -> None:
    rig = make_rig()
    calls = []

    def should_stop() -> bool:
        calls.append(1)
        if phase == "connect":
            return True
        if phase == "enable":
            return len(calls) >= 3  # 1 connect cycle, 1 enable cycle, then stop
        return len(rig.loop.trace.t) >= 50

    run = rig.run(should_stop)
    rig.stop_emulator()
    assert run.outcome is Outcome.STOPPED
    assert run.reason == reason
    assert len(run.trace.t) == (50 if phase == "scenario" else 0)
    assert rig.service.report()["drive_states"] == {name: "SWITCH_ON_DISABLED" for name in role_to_drive.values()}
    sent = rig.commands()
    for frames in sent.values():
        if phase == "connect":
            assert frames == [(CW_DISABLE_VOLTAGE, 0.0)]  # state unknown: the one safe word
        else:
            assert frames[-1] == (CW_DISABLE_VOLTAGE, 0.0)


# ---- the CiA 402 master against the emulated drive ----------------------------------------------

PERIOD = 0.001


@pytest.mark.parametrize("state", list(DriveState), ids=lambda s: s.name)
@pytest.mark.parametrize("limit_active", [False, True])
def test_master_decodes_every_emulated_statusword(state: DriveState, limit_active: bool) -> None:
    word = statusword(state, limit_active)
    assert drive_status(word) is DriveStatus[state.name]
    # Bits outside the state pattern (voltage enabled, warning, remote, target reached,
    # internal limit, mode and manufacturer bits) never change the decoded state.
    for bit in (4, 7, 8, 9, 10, 11, 12, 13, 14, 15):
        assert drive_status(word ^ (1 << bit)) is DriveStatus[state.name], (state, bit)


def test_master_tells_quick_stop_from_operation_enabled_by_bit_5() -> None:
    enabled = statusword(DriveState.OPERATION_ENABLED, False)
    assert drive_status(enabled & ~(1 << 5)) is DriveStatus.QUICK_STOP_ACTIVE
    assert drive_status(statusword(DriveState.QUICK_STOP_ACTIVE, False) | (1 << 5)) is DriveStatus.OPERATION_ENABLED


@pytest.mark.parametrize("word", [0x0001, 0x0003, 0x0009, 0x0041, 0x0048, 0x0061])
def test_master_reports_patterns_outside_the_table_as_unknown(word: int) -> None:
    assert drive_status(word) is DriveStatus.UNKNOWN


def _walk(drive: Drive, choose: Callable[[DriveStatus, int], int], done: Callable[[DriveStatus], bool],
          last: int = 0) -> list[int]:
    """Master and drive cycle by cycle: status -> controlword -> command -> update."""
    words = []
    t = 0.0
    for _ in range(10):
        status = drive_status(drive.statusword())
        if done(status):
            return words
        last = choose(status, last)
        words.append(last)
        t += PERIOD
        drive.on_command(t, last, 0.0)
        drive.update(t)
    raise AssertionError(f"no progress: {words}, drive in {drive.state}")


ENABLE_WALKS = {
    DriveState.NOT_READY_TO_SWITCH_ON: [0x06, 0x06, 0x07, 0x0F],  # the first 0x06 waits for the self-test
    DriveState.SWITCH_ON_DISABLED: [0x06, 0x07, 0x0F],
    DriveState.READY_TO_SWITCH_ON: [0x07, 0x0F],
    DriveState.SWITCHED_ON: [0x0F],
    DriveState.OPERATION_ENABLED: [],
    DriveState.QUICK_STOP_ACTIVE: [0x06, 0x06, 0x07, 0x0F],  # quick stop ends in SWITCH_ON_DISABLED
    DriveState.FAULT_REACTION_ACTIVE: [0x06, 0x80, 0x06, 0x07, 0x0F],
    DriveState.FAULT: [0x80, 0x06, 0x07, 0x0F],
}


@pytest.mark.parametrize("state", list(DriveState), ids=lambda s: s.name)
def test_controlword_towards_enabled_walks_the_drive_to_operation_enabled(state: DriveState) -> None:
    drive = drive_in(state)
    words = _walk(drive, controlword_towards_enabled, lambda s: s is DriveStatus.OPERATION_ENABLED)
    assert words == ENABLE_WALKS[state]
    assert drive.state is DriveState.OPERATION_ENABLED


def test_fault_reset_needs_a_rising_edge_of_bit_7() -> None:
    assert controlword_towards_enabled(DriveStatus.FAULT, 0x0F) == CW_FAULT_RESET
    assert controlword_towards_enabled(DriveStatus.FAULT, CW_FAULT_RESET) == CW_DISABLE_VOLTAGE
    # A master that last sent 0x80 (a reset that did not take) drops bit 7 first.
    drive = drive_in(DriveState.FAULT)
    drive.on_command(0.0, CW_FAULT_RESET, 0.0)  # consumed: FAULT -> SWITCH_ON_DISABLED
    drive.fault(Emergency(0x5000, 0x01))
    drive.update(0.0)
    assert drive.state is DriveState.FAULT
    words = _walk(drive, controlword_towards_enabled, lambda s: s is DriveStatus.OPERATION_ENABLED, last=CW_FAULT_RESET)
    assert words == [0x00, 0x80, 0x06, 0x07, 0x0F]


@pytest.mark.parametrize(
    "status, expected",
    [
        (DriveStatus.NOT_READY_TO_SWITCH_ON, CW_SHUTDOWN),
        (DriveStatus.SWITCH_ON_DISABLED, CW_SHUTDOWN),
        (DriveStatus.READY_TO_SWITCH_ON, CW_SWITCH_ON),
        (DriveStatus.SWITCHED_ON, CW_ENABLE_OPERATION),
        (DriveStatus.OPERATION_ENABLED, CW_ENABLE_OPERATION),
        (DriveStatus.QUICK_STOP_ACTIVE, CW_SHUTDOWN),
        (DriveStatus.FAULT_REACTION_ACTIVE, CW_SHUTDOWN),
        (DriveStatus.FAULT, CW_FAULT_RESET),
        (DriveStatus.UNKNOWN, CW_SHUTDOWN),
    ],
)
def test_controlword_towards_enabled_table(status: DriveStatus, expected: int) -> None:
    assert controlword_towards_enabled(status, 0) == expected


DISABLE_WALKS = {
    DriveState.NOT_READY_TO_SWITCH_ON: [0x00],
    DriveState.SWITCH_ON_DISABLED: [],
    DriveState.READY_TO_SWITCH_ON: [0x00],
    DriveState.SWITCHED_ON: [0x00],
    DriveState.OPERATION_ENABLED: [0x07, 0x00],  # disable operation first, then voltage
    DriveState.QUICK_STOP_ACTIVE: [0x00],
    DriveState.FAULT_REACTION_ACTIVE: [0x00],
    DriveState.FAULT: [],
}


@pytest.mark.parametrize("state", list(DriveState), ids=lambda s: s.name)
def test_controlword_towards_disabled_walks_the_drive_to_disabled(state: DriveState) -> None:
    drive = drive_in(state)
    words = _walk(drive, lambda status, _last: controlword_towards_disabled(status), is_disabled)
    assert words == DISABLE_WALKS[state]
    assert drive.state in (DriveState.SWITCH_ON_DISABLED, DriveState.FAULT)
    assert drive.output() == 0.0


def test_first_disabling_word_turns_the_output_off() -> None:
    drive = drive_in(DriveState.OPERATION_ENABLED)
    assert drive.output() == 1.0
    drive.on_command(0.0, controlword_towards_disabled(DriveStatus.OPERATION_ENABLED), 1.0)
    assert drive.state is DriveState.SWITCHED_ON
    assert drive.output() == 0.0


def test_a_heartbeat_under_way_when_the_controller_resets_costs_the_boot_up_no_reject(controller_config) -> None:
    """The controller resets every node (NMT); a drive's heartbeat of its last life, sent just
    before the reset reached it, arrives after: the boot-up that follows (its counter from 0)
    is the first of a new life, not a stale counter."""
    channel = f"test-boot-{uuid.uuid4().hex}"
    controller_side, node_side = can.Bus(interface="virtual", channel=channel), can.Bus(interface="virtual", channel=channel)
    try:
        bus = ControllerBus(controller_config, controller_side)
        drive = controller_config.drives["f_x1"]
        node = BusCodec(controller_config.db, [], [drive.heartbeat_message], controller_config.counter_signal,
                        controller_config.crc_signal)

        def heartbeat(state: int) -> None:
            bus.receive(node.encode(drive.heartbeat_message, {controller_config.nmt_state_signal: state}), CycleFeedback())

        for _ in range(5):
            heartbeat(5)
        bus.send_nmt(NmtCommand.RESET_NODE, 0)
        heartbeat(5)  # under way from before the reset
        node.restart(tx=[drive.heartbeat_message])
        heartbeat(0)  # the boot-up
        heartbeat(5)
        assert not bus.codec.stats.errors and "f_x1" in bus.boot_ups
    finally:
        controller_side.shutdown()
        node_side.shutdown()
