"""EmulatorService through its node I/O: frames in by handle(), frames out on a virtual bus.

Every test drives the service in LOCKSTEP by handing it frames encoded with a codec of its
own (the controller's side of the bus), and reads the answers the service sent from a
second virtual bus object on the same channel. No thread, no clock: each SYNC advances the
rig by exactly one period, so every assertion is on exact cycle numbers and exact bytes.
"""

from __future__ import annotations

import dataclasses
import math
import random
import uuid
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import can
import numpy as np
import pytest

from canwire.busfault import FaultLimits
from canwire.codec import BusCodec, RxError
from canwire.crc8 import crc8_sae_j1850
from emulator.config import EmulatorConfig, load_emulator_config
from emulator.drives.cia402 import DriveState, statusword
from emulator.service import EmulatorService, Pacing
from canwire.nmt import NmtCommand

ROOT = Path(__file__).resolve().parent.parent
EMULATOR_TOML = ROOT / "rigs" / "fine_stage" / "emulator.toml"

EMCY_RPDO_TIMEOUT = (0x8250, 0x11)
EMCY_ERROR_RESET = (0x0000, 0x00)

SW_FAULT_BIT = 1 << 3
SW_OPERATION_ENABLED = statusword(DriveState.OPERATION_ENABLED, False)
SW_FAULT_REACTION = statusword(DriveState.FAULT_REACTION_ACTIVE, False)
SW_FAULT = statusword(DriveState.FAULT, False)
SW_DISABLED = statusword(DriveState.SWITCH_ON_DISABLED, False)


@pytest.fixture(scope="module")
def config() -> EmulatorConfig:
    return load_emulator_config(EMULATOR_TOML)


# ---- the harness: a service, a listener, and the controller's codec ------------------------


@dataclass
class Answer:
    """Everything the service sent in answer to one SYNC."""

    frames: list[can.Message]
    signals: dict[str, dict] = field(default_factory=dict)  # message name -> decoded signals
    raw: dict[str, bytes] = field(default_factory=dict)  # message name -> frame data
    emcy: list[tuple[str, int, int]] = field(default_factory=list)  # (drive, code, register)

    def statusword(self, drive) -> int:
        return int(self.signals[drive.feedback_message][drive.statusword_signal])

    def actual(self, drive) -> float:
        return self.signals[drive.feedback_message][drive.actual_signal]


class Node:
    """One EmulatorService on its own virtual channel, driven frame by frame in lockstep."""

    def __init__(self, config: EmulatorConfig, command_delay_s: float | None = None, faults: list | None = None):
        self.config = config
        self.channel = f"test-emulator-{uuid.uuid4().hex}"
        self.bus = can.Bus(interface="virtual", channel=self.channel)
        self.listener = can.Bus(interface="virtual", channel=self.channel)
        self.service = EmulatorService(config, self.bus, Pacing.LOCKSTEP, command_delay_s=command_delay_s, faults=faults)
        # The controller's side: sends SYNC and commands, receives everything the nodes send.
        self.codec = BusCodec(
            config.db, config.tx_messages(), config.rx_messages(), config.counter_signal, config.crc_signal
        )
        self._drive_of_emcy = {d.emcy_message: d.name for d in config.drives}
        self.answers: list[Answer] = []
        self.sent: list[can.Message] = []  # every frame handed to the service, in order

    def drive(self, name: str):
        return next(d for d in self.config.drives if d.name == name)

    # -- frames in --

    def hand(self, frame: can.Message) -> None:
        self.sent.append(frame)
        self.service.handle(frame)

    def sync_frame(self) -> can.Message:
        return self.codec.encode(self.config.sync_message, {})

    def command_frame(self, drive_name: str, controlword: int, setpoint: float) -> can.Message:
        d = self.drive(drive_name)
        return self.codec.encode(d.command_message, {d.controlword_signal: controlword, d.setpoint_signal: setpoint})

    def sync(self, frame: can.Message | None = None) -> Answer:
        self.hand(frame or self.sync_frame())
        answer = self.drain()
        self.answers.append(answer)
        return answer

    def command_all(self, controlword: int, setpoints: dict[str, float] | None = None) -> None:
        for d in self.config.drives:
            self.hand(self.command_frame(d.name, controlword, (setpoints or {}).get(d.name, 0.0)))

    # -- frames out --

    def drain(self) -> Answer:
        """The frames the service has sent since the last drain (virtual sends are synchronous)."""
        answer = Answer(frames=[])
        while (frame := self.listener.recv(timeout=0)) is not None:
            answer.frames.append(frame)
            decoded = self.codec.decode(frame)
            assert not isinstance(decoded, RxError), f"service sent a bad frame 0x{frame.arbitration_id:x}: {decoded}"
            assert decoded is not None
            answer.signals[decoded.name] = dict(decoded.signals)
            answer.raw[decoded.name] = bytes(frame.data)
            if decoded.name in self._drive_of_emcy:
                answer.emcy.append(
                    (
                        self._drive_of_emcy[decoded.name],
                        int(decoded.signals[self.config.emcy_code_signal]),
                        int(decoded.signals[self.config.emcy_register_signal]),
                    )
                )
        return answer

    def output_frames(self) -> list[tuple[int, bytes]]:
        return [(f.arbitration_id, bytes(f.data)) for a in self.answers for f in a.frames]

    def close(self) -> None:
        self.listener.shutdown()
        self.bus.shutdown()


@pytest.fixture
def make_node(config):
    nodes: list[Node] = []

    def make(command_delay_s: float | None = None, node_config: EmulatorConfig | None = None) -> Node:
        node = Node(node_config or config, command_delay_s)
        nodes.append(node)
        return node

    yield make
    for node in nodes:
        node.close()


def enable_all(node: Node) -> Answer:
    """Controlwords 0x06, 0x07, 0x0F, one SYNC and one command per drive per cycle."""
    for controlword, state in ((0x06, DriveState.SWITCH_ON_DISABLED), (0x07, DriveState.READY_TO_SWITCH_ON),
                               (0x0F, DriveState.SWITCHED_ON)):
        answer = node.sync()
        for d in node.config.drives:
            assert answer.statusword(d) == statusword(state, False), (d.name, hex(answer.statusword(d)))
        node.command_all(controlword)
    answer = node.sync()
    for d in node.config.drives:
        assert answer.statusword(d) == SW_OPERATION_ENABLED, (d.name, hex(answer.statusword(d)))
    return answer


# ---- the command watchdog, through the bus -------------------------------------------------


@pytest.mark.parametrize("delay_periods", [None, 0.0, 1.0], ids=["modelled-bus", "delay-0", "delay-1-period"])
def test_command_watchdog_faults_each_drive_once_and_fault_reset_recovers(config, make_node, delay_periods) -> None:
    period = config.period_s
    # On the rig's modelled bus a command takes effect at the next SYNC: one period.
    delay = period if delay_periods is None else delay_periods * period
    node = make_node(command_delay_s=None if delay_periods is None else delay)
    enable_all(node)
    setpoints = {"vcm_x1": 3.0, "vcm_x2": -2.5, "theta_y": 0.2}
    node.command_all(0x0F, setpoints)  # the last command: after SYNC k_cmd
    k_cmd = node.service.sync_count
    assert k_cmd == 4

    # The watchdog boundary (emulator/drives/cia402.py): update(t) faults when
    # t - t_last > watchdog_cycles * period, so a command exactly watchdog_cycles periods old is
    # still on time. The last command applies at k_cmd * P + delay; drives update at each SYNC,
    # so the first SYNC k with k * P - (k_cmd * P + delay) > W * P is k_cmd + W + 1 + floor(delay/P).
    watchdog = {d.name: d.watchdog_cycles for d in config.drives}
    assert len(set(watchdog.values())) == 1
    w = watchdog["vcm_x1"]
    tolerated = w + math.floor(delay / period + 1e-9)  # silent SYNCs still OPERATION_ENABLED
    emcy: list[tuple[str, int, int]] = []

    for silent in range(1, tolerated + 1):
        answer = node.sync()
        emcy += answer.emcy
        for d in config.drives:
            assert answer.statusword(d) == SW_OPERATION_ENABLED, (silent, d.name, hex(answer.statusword(d)))
            assert answer.actual(d) == pytest.approx(setpoints[d.name], abs=1e-9)
    assert emcy == []

    # The next silent SYNC: every drive has faulted (transition 13), output off, EMCY sent.
    fault_answer = node.sync()
    assert node.service.sync_count == k_cmd + tolerated + 1
    for d in config.drives:
        word = fault_answer.statusword(d)
        assert word & SW_FAULT_BIT, (d.name, hex(word))
        assert word == SW_FAULT_REACTION, (d.name, hex(word))  # FAULT_REACTION_ACTIVE for one update
        assert fault_answer.actual(d) == 0.0
    emcy += fault_answer.emcy
    # Each EMCY goes out with its drive's event-driven status frame, before the cyclic frames of
    # the same SYNC: the fault is on the bus even if this SYNC were the last.
    event_ids = [(node.codec.message(d.emcy_message).frame_id, node.codec.message(d.feedback_message).frame_id)
                 for d in config.drives]
    events = fault_answer.frames[:2 * len(config.drives)]
    assert sorted((e.arbitration_id, f.arbitration_id) for e, f in zip(events[::2], events[1::2])) == sorted(event_ids)
    for d, status_frame in zip(config.drives, events[1::2]):
        status = config.db.decode_message(status_frame.arbitration_id, status_frame.data)
        assert int(status[d.statusword_signal]) & SW_FAULT_BIT, (d.name, status)

    # Then FAULT, and no further EMCY however long the silence lasts.
    for _ in range(2 * w):
        answer = node.sync()
        emcy += answer.emcy
        for d in config.drives:
            assert answer.statusword(d) == SW_FAULT, (d.name, hex(answer.statusword(d)))
            assert answer.actual(d) == 0.0
    assert sorted(emcy) == sorted((d.name, *EMCY_RPDO_TIMEOUT) for d in config.drives)
    assert node.service.report()["drive_states"] == {d.name: "FAULT" for d in config.drives}

    # Fault reset: the 0x80 rising edge (the last controlword was 0x0F) -> SWITCH_ON_DISABLED, EMCY 0x0000.
    # The EMCY comes out of the drive's next update: at the same SYNC when the command applies
    # within the period, one SYNC after the statusword when it applies exactly at the SYNC
    # (delay = one period: the rig applies it after that tick's update).
    node.command_all(0x80)
    answer = node.sync()
    for d in config.drives:
        assert answer.statusword(d) == SW_DISABLED, (d.name, hex(answer.statusword(d)))
        assert answer.actual(d) == 0.0
    emcy_lag = math.floor(delay / period + 1e-9)
    reset_emcy = answer.emcy
    if emcy_lag:
        assert reset_emcy == []
        reset_emcy = node.sync().emcy
    assert sorted(reset_emcy) == sorted((d.name, *EMCY_ERROR_RESET) for d in config.drives)
    # Disabled, the watchdog is not armed: silence costs nothing now.
    for _ in range(2 * w):
        answer = node.sync()
        assert answer.emcy == []
        assert all(answer.statusword(d) == SW_DISABLED for d in config.drives)
    # And the drives can be enabled again, and drive again.
    node.command_all(0x06)
    node.sync()
    node.command_all(0x07)
    node.sync()
    node.command_all(0x0F)
    answer = node.sync()
    assert all(answer.statusword(d) == SW_OPERATION_ENABLED for d in config.drives)
    node.command_all(0x0F, setpoints)
    answer = node.sync()
    assert answer.emcy == []
    for d in config.drives:
        assert answer.actual(d) == pytest.approx(setpoints[d.name], abs=1e-9)
    assert node.service.report()["frames"]["errors"] == {}


# ---- the lockstep command delay --------------------------------------------------------------


def _force_step_run(config: EmulatorConfig, make_node, delay: float, step: bool) -> list[Answer]:
    """Enable, hold F_old for 6 cycles, then (if `step`) command F_new after SYNC 10."""
    node = make_node(command_delay_s=delay)
    enable_all(node)  # SYNC 1..4
    for _ in range(6):  # commands after SYNC 4..9
        node.command_all(0x0F, {"vcm_x1": 2.0, "vcm_x2": 2.0})
        node.sync()
    assert node.service.sync_count == 10
    new = {"vcm_x1": 8.0, "vcm_x2": 8.0} if step else {"vcm_x1": 2.0, "vcm_x2": 2.0}
    for _ in range(4):  # commands after SYNC 10..13
        node.command_all(0x0F, new)
        node.sync()
    return node.answers  # answers[k - 1] is SYNC k


def test_commands_take_effect_at_the_lockstep_delay_or_at_the_modelled_bus_s_sync(config, make_node) -> None:
    period = config.period_s
    truth = next(t for t in config.truth if t.quantity == "x_m")

    def x(answers: list[Answer], k: int) -> float:
        return answers[k - 1].signals[truth.message][truth.signal]

    def raw(answers: list[Answer], k: int) -> bytes:
        return answers[k - 1].raw[truth.message]

    runs = {
        (name, step): _force_step_run(config, make_node, delay, step)
        for name, delay in (("0", 0.0), ("mid", 0.3 * period), ("P", period), ("bus", None))
        for step in (False, True)
    }
    k = 11  # the first SYNC after the step command (sent after SYNC 10)

    # Up to SYNC 10 the step is not sent yet: the same bytes with and without it, for any delay.
    for name in ("0", "mid", "P"):
        for j in range(1, k):
            assert raw(runs[name, True], j) == raw(runs[name, False], j)
        assert x(runs[name, False], 10) > 0  # F_old does move the stage

    # Delay 0: the new force acts over the whole period before SYNC 11.
    assert x(runs["0", True], k) != x(runs["0", False], k)
    # Delay = one period (CANopen synchronous PDOs): SYNC 11 still shows F_old's trajectory,
    # bit for bit; the step shows from SYNC 12.
    assert raw(runs["P", True], k) == raw(runs["P", False], k)
    assert x(runs["P", True], k + 1) != x(runs["P", False], k + 1)
    # A delay of a fraction of a period lies in between.
    effect = {n: x(runs[n, True], k) - x(runs[n, False], k) for n in ("0", "mid", "P")}
    assert effect["P"] == 0.0
    assert 0.0 < effect["mid"] < effect["0"]
    # Without a fixed delay the rig's modelled bus decides: its frames fit the period, so every
    # command takes effect at the next SYNC, the synchronous-PDO case, byte for byte.
    assert [a.raw for a in runs["bus", True]] == [a.raw for a in runs["P", True]]
    # The same step, so the sample after it differs between delay 0 and one period.
    assert x(runs["0", True], k) != x(runs["P", True], k)
    # A delay of exactly one period shifts every command by one SYNC: the trajectory is the
    # delay-0 trajectory one SYNC later.
    for j in range(2, 15):
        assert x(runs["P", True], j) == pytest.approx(x(runs["0", True], j - 1), abs=1e-12)


# ---- bad command frames change nothing -----------------------------------------------------

N_CYCLES = 200
STEP_CYCLE = 40
STEP = {"vcm_x1": 2.0, "vcm_x2": 1.0, "theta_y": 0.05}


def _controlword(cycle: int) -> int:
    return {1: 0x06, 2: 0x07}.get(cycle, 0x0F)


def _setpoints(cycle: int) -> dict[str, float]:
    return STEP if cycle >= STEP_CYCLE else {}


def _with_crc(node: Node, name: str, values: dict) -> can.Message:
    """A frame of `name` with these raw values (no range check) and a correct CRC."""
    message = node.codec.message(name)
    data = bytearray(message.encode({**values, node.config.crc_signal: 0}, scaling=False, strict=False))
    crc = crc8_sae_j1850(bytes(data))
    data = message.encode({**values, node.config.crc_signal: crc}, scaling=False, strict=False)
    return can.Message(arbitration_id=message.frame_id, is_extended_id=False, data=data, is_fd=message.is_fd)


def _copy(frame: can.Message, **changes) -> can.Message:
    fields = dict(
        arbitration_id=frame.arbitration_id,
        is_extended_id=frame.is_extended_id,
        data=bytes(frame.data),
        is_remote_frame=False,
        is_error_frame=False,
        is_fd=frame.is_fd,
    )
    fields.update(changes)
    return can.Message(**fields)


def _flip_bit(frame: can.Message, byte: int, bit: int = 0) -> can.Message:
    data = bytearray(frame.data)
    data[byte] ^= 1 << bit
    return _copy(frame, data=bytes(data))


# Each injection: (what, target message, expected error kind or "ignored").
# "before" frames go in ahead of the genuine frame of the target, "after" ones right after it.
INJECTIONS = [
    ("unknown_id", "SYNC", "unknown_id"),
    ("stale", "VCM1_Command", "stale_counter"),
    ("wrong_length_short", "VCM2_Command", "wrong_length"),
    ("bad_crc_data", "THY_Command", "bad_crc"),
    ("repeated", "VCM1_Command", "repeated_counter"),
    ("remote", "VCM2_Command", "wrong_frame_type"),
    ("out_of_range", "THY_Command", "out_of_range"),
    ("repeated", "SYNC", "repeated_counter"),
    ("bad_crc_field", "VCM1_Command", "bad_crc"),
    ("stale", "THY_Command", "stale_counter"),
    ("wrong_length_long", "VCM1_Command", "wrong_length"),
    ("out_of_range", "VCM2_Command", "out_of_range"),
    ("unknown_id_extended", "SYNC", "unknown_id"),
    ("stale", "SYNC", "stale_counter"),
    ("remote", "SYNC", "wrong_frame_type"),
    ("extended_id", "THY_Command", "wrong_frame_type"),
    ("repeated", "VCM2_Command", "repeated_counter"),
    ("bad_crc_data", "SYNC", "bad_crc"),
    ("out_of_range", "VCM1_Command", "out_of_range"),
    ("wrong_length_empty", "SYNC", "wrong_length"),  # a CiA 301 SYNC without the E2E bytes
    ("other_frame_kind", "VCM2_Command", "wrong_frame_type"),
    ("other_frame_kind", "SYNC", "wrong_frame_type"),
    ("remote", "THY_Command", "wrong_frame_type"),
    ("not_ours", "VCM1_Command", "ignored"),  # a known frame the emulator does not listen to
    ("foreign", "VCM2_Command", "foreign_on_own_id"),  # another node on one of its own IDs
    ("bad_crc_data", "VCM2_Command", "bad_crc"),
    ("error_frame", "VCM1_Command", "wrong_frame_type"),
    ("repeated", "THY_Command", "repeated_counter"),
]
INJECTION_CYCLES = {5 + 7 * i: spec for i, spec in enumerate(INJECTIONS)}
assert max(INJECTION_CYCLES) < N_CYCLES - 5


# A third node's bad frames on the emulator's IDs, the emulator told to tolerate them (by
# default they are a second producer, a bus fault: tests/test_bus_fault.py).
TOLERANT = FaultLimits(foreign_frames=1000, counter_rejects_per_s=1000)


def _run_sequence(config: EmulatorConfig, make_node, inject: bool) -> Node:
    node = make_node(node_config=dataclasses.replace(config, fault_limits=TOLERANT))
    history: dict[str, list[can.Message]] = {}  # genuine frames handed, by message name
    drive_of = {d.command_message: d for d in config.drives}

    def genuine(name: str, cycle: int) -> can.Message:
        if name == config.sync_message:
            return node.sync_frame()
        d = drive_of[name]
        return node.command_frame(d.name, _controlword(cycle), _setpoints(cycle).get(d.name, 0.0))

    def bad_frames(what: str, name: str, frame: can.Message, cycle: int) -> tuple[list, list]:
        """(frames to hand before the genuine one, frames to hand after it)."""
        message = node.codec.message(name)
        if what == "unknown_id":
            return [can.Message(arbitration_id=0x123, is_extended_id=False, data=bytes(frame.data))], []
        if what == "unknown_id_extended":
            return [], [can.Message(arbitration_id=0x1ABCDE, is_extended_id=True, data=bytes(6))]
        if what == "stale":  # a genuine frame of 3 cycles ago: its CRC is right, its counter behind
            return [history[name][-3]], []
        if what == "repeated":  # the genuine frame again, just after it
            return [], [_copy(frame)]
        if what == "wrong_length_short":
            return [_copy(frame, data=bytes(frame.data)[:-1])], []
        if what == "wrong_length_long":
            return [_copy(frame, data=bytes(frame.data) + b"\x00\x00")], []
        if what == "wrong_length_empty":
            return [_copy(frame, data=b"")], []
        if what == "bad_crc_data":  # the genuine frame with one payload bit flipped
            return [_flip_bit(frame, 0, 1)], []
        if what == "bad_crc_field":
            return [_flip_bit(frame, message.length - 1, 7)], []
        if what == "remote":
            return [can.Message(arbitration_id=frame.arbitration_id, is_extended_id=False, is_remote_frame=True,
                                dlc=message.length)], []
        if what == "extended_id":
            return [_copy(frame, is_extended_id=True)], []
        if what == "other_frame_kind":  # an FD frame for a classic message, a classic one for an FD message
            return [], [_copy(frame, is_fd=not frame.is_fd)]
        if what == "error_frame":
            return [_copy(frame, is_error_frame=True)], []
        if what == "out_of_range":
            # The genuine frame with its setpoint beyond the DBC range, CRC recomputed: it passes
            # the CRC and carries the counter the receiver expects, and must still go no further.
            d = drive_of[name]
            sig = message.get_signal_by_name(d.setpoint_signal)
            values = message.decode(bytes(frame.data), scaling=False, decode_choices=False)
            top = (1 << (sig.length - 1)) - 1  # the largest raw value: 32.767 N, 3.2767 Nm
            assert top * sig.scale > sig.maximum
            return [_with_crc(node, name, {**values, d.setpoint_signal: top})], []
        if what == "not_ours":
            status = node.codec.db.get_message_by_name("CTRL_JobStatus")  # the controller's, to its host
            return [can.Message(arbitration_id=status.frame_id, is_extended_id=False, data=bytes(status.length))], []
        if what == "foreign":
            fb = node.codec.message(config.drives[0].feedback_message)
            return [can.Message(arbitration_id=fb.frame_id, is_extended_id=False, data=bytes(fb.length), is_fd=fb.is_fd)], []
        raise AssertionError(what)

    for cycle in range(1, N_CYCLES + 1):
        spec = INJECTION_CYCLES.get(cycle) if inject else None
        order = [config.sync_message] + [d.command_message for d in config.drives]
        for name in order:
            before: list[can.Message] = []
            after: list[can.Message] = []
            frame = genuine(name, cycle)
            if spec and spec[1] == name:
                before, after = bad_frames(spec[0], name, frame, cycle)
            for bad in before:
                node.hand(bad)
            if name == config.sync_message:
                node.sync(frame)
            else:
                node.hand(frame)
            history.setdefault(name, []).append(frame)
            for bad in after:
                node.hand(bad)
            if name == config.sync_message and after:
                # Whatever a bad frame after the SYNC made the service send (it must be nothing)
                # counts as part of that SYNC's answer, so the comparison below would see it.
                node.answers[-1].frames += node.drain().frames
    return node


def test_bad_frames_are_counted_by_kind_and_change_nothing(config, make_node) -> None:
    clean = _run_sequence(config, make_node, inject=False)
    dirty = _run_sequence(config, make_node, inject=True)

    # The run did something worth comparing: enabled, stepped, moved.
    truth_x = next(t for t in config.truth if t.quantity == "x_m")
    x_end = clean.answers[-1].signals[truth_x.message][truth_x.signal]
    assert abs(x_end) > 1e-6
    assert clean.service.report()["drive_states"] == {d.name: "OPERATION_ENABLED" for d in config.drives}

    # Counted, by kind.
    expected = Counter(kind for _, _, kind in INJECTIONS if kind != "ignored")
    report = dirty.service.report()["frames"]
    assert report["errors"] == dict(expected)
    assert report["errors_total"] == sum(expected.values())
    assert report["ignored"] == {"CTRL_JobStatus": 1}
    assert clean.service.report()["frames"]["errors"] == {}
    assert set(expected) <= {e.value for e in RxError}
    # Every genuine frame was accepted in both runs.
    assert report["rx"] == clean.service.report()["frames"]["rx"]
    assert report["rx"][config.sync_message] == N_CYCLES

    # And nothing changed: the TRUTH frames byte for byte, every other frame too, the drives, the plant.
    for name in [t.message for t in config.truth]:
        assert [a.raw[name] for a in dirty.answers] == [a.raw[name] for a in clean.answers]
    assert dirty.output_frames() == clean.output_frames()
    assert dirty.service.report()["drive_states"] == clean.service.report()["drive_states"]
    assert dirty.service.sync_count == clean.service.sync_count == N_CYCLES
    assert dirty.service.rig.tick == clean.service.rig.tick
    assert np.array_equal(dirty.service.rig.state, clean.service.rig.state)
    for name, drive in clean.service.rig.drives.items():
        other = dirty.service.rig.drives[name]
        assert (other.state, other.output(), other.statusword()) == (drive.state, drive.output(), drive.statusword())


def test_random_junk_never_raises_and_every_frame_is_accounted_for(config, make_node) -> None:
    """Seeded junk on the service's own IDs and around them: each frame is accepted, rejected or ignored."""
    node = make_node()
    rng = random.Random(402)
    ids = [node.codec.message(n).frame_id for n in config.rx_messages()] + [0x181, 0x7FF, 0x000, 0x3F0]
    handed = 0
    for _ in range(2000):
        length = rng.choice([0, 1, 2, 5, 6, 6, 6, 7, 8])
        frame = can.Message(
            arbitration_id=rng.choice(ids),
            is_extended_id=rng.random() < 0.05,
            is_remote_frame=rng.random() < 0.05,
            data=bytes(rng.randrange(256) for _ in range(length)),
        )
        node.service.handle(frame)
        handed += 1
    stats = node.service.report()["frames"]
    assert stats["rx_total"] + stats["errors_total"] + sum(stats["ignored"].values()) == handed
    assert stats["errors_total"] > handed // 2


# ---- lockstep determinism --------------------------------------------------------------------


def _rich_sequence(node: Node) -> None:
    """Enable, a varying setpoint, a watchdog fault, reset, re-enable, and more driving."""
    enable_all(node)
    for k in range(60):
        node.command_all(0x0F, {"vcm_x1": 3 * math.sin(k / 7), "vcm_x2": -25.0 + 0.8 * k, "theta_y": 0.5 * math.cos(k / 5)})
        node.sync()
    for _ in range(node.config.drives[0].watchdog_cycles + 3):  # silence: the watchdog fires
        node.sync()
    node.command_all(0x80)
    node.sync()
    for controlword in (0x06, 0x07, 0x0F):
        node.command_all(controlword)
        node.sync()
    for k in range(30):
        node.command_all(0x0F, {"vcm_x1": 1.5, "vcm_x2": 1.5 + k / 10, "theta_y": -0.1})
        node.sync()


def test_lockstep_same_frames_give_bit_identical_feedback(config, make_node) -> None:
    first, second = make_node(), make_node()
    _rich_sequence(first)
    _rich_sequence(second)
    assert [(f.arbitration_id, bytes(f.data)) for f in first.sent] == [
        (f.arbitration_id, bytes(f.data)) for f in second.sent
    ]
    out = first.output_frames()
    assert out == second.output_frames()
    assert len(out) > 7 * 100
    emcy = [e for a in first.answers for e in a.emcy]
    assert sorted(emcy) == sorted(
        [(d.name, *EMCY_RPDO_TIMEOUT) for d in config.drives] + [(d.name, *EMCY_ERROR_RESET) for d in config.drives]
    )
    assert np.array_equal(first.service.rig.state, second.service.rig.state)


# ---- CiA 301 NMT -----------------------------------------------------------------------------


def _nmt(node: Node, command: NmtCommand | int, node_id: int) -> list[can.Message]:
    """Hand the service an NMT command; the frames it sent in reply (its boot-ups), undecoded."""
    nmt = node.config.nmt
    node.hand(node.codec.encode(nmt.message, {nmt.command_signal: int(command), nmt.node_signal: node_id}))
    frames = []
    while (frame := node.listener.recv(timeout=0)) is not None:
        frames.append(frame)
    return frames


def _nmt_states(node: Node, frames: list[can.Message]) -> dict[str, int]:
    """The NMT state each heartbeat among `frames` reports, by message."""
    out = {}
    for frame in frames:
        message = node.config.db.get_message_by_frame_id(frame.arbitration_id)
        out[message.name] = int(message.decode(bytes(frame.data), decode_choices=False)[node.config.nmt_state_signal])
    return out


def _push(node: Node, cycles: int) -> None:
    for _ in range(cycles):
        node.command_all(0x0F, {"vcm_x1": 5.0, "vcm_x2": 5.0, "theta_y": 0.1})
        node.sync()


def test_nmt_stop_silences_a_node_and_start_brings_it_back(config, make_node) -> None:
    node = make_node()
    enable_all(node)
    vcm1 = node.drive("vcm_x1")
    _nmt(node, NmtCommand.STOP, config.node_ids[vcm1.heartbeat_message])
    node.command_all(0x0F)
    stopped = node.sync()
    assert vcm1.feedback_message not in stopped.signals  # no PDO from a stopped node
    assert {d.feedback_message for d in config.drives if d is not vcm1} <= set(stopped.signals)
    report = node.service.report()["nmt"]
    assert report["commands_not_operational"] == 1 and report["node_states"][vcm1.heartbeat_message] == "STOPPED"
    _nmt(node, NmtCommand.START, config.node_ids[vcm1.heartbeat_message])
    node.command_all(0x0F)
    assert vcm1.feedback_message in node.sync().signals


def test_nmt_reset_of_one_drive_reboots_it_and_leaves_the_plant_moving(config, make_node) -> None:
    node = make_node()
    enable_all(node)
    _push(node, 20)
    vcm1 = node.drive("vcm_x1")
    x_before, t_before = node.service.rig.sample().values["x_m"], node.service.rig.t
    replies = _nmt(node, NmtCommand.RESET_NODE, config.node_ids[vcm1.heartbeat_message])
    assert _nmt_states(node, replies) == {vcm1.heartbeat_message: 0}  # its boot-up, no other node's
    node.codec.restart(rx=[vcm1.feedback_message, vcm1.emcy_message, vcm1.heartbeat_message])
    assert node.service.rig.drives["vcm_x1"].state is DriveState.SWITCH_ON_DISABLED
    assert node.service.rig.drives["vcm_x2"].state is DriveState.OPERATION_ENABLED
    assert (node.service.rig.sample().values["x_m"], node.service.rig.t) == (x_before, t_before)
    answer = node.sync()  # its counters start again from 0, and the others' go on: no reject here
    assert answer.statusword(vcm1) == SW_DISABLED


def test_nmt_reset_node_to_every_node_powers_the_machine_up_again(config, make_node) -> None:
    """After a reset node to node 0 the same frames give the same answers, byte for byte, as
    after the emulator's start: plant, drives, counters and rig time as at power-on."""
    node = make_node()
    enable_all(node)
    _push(node, 30)
    first = node.output_frames()
    assert node.service.rig.sample().values["x_m"] != node.service.power_ups[0]["plant_state"]["x_m"]
    replies = _nmt(node, NmtCommand.RESET_NODE, 0)
    assert _nmt_states(node, replies) == {name: 0 for name in config.heartbeat_messages()}
    node.codec.restart(rx=config.tx_messages())
    node.answers.clear()
    enable_all(node)
    _push(node, 30)
    assert node.output_frames() == first
    assert [p["cause"] for p in node.service.power_ups] == ["start", "nmt reset_node"]
    assert node.service.power_ups[1]["plant_state"] == node.service.power_ups[0]["plant_state"]


def test_nmt_commands_for_other_nodes_or_unknown_change_nothing(config, make_node) -> None:
    node = make_node()
    enable_all(node)
    for command, node_id in ((NmtCommand.RESET_NODE, 42), (NmtCommand.STOP, 99), (0x55, 0), (0x55, 1)):
        assert _nmt(node, command, node_id) == []
    node.command_all(0x0F)
    answer = node.sync()
    assert all(answer.statusword(d) == SW_OPERATION_ENABLED for d in config.drives)
    assert node.service.report()["nmt"]["commands"] == {"unknown": 2}


def test_a_silent_nmt_master_faults_every_drive_and_one_that_signed_off_does_not(config) -> None:
    """The drives consume the controller's heartbeat (CiA 301): armed by its first, faulted
    (EMCY 0x8130) once it is overdue by the consumer time, on the emulator's clock; a master
    whose last heartbeat said "stopped" has signed off and is not missed."""
    now = [0.0]
    channel = f"test-master-{uuid.uuid4().hex}"
    bus, listener = can.Bus(interface="virtual", channel=channel), can.Bus(interface="virtual", channel=channel)
    try:
        service = EmulatorService(config, bus, Pacing.LOCKSTEP, clock=lambda: now[0])
        master = BusCodec(config.db, [], [config.nmt.master_heartbeat], config.counter_signal, config.crc_signal)

        def heartbeat(state: int) -> None:
            service.handle(master.encode(config.nmt.master_heartbeat, {config.nmt_state_signal: state}))

        def emcy_codes() -> list[int]:
            frames = []
            while (frame := listener.recv(timeout=0)) is not None:
                frames.append(frame)
            emcy = {config.db.get_message_by_name(d.emcy_message).frame_id: d for d in config.drives}
            return [int(config.db.decode_message(f.arbitration_id, bytes(f.data))[config.emcy_code_signal])
                    for f in frames if f.arbitration_id in emcy]

        service._heartbeat_if_due()
        now[0] = 100.0  # never heard: not armed
        service._heartbeat_if_due()
        assert emcy_codes() == [] and service.master_heartbeat_losses == 0
        heartbeat(5)
        now[0] += config.nmt.master_consumer_s - 0.01
        service._heartbeat_if_due()
        assert emcy_codes() == []
        now[0] += 0.02
        service._heartbeat_if_due()
        assert emcy_codes() == [0x8130] * len(config.drives) and service.master_heartbeat_losses == 1
        assert all(d.state in (DriveState.FAULT_REACTION_ACTIVE, DriveState.FAULT) for d in service.rig.drives.values())
        heartbeat(5)
        heartbeat(4)  # NMT stopped: the controller's orderly exit
        now[0] += 10 * config.nmt.master_consumer_s
        service._heartbeat_if_due()
        assert emcy_codes() == [] and service.master_heartbeat_losses == 1
    finally:
        listener.shutdown()
        bus.shutdown()
