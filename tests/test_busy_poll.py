"""Busy-polling (`--busy-poll-us`, issue 11): where each daemon spins instead of blocking.

A blocked process's vCPU halts, and waking it costs tens of microseconds on the critical path;
polling costs that CPU instead. These tests fix *where* each side polls, on fake clocks: no
assertion is on a wall-clock duration.
"""

from __future__ import annotations

import uuid
from pathlib import Path
from types import SimpleNamespace

import can
import pytest

from canwire.codec import BusCodec
from controller.loop import ControlLoop, Pacing
from controller.rigs.fine_stage.config import load_controller_config
from emulator.config import load_emulator_config
from emulator.service import EmulatorService
from emulator.service import Pacing as EmulatorPacing

RIG = Path(__file__).resolve().parent.parent / "rigs" / "fine_stage"
POLL_S = 300e-6


class FakeClock:
    """Advances by `step_s` at every reading, and by the whole amount of a sleep."""

    def __init__(self, step_s: float = 1e-6):
        self.t, self.step_s, self.sleeps = 100.0, step_s, []

    def __call__(self) -> float:
        self.t += self.step_s
        return self.t

    def sleep(self, seconds: float) -> None:
        self.sleeps.append(seconds)
        self.t += seconds


@pytest.mark.parametrize("poll_s", [0.0, POLL_S])
def test_the_controller_sleeps_to_the_polling_window_then_spins_to_the_deadline(poll_s):
    config = load_controller_config(RIG / "controller.toml", duration_s=0.01)
    clock = FakeClock()
    loop = ControlLoop(config, SimpleNamespace(busy_poll_s=poll_s), law=None, reference=None,
                       pacing=Pacing.REALTIME, clock=clock, sleep=clock.sleep)
    deadline = clock.t + 800e-6
    loop._sleep_until(deadline)
    assert len(clock.sleeps) == 1
    assert clock.sleeps[0] == pytest.approx(800e-6 - poll_s, abs=5e-6)  # one sleep, short by the window
    assert deadline <= clock.t < deadline + 5e-6  # and no later than a clock reading after the deadline


class RealtimeNode:
    """A realtime EmulatorService on a virtual bus, on a fake clock, fed by the controller's codec."""

    def __init__(self, poll_s: float):
        self.config = load_emulator_config(RIG / "emulator.toml")
        self.clock = FakeClock(step_s=0.0)
        self.bus = can.Bus(interface="virtual", channel=f"busy-poll-{uuid.uuid4().hex}")
        self.service = EmulatorService(self.config, self.bus, EmulatorPacing.REALTIME, clock=self.clock,
                                       busy_poll_s=poll_s)
        self.codec = BusCodec(self.config.db, self.config.tx_messages(), self.config.rx_messages(),
                              self.config.counter_signal, self.config.crc_signal)

    def sync_at(self, t: float) -> None:
        self.clock.t = self.service._t0 + t
        self.service.handle(self.codec.encode(self.config.sync_message, {}))

    def command(self, drive) -> None:
        self.service.handle(self.codec.encode(drive.command_message, {drive.controlword_signal: 0,
                                                                       drive.setpoint_signal: 0.0}))

    def timeout_at(self, t: float) -> float:
        self.clock.t = self.service._t0 + t
        return self.service._recv_timeout()


@pytest.fixture
def node():
    node = RealtimeNode(POLL_S)
    yield node
    node.bus.shutdown()


def test_the_realtime_emulator_polls_after_a_sync_until_every_command_is_in(node):
    period = node.config.period_s
    node.sync_at(0.010)
    node.sync_at(0.010 + period)
    t_sync = 0.010 + period
    assert node.timeout_at(t_sync + 50e-6) == 0.0  # the commands are due: poll
    for drive in node.config.drives[:-1]:
        node.command(drive)
    assert node.timeout_at(t_sync + 100e-6) == 0.0  # one is still missing
    node.command(node.config.drives[-1])
    # All in: block until the polling window before the next SYNC.
    assert node.timeout_at(t_sync + 150e-6) == pytest.approx(period - POLL_S - 150e-6)
    assert node.timeout_at(t_sync + period - 100e-6) == 0.0  # inside the window before the SYNC


def test_the_realtime_emulator_stops_polling_for_commands_after_the_window(node):
    period = node.config.period_s
    node.sync_at(0.010)
    assert node.timeout_at(0.010 + POLL_S + 50e-6) == pytest.approx(period - 2 * POLL_S - 50e-6)


def test_without_busy_polling_the_realtime_emulator_always_blocks():
    node = RealtimeNode(0.0)
    try:
        node.sync_at(0.010)
        assert node.timeout_at(0.010 + 50e-6) == node.config.period_s
    finally:
        node.bus.shutdown()
