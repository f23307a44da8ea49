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
