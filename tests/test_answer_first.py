"""The emulator answers SYNC first and integrates in its idle time (issue 11): exactly the same
plant, only computed earlier. In lockstep, with the fine stage's one-period command delay, a
SYNC finds the whole period already integrated, and a closed-loop run's trace is bit for bit
the one without integrating ahead."""

from __future__ import annotations

import functools
import threading
import uuid
from pathlib import Path

import can
import pytest

from controller.bus_io import ControllerBus
from controller.loop import ControlLoop, Pacing
from controller.rigs.fine_stage.config import load_controller_config
from controller.rigs.fine_stage.law import build_fine_stage_law, step_reference
from emulator.config import load_emulator_config
from emulator.service import EmulatorService
from emulator.service import Pacing as EmulatorPacing

RIG = Path(__file__).resolve().parent.parent / "rigs" / "fine_stage"
DURATION_S = 0.2


@functools.lru_cache(maxsize=None)  # each run is deterministic: run it once for every test that reads it
def closed_loop_run(integrate_ahead: bool, command_delay_s: float | None = None) -> tuple[list, dict]:
    """A short lockstep step on a virtual bus: the controller's trace and the emulator's links."""
    emulator_config = load_emulator_config(RIG / "emulator.toml")
    config = load_controller_config(RIG / "controller.toml", duration_s=DURATION_S, L_fx=0.051)
    channel = f"answer-first-{uuid.uuid4().hex}"
    emulator_bus, controller_bus = (can.Bus(interface="virtual", channel=channel) for _ in range(2))
    service = EmulatorService(emulator_config, emulator_bus, EmulatorPacing.LOCKSTEP,
                              command_delay_s=command_delay_s, integrate_ahead=integrate_ahead)
    stop = threading.Event()
    thread = threading.Thread(target=service.run, args=(stop.is_set,), daemon=True)
    thread.start()
    try:
        law, _ = build_fine_stage_law(config)
        run = ControlLoop(config, ControllerBus(config, controller_bus), law, step_reference(config.scenario),
                          Pacing.LOCKSTEP).run()
    finally:
        stop.set()
        thread.join(timeout=10)
        emulator_bus.shutdown()
        controller_bus.shutdown()
    assert run.outcome.value == "completed", run.reason
    rows = list(zip(run.trace.t, *run.trace.measured.values(), *run.trace.true.values(), *run.trace.commands.values()))
    return rows, service.report()


@pytest.mark.parametrize("delay_periods", [1.0, 0.3])
def test_integrating_ahead_changes_nothing_in_the_trace(delay_periods):
    period = load_emulator_config(RIG / "emulator.toml").period_s
    ahead, ahead_report = closed_loop_run(True, delay_periods * period)
    at_sync, at_sync_report = closed_loop_run(False, delay_periods * period)
    assert ahead == at_sync  # bit for bit: the same ticks with the same inputs
    assert ahead_report["sync_count"] == at_sync_report["sync_count"]


def test_with_a_one_period_delay_a_sync_finds_its_period_integrated():
    period = load_emulator_config(RIG / "emulator.toml").period_s
    _, report = closed_loop_run(True, 1.0 * period)
    substeps = load_emulator_config(RIG / "emulator.toml").substeps
    # Only the very first SYNC (nothing before it to integrate ahead from) pays for its period.
    assert report["links"]["ticks_integrated_at_sync"] == substeps
    _, at_sync = closed_loop_run(False, 1.0 * period)
    assert at_sync["links"]["ticks_integrated_at_sync"] == substeps * at_sync["sync_count"]


def test_with_a_shorter_delay_the_commands_arrival_releases_the_rest_of_the_period():
    """Delay 0.3 periods: ahead to the commands' instant at once, the rest once they all arrived;
    only the connect phase's SYNCs (no commands) leave 0.7 of a period for the SYNC."""
    period = load_emulator_config(RIG / "emulator.toml").period_s
    substeps = load_emulator_config(RIG / "emulator.toml").substeps
    _, report = closed_loop_run(True, 0.3 * period)
    _, at_sync = closed_loop_run(False, 0.3 * period)
    assert report["links"]["ticks_integrated_at_sync"] < 0.1 * at_sync["links"]["ticks_integrated_at_sync"]
    assert report["links"]["ticks_integrated_at_sync"] >= substeps  # the first SYNC's period, at least


def test_realtime_synchronous_commands_wait_for_the_next_sync():
    """`realtime_commands = "at_next_sync"`: a command that arrives between two SYNCs takes
    effect at the second one, not on arrival (with "on_arrival", on arrival)."""
    import dataclasses

    from emulator.drives.cia402 import DriveState

    for mode, state_before_second_sync in (("at_next_sync", DriveState.SWITCH_ON_DISABLED),
                                           ("on_arrival", DriveState.READY_TO_SWITCH_ON)):
        config = dataclasses.replace(load_emulator_config(RIG / "emulator.toml"), realtime_commands=mode)
        now = [0.0]
        bus = can.Bus(interface="virtual", channel=f"sync-commands-{uuid.uuid4().hex}")
        try:
            service = EmulatorService(config, bus, EmulatorPacing.REALTIME, clock=lambda: now[0])
            drive = config.drives[0]
            host = type(service.codec)(config.db, [], [config.sync_message, drive.command_message],
                                       config.counter_signal, config.crc_signal)
            shutdown = {drive.controlword_signal: 0x06, drive.setpoint_signal: 0.0}  # CiA 402 "shutdown"
            service.handle(host.encode(config.sync_message, {}))
            now[0] = 0.0004
            service.handle(host.encode(drive.command_message, shutdown))
            service._advance(0.0009)
            assert service.rig.drives[drive.name].state is state_before_second_sync, mode
            now[0] = 0.001
            service.handle(host.encode(config.sync_message, {}))
            assert service.rig.drives[drive.name].state is DriveState.READY_TO_SWITCH_ON, mode
            assert service.command_delays_s == [0.0004]
        finally:
            bus.shutdown()
