"""Fault injection: a schedule of faults the emulator plays on its nodes, its frames and its
plant, by rig time, so that a user can see how a controller reacts (README "Fault injection").

A schedule is a TOML file (the emulator's `--faults`), one `[[fault]]` table per fault:

    seed = 1                  # the random faults' (drop, corrupt, sensor_noise) generator
    [[fault]]
    kind = "sensor_bias"      # one of KINDS
    target = "x_m"            # what it acts on: a sensor, a drive, a message or a plant input
    at_s = 0.5                # rig time it begins (lockstep: exact; realtime: the wall clock's)
    duration_s = 0.2          # how long it lasts (absent: to the end of the run)
    value = 2e-6              # the kind's parameters (KINDS)

Faults on frames act where the frames leave the emulator: a dropped frame is lost to every
receiver, a corrupted one arrives with bits flipped above the link layer (a gateway's memory),
where only the E2E CRC can catch it. The lockstep bus model still places both (it models the
wire, which carried them), and a silent node's frames too. Time is an argument: nothing here
reads a clock; random faults draw from a generator seeded per fault, so a lockstep run with
faults is as repeatable as one without.
"""

from __future__ import annotations

import random
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import can

from canwire.config import Section, load_toml
from canwire.wiretime import FD_LENGTHS
from emulator.config import EmulatorConfig
from emulator import nmt_nodes
from emulator.drives.cia402 import Emergency
from emulator.rigs import RIGS

# kind -> (what `target` names, {parameter: (type, default or None if required)})
KINDS: dict[str, tuple[str, dict[str, tuple[type, Any]]]] = {
    "drop": ("message", {"fraction": (float, 1.0)}),
    "corrupt": ("message", {"fraction": (float, 1.0)}),
    "delay": ("message", {"delay_s": (float, None), "jitter_s": (float, 0.0)}),
    "error_frames": ("bus", {"every_n_syncs": (int, 1)}),
    "babbling": ("bus", {"id": (int, None), "length": (int, 8)}),
    "sensor_bias": ("sensor", {"value": (float, None)}),
    "sensor_noise": ("sensor", {"std": (float, None)}),
    "sensor_stuck": ("sensor", {}),
    "lost_counts": ("sensor", {"counts": (int, None)}),
    "node_silent": ("node", {}),
    "bus_off": ("node", {}),
    "drive_fault": ("drive", {"error_code": (int, 0x2310), "error_register": (int, 0x03)}),
    "load_disturbance": ("plant_input", {"value": (float, None)}),
    "parameter_change": ("parameter", {"value": (float, None)}),
}
TIME_GUARD_S = 1e-9
PLANT_EVENTS = {"load_disturbance": "load", "parameter_change": "parameter"}  # fault -> the rig's event kind
# Faults that last: lost counts are an encoder's permanent offset, a drive fault lasts until a
# fault reset; neither takes a duration. A node that goes bus-off comes back (CAN's recovery):
# one that stays away is a silent node. A babbling node stops: one that never did would hold
# the modelled wire for good (below its identifier nothing would ever be sent again).
WITHOUT_DURATION = ("lost_counts", "drive_fault")
WITH_DURATION = ("bus_off", "babbling")
BABBLE_BYTE = 0xAA  # a babbler's payload: the same frame again and again (CHOSEN: alternating bits)
CLASSIC_LENGTHS = range(9)


@dataclass
class Fault:
    index: int
    kind: str
    target: str
    at_s: float
    end_s: float  # inf: to the end
    parameters: dict[str, Any]
    rng: random.Random
    hits: int = 0  # frames dropped or corrupted, samples changed, drives faulted
    held: float | None = field(default=None, repr=False)  # sensor_stuck: the value it holds

    def active(self, t: float) -> bool:
        """From at_s to end_s, end excluded, both taken a nanosecond early so that float round-off
        (0.1 + 0.05 > 150 * 0.001) does not add a SYNC: a duration spans duration / period SYNCs."""
        return self.at_s - TIME_GUARD_S <= t < self.end_s - TIME_GUARD_S

    def report(self) -> dict:
        end = None if self.end_s == float("inf") else self.end_s
        return {"kind": self.kind, "target": self.target, "at_s": self.at_s, "end_s": end, **self.parameters,
                "hits": self.hits}


def load_faults(path: str | Path, config: EmulatorConfig) -> list[Fault]:
    """The schedule at `path`, checked against the rig: every problem is one line naming the
    file, the fault and the key."""
    top = load_toml(path).only("seed", "fault")
    seed = top.get("seed", int, 0)
    entries = top.values.get("fault", [])
    if not isinstance(entries, list) or not all(isinstance(e, dict) for e in entries):
        raise top.error("fault", "expected [[fault]] tables")
    return [_fault(i, Section(entry, f"fault[{i}].", top.path), config, seed) for i, entry in enumerate(entries)]


def _fault(index: int, s: Section, config: EmulatorConfig, seed: int) -> Fault:
    kind = s.choice("kind", tuple(KINDS))
    target_kind, parameters = KINDS[kind]
    s.only("kind", "target", "at_s", "duration_s", *parameters)
    targets = _targets(config, target_kind)
    if not targets:
        raise s.error("kind", f"{config.rig}'s emulator has nothing a {kind} can act on")
    target = s.choice("target", targets)
    at_s = s.non_negative("at_s")
    if kind in WITHOUT_DURATION and "duration_s" in s.values:
        raise s.error("duration_s", f"a {kind} lasts (it takes no duration)")
    if kind in WITH_DURATION and "duration_s" not in s.values:
        raise s.error("duration_s", f"a {kind} needs one (a node that stays away is node_silent)")
    end_s = at_s + s.positive("duration_s") if "duration_s" in s.values else float("inf")
    values = {}
    for name, (kind_of, default) in parameters.items():
        values[name] = s.get(name, kind_of, default)  # no default: required
    if "fraction" in values and not 0.0 < values["fraction"] <= 1.0:
        raise s.error("fraction", f"must be in (0, 1], got {values['fraction']!r}")
    if "std" in values:
        s.positive("std")
    for name in ("delay_s", "jitter_s"):
        if name in values:
            s.non_negative(name, 0.0)
    if kind == "delay" and values["delay_s"] + values["jitter_s"] <= 0.0:
        raise s.error("delay_s", "a delay needs delay_s or jitter_s above 0")
    if "every_n_syncs" in values:
        s.positive("every_n_syncs", int)
    if kind == "parameter_change":
        try:
            RIGS[config.rig].rig_class.check_parameter(config, target, values["value"])
        except ValueError as exc:
            raise s.error("value", str(exc)) from None
    if kind == "babbling":
        _check_babbler(s, config, values)
    if kind == "drive_fault" and not 0 < values["error_code"] <= 0xFFFF:
        raise s.error("error_code", f"must be a CiA 301 error code, 0x0001-0xffff, got {values['error_code']!r}")
    return Fault(index, kind, target, at_s, end_s, values, random.Random(seed * 1009 + index))


def _check_babbler(s: Section, config: EmulatorConfig, values: dict[str, Any]) -> None:
    """An 11-bit identifier (NMT's 0 included: a babbler is anyone), a frame the rig's bus can carry."""
    if not 0 <= values["id"] <= 0x7FF:
        raise s.error("id", f"must be an 11-bit CAN identifier, 0x000-0x7ff, got {values['id']!r}")
    lengths = FD_LENGTHS if config.bus.fd else CLASSIC_LENGTHS
    if values["length"] not in lengths:
        raise s.error("length", f"a {config.bus.describe()} frame has {', '.join(map(str, lengths))} bytes, got {values['length']!r}")


def babbler_name(fault: Fault) -> str:
    """How the bus model and the reports name a babbling node."""
    return f"babbling[{fault.index}]"


def babble_frame(fault: Fault, fd: bool) -> can.Message:
    """The frame a babbling node sends again and again (FD where the bus is, with a fast data phase)."""
    length = fault.parameters["length"]
    return can.Message(arbitration_id=fault.parameters["id"], data=bytes([BABBLE_BYTE] * length), is_extended_id=False,
                       is_fd=fd, bitrate_switch=fd)


def _targets(config: EmulatorConfig, target_kind: str) -> tuple[str, ...]:
    if target_kind == "message":
        return tuple(config.tx_messages())
    if target_kind == "sensor":
        return tuple(s.name for s in config.sensors)
    if target_kind == "drive":
        return tuple(d.name for d in config.drives)
    if target_kind == "node":
        return tuple(d.name for d in config.drives) + tuple(s.name for s in config.sensors)
    if target_kind == "bus":
        return ("bus",)
    if target_kind == "parameter":  # the plant parameters the rig can change mid-run
        return RIGS[config.rig].rig_class.CHANGEABLE_PARAMETERS
    return tuple(d.plant_input for d in config.drives)


class FaultPlayer:
    """The schedule at play: what the service asks at each frame, sample and SYNC."""

    def __init__(self, faults: list[Fault], config: EmulatorConfig):
        self.faults = faults
        self._frame_faults: dict[str, list[Fault]] = {}  # message -> drop/corrupt/silent faults on it
        # A silent or bus-off drive or sensor: its whole node (a drive and the encoder on it alike)
        node_of_message, node_of = nmt_nodes.node_of_message(config), nmt_nodes.node_of_device(config)
        off_nodes = [f for f in faults if f.kind in ("node_silent", "bus_off")]
        for fault in faults:
            if fault.kind in ("drop", "corrupt"):
                self._frame_faults.setdefault(fault.target, []).append(fault)
        for message, node in node_of_message.items():
            self._frame_faults.setdefault(message, []).extend(f for f in off_nodes if node_of[f.target] == node)
        self._sensor_faults = {s.name: [f for f in faults if f.target == s.name and f.kind.startswith(("sensor", "lost"))]
                               for s in config.sensors}
        self._counts = {s.name: config.db.get_message_by_name(s.message).get_signal_by_name(s.signal).scale
                        for s in config.sensors}
        self._drive_faults = [f for f in faults if f.kind == "drive_fault"]
        self._delays = {f.target: f for f in faults if f.kind == "delay"}
        self._off_nodes = [(f, node_of[f.target]) for f in faults if f.kind == "bus_off"]
        self._node_of = node_of
        self._error_frames = [f for f in faults if f.kind == "error_frames"]
        self.babblers = [f for f in faults if f.kind == "babbling"]
        self._babbled_to = {f.index: f.at_s for f in self.babblers}  # realtime: each babbler's frames sent up to

    def frame_out(self, message: str, frame: can.Message, t: float) -> can.Message | None:
        """The frame as it leaves (None: dropped, or its node silent)."""
        for fault in self._frame_faults.get(message, ()):
            if not fault.active(t):
                continue
            if fault.kind in ("node_silent", "bus_off") or fault.rng.random() < fault.parameters["fraction"]:
                fault.hits += 1
                if fault.kind == "corrupt":
                    return _flip_a_bit(frame, fault.rng)
                return None
        return frame

    def delay_of(self, message: str, t: float) -> float:
        """How long a frame of `message` sent at t is held back (0: not at all)."""
        fault = self._delays.get(message)
        if fault is None or not fault.active(t):
            return 0.0
        fault.hits += 1
        return fault.parameters["delay_s"] + fault.rng.uniform(0.0, fault.parameters["jitter_s"])

    def takes_commands(self, drive: str, t: float) -> bool:
        """A drive's node off the bus receives nothing: its commands are lost to it."""
        for fault, node in self._off_nodes:
            if node == self._node_of[drive] and fault.active(t):
                fault.hits += 1
                return False
        return True

    def error_frames_due(self, sync_count: int, t: float) -> int:
        """Error frames to put on the bus after this SYNC's answers."""
        due = [f for f in self._error_frames if f.active(t) and sync_count % f.parameters["every_n_syncs"] == 0]
        for fault in due:
            fault.hits += 1
        return len(due)

    def babble_due(self, t: float, wire_s: Callable[[Fault], float]) -> list[tuple[Fault, int]]:
        """Realtime: each babbler's frames due from its last ones to t, one per frame time on
        the rig's bus (`wire_s`: a babbler's frame time), counted as its hits."""
        due = []
        for fault in self.babblers:
            frame_s = wire_s(fault)
            frames = int((min(t, fault.end_s) - self._babbled_to[fault.index]) / frame_s)
            if frames > 0:
                self._babbled_to[fault.index] += frames * frame_s
                fault.hits += frames
                due.append((fault, frames))
        return due

    def sensor_value(self, sensor: str, value: float, t: float) -> float:
        """What a sensor reports of the true `value` at rig time t."""
        for fault in self._sensor_faults[sensor]:
            if not fault.active(t):
                continue
            fault.hits += 1
            if fault.kind == "sensor_bias":
                value += fault.parameters["value"]
            elif fault.kind == "sensor_noise":
                value += fault.rng.gauss(0.0, fault.parameters["std"])
            elif fault.kind == "lost_counts":
                value += fault.parameters["counts"] * self._counts[sensor]
            else:  # sensor_stuck: the first value it saw, from then on
                fault.held = value if fault.held is None else fault.held
                value = fault.held
        return value

    def drive_faults_due(self, t: float) -> list[tuple[str, Emergency]]:
        """The drives to fault at this SYNC (each fault once: a fault reset clears it for good)."""
        due = [f for f in self._drive_faults if f.hits == 0 and f.active(t)]
        for fault in due:
            fault.hits = 1
        return [(f.target, Emergency(f.parameters["error_code"], f.parameters["error_register"])) for f in due]

    def plant_events(self) -> list[tuple[float, str, str, float | None]]:
        """(rig time, kind, name, value) of each fault on the plant, at its start and, where it
        has a duration, at its end: a load disturbance as a "load" change of its input (undone
        at the end), a parameter change as the "parameter"'s value (None at the end: the rig's
        own), for TickedRig.schedule_plant_event."""
        events: list[tuple[float, str, str, float | None]] = []
        for fault in self.faults:
            if fault.kind not in PLANT_EVENTS:
                continue
            kind, value = PLANT_EVENTS[fault.kind], fault.parameters["value"]
            events.append((fault.at_s, kind, fault.target, value))
            if fault.end_s != float("inf"):
                events.append((fault.end_s, kind, fault.target, -value if kind == "load" else None))
        return events

    def restart(self) -> None:
        """A power-up (an NMT reset of every node): the schedule plays again from rig time 0."""
        for fault in self.faults:
            fault.held = None
            if fault.kind == "drive_fault":
                fault.hits = 0
        self._babbled_to = {f.index: f.at_s for f in self.babblers}

    def report(self) -> list[dict]:
        return [fault.report() for fault in self.faults]


def _flip_a_bit(frame: can.Message, rng: random.Random) -> can.Message:
    """A copy of `frame` with one payload bit flipped (CRC-8 catches every single-bit error)."""
    data = bytearray(frame.data)
    bit = rng.randrange(len(data) * 8)
    data[bit // 8] ^= 1 << (bit % 8)
    return can.Message(arbitration_id=frame.arbitration_id, data=data, is_extended_id=frame.is_extended_id,
                       is_fd=frame.is_fd, bitrate_switch=frame.bitrate_switch)
