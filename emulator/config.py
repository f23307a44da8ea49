"""The emulator's rig config: the plant, its DBC, and each node's messages and signals."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cantools

from canwire.bustiming import BusSpec
from canwire.codec import bitrate_switches, message_by_name, require_e2e, require_signal
from canwire.busfault import FaultLimits
from canwire.nmt import NmtMap, load_nmt, node_ids
from canwire.config import (ConfigError, Section, bus_fault_limits, bus_spec, dbc_named_by, load_toml,
                            synchronous_transmission_type)
from emulator.bus_model import Budget, CycleFrame, cycle_budget
from emulator.rig import RigKind
from emulator.rigs import RIGS

# Realtime: a command takes effect on arrival (at the next internal tick), or, as a drive in a
# CiA 402 cyclic synchronous mode takes its setpoint (a synchronous RPDO), at the next SYNC.
REALTIME_COMMAND_MODES = ("on_arrival", "at_next_sync")
MIN_SUBSTEPS = 10  # the floor: integrate at least 10x finer than the control period
# A cyclic frame set that does not fit the bus is refused at start, or with "run" runs anyway and
# shows its lateness (lockstep: commands that take effect a period or more late).
BUS_OVERLOAD = ("refuse", "run")


@dataclass(frozen=True)
class DriveConfig:
    name: str
    plant_input: str
    limit: float
    watchdog_cycles: int
    command_message: str
    controlword_signal: str
    setpoint_signal: str
    feedback_message: str
    statusword_signal: str
    actual_signal: str
    emcy_message: str
    heartbeat_message: str
    # CiA 301 synchronous transmission types: the drive takes a command (RPDO) and answers (TPDO)
    # every n-th SYNC (1: every SYNC), for nodes slower than the loop on a bus it must share.
    rpdo_transmission_type: int = 1
    tpdo_transmission_type: int = 1


@dataclass(frozen=True)
class SensorConfig:
    name: str
    quantity: str
    message: str
    signal: str
    heartbeat_message: str


@dataclass(frozen=True)
class TruthConfig:
    quantity: str
    message: str
    signal: str


@dataclass(frozen=True)
class EmulatorConfig:
    path: Path
    db: cantools.database.can.Database
    rig: str  # a key of emulator.rigs.RIGS
    plant: Any  # that rig's plant setup (its load_plant's result)
    period_s: float
    substeps: int
    bus: BusSpec
    bus_overload: str  # one of BUS_OVERLOAD
    fault_limits: FaultLimits  # what of a second producer it tolerates (canwire/busfault.py)
    controller_compute_s: float  # lockstep: last awaited answer's end to the commands' release
    realtime_commands: str  # one of REALTIME_COMMAND_MODES: when a realtime command takes effect
    heartbeat_period_s: float
    sync_message: str
    counter_signal: str
    crc_signal: str
    nmt_state_signal: str
    emcy_code_signal: str
    emcy_register_signal: str
    drives: tuple[DriveConfig, ...]
    sensors: tuple[SensorConfig, ...]
    truth: tuple[TruthConfig, ...]
    # CiA 301 NMT: the command message (None: the nodes take no NMT command), and each node's
    # ID by its heartbeat message (a node is its heartbeat: a drive, and the sensors on it)
    nmt: NmtMap | None = None
    node_ids: dict[str, int] = field(default_factory=dict)

    def rx_messages(self) -> list[str]:
        nmt = [self.nmt.message] if self.nmt else []
        nmt += [self.nmt.master_heartbeat] if self.nmt and self.nmt.master_heartbeat else []
        return [self.sync_message] + [d.command_message for d in self.drives] + nmt

    def heartbeat_messages(self) -> list[str]:
        """One per node: a sensor on a drive's node (its encoder) shares the drive's heartbeat."""
        return list(dict.fromkeys([d.heartbeat_message for d in self.drives] + [s.heartbeat_message for s in self.sensors]))

    def tx_messages(self) -> list[str]:
        names = [m for d in self.drives for m in (d.feedback_message, d.emcy_message)]
        names += [s.message for s in self.sensors] + self.heartbeat_messages()
        return list(dict.fromkeys(names + [t.message for t in self.truth]))  # an encoder may ride in its drive's frame

    def sensors_in(self, drive: DriveConfig) -> list[SensorConfig]:
        """The sensors whose readings travel in the drive's feedback frame (one frame per node)."""
        return [s for s in self.sensors if s.message == drive.feedback_message]

    def cycle_frames(self) -> list[CycleFrame]:
        """The frames of the machine's bus that go by SYNC (and the heartbeats, by period)."""
        heartbeat_every = max(1, round(self.heartbeat_period_s / self.period_s))
        frames = [("controller", self.sync_message, 1)]
        frames += [("controller", d.command_message, d.rpdo_transmission_type) for d in self.drives]
        frames += [("emulator", d.feedback_message, d.tpdo_transmission_type) for d in self.drives]
        feedback = {d.feedback_message for d in self.drives}
        frames += [("emulator", s.message, 1) for s in self.sensors if s.message not in feedback]
        frames += [("emulator", name, heartbeat_every) for name in self.heartbeat_messages()]
        pdos = {d.command_message for d in self.drives} | {d.feedback_message for d in self.drives}
        pdos |= {s.message for s in self.sensors}
        return [_cycle_frame(self.db.get_message_by_name(name), every, sender, name in pdos)
                for sender, name, every in frames]

    def bus_budget(self) -> Budget:
        """What the cyclic frames need of the declared bus (worst case)."""
        return cycle_budget(self.bus, self.period_s, self.controller_compute_s, self.cycle_frames())


def _cycle_frame(message, every_n_syncs: int, sender: str, pdo: bool) -> CycleFrame:
    return CycleFrame(message.name, message.length, message.is_extended_frame, message.is_fd,
                      message.is_fd and bitrate_switches(message), every_n_syncs, sender, pdo)


SPINE_KEYS = ("rig", "dbc", "conventions", "e2e", "timing", "bus", "sync", "drives", "sensors", "truth", "nmt")


def load_emulator_config(path: str | Path, period_s: float | None = None) -> EmulatorConfig:
    """Read and check the emulator config; any problem raises ConfigError (one line), an
    unknown key included."""
    top = load_toml(path)
    db = dbc_named_by(top)
    rig = top.choice("rig", tuple(RIGS))
    kind = RIGS[rig]
    top.only(*SPINE_KEYS, *kind.config_keys)
    timing = top.section("timing").only("period_s", "substeps_per_period", "controller_compute_s",
                                        "realtime_commands", "heartbeat_period_s")
    e2e = top.section("e2e").only("counter_signal", "crc_signal")
    conventions = top.section("conventions").only("nmt_state_signal", "emcy_code_signal", "emcy_register_signal")
    substeps = timing.positive("substeps_per_period", int)
    if substeps < MIN_SUBSTEPS:
        raise timing.error("substeps_per_period", f"must be at least {MIN_SUBSTEPS}, got {substeps}")
    config = EmulatorConfig(
        path=top.path,
        db=db,
        rig=rig,
        plant=kind.load_plant(top),
        period_s=timing.positive_or_override("period_s", period_s),
        substeps=substeps,
        bus=bus_spec(top, db, extra_keys=("overload",)),
        bus_overload=top.section("bus").choice("overload", BUS_OVERLOAD, BUS_OVERLOAD[0]),
        fault_limits=bus_fault_limits(top),
        controller_compute_s=timing.non_negative("controller_compute_s"),
        realtime_commands=timing.choice("realtime_commands", REALTIME_COMMAND_MODES, REALTIME_COMMAND_MODES[0]),
        heartbeat_period_s=timing.positive("heartbeat_period_s"),
        sync_message=top.section("sync").only("message").get("message", str),
        counter_signal=e2e.get("counter_signal", str),
        crc_signal=e2e.get("crc_signal", str),
        nmt_state_signal=conventions.get("nmt_state_signal", str),
        emcy_code_signal=conventions.get("emcy_code_signal", str),
        emcy_register_signal=conventions.get("emcy_register_signal", str),
        drives=tuple(_drive(name, s, kind) for name, s in top.named_sections("drives").items()),
        sensors=tuple(_sensor(name, s, kind) for name, s in top.named_sections("sensors").items()),
        truth=tuple(_truth(name, s, kind) for name, s in top.named_sections("truth", required=False).items()),
        nmt=load_nmt(top, db, "node_ids", "master_heartbeat", "master_consumer_s"),
    )
    if config.nmt is not None:
        config = dataclasses.replace(config, node_ids=node_ids(top, db, config.heartbeat_messages()))
    _check_against_dbc(config, top)
    _check_shared_frames(config, top)
    _check_plant_inputs(config, top)
    _check_bus_budget(config, top)
    return config


def _check_shared_frames(config: EmulatorConfig, top: Section) -> None:
    """A sensor in a drive's feedback frame is that drive's encoder: on its node, in a frame
    that goes every SYNC; any other frame of a sensor is its own."""
    messages = [s.message for s in config.sensors]
    for s in config.sensors:
        section = top.section("sensors").section(s.name)
        drive = next((d for d in config.drives if d.feedback_message == s.message), None)
        if drive is None:
            if messages.count(s.message) > 1:
                raise section.error("message", f"{s.message} is another sensor's frame too")
            continue
        if s.heartbeat_message != drive.heartbeat_message:
            raise section.error("message", f"{s.message} is drive {drive.name}'s feedback: a sensor in it must be "
                                           f"on that drive's node (heartbeat {drive.heartbeat_message})")
        if drive.tpdo_transmission_type != 1:
            raise section.error("message", f"{s.message} goes every {drive.tpdo_transmission_type}th SYNC: "
                                           "a sensor's reading goes every SYNC")


def _check_bus_budget(config: EmulatorConfig, top: Section) -> None:
    """A cyclic frame set that does not fit the declared bus is a design error, refused here
    (unless [bus] overload = "run")."""
    budget = config.bus_budget()
    if not budget.fits and config.bus_overload == "refuse":
        raise top.section("bus").error("bitrate", f"the frame set does not fit: {budget.describe()} "
                                                  f'(a faster bus, CAN FD, a longer period, or overload = "run")')


def _drive(name: str, s: Section, kind: RigKind) -> DriveConfig:
    s.only("plant_input", "limit", "watchdog_cycles", "command", "feedback", "emcy", "heartbeat",
           "rpdo_transmission_type", "tpdo_transmission_type")
    command = s.section("command").only("message", "controlword", "setpoint")
    feedback = s.section("feedback").only("message", "statusword", "actual")
    rpdo = synchronous_transmission_type(s, "rpdo_transmission_type")
    if s.positive("watchdog_cycles", int) < rpdo:
        raise s.error("watchdog_cycles", f"must be at least rpdo_transmission_type ({rpdo}): the drive is commanded "
                                         f"every {rpdo}th SYNC, and its watchdog would fault it between two commands")
    return DriveConfig(
        name=name,
        plant_input=s.choice("plant_input", kind.plant_inputs),
        limit=s.positive("limit"),
        watchdog_cycles=s.positive("watchdog_cycles", int),
        command_message=command.get("message", str),
        controlword_signal=command.get("controlword", str),
        setpoint_signal=command.get("setpoint", str),
        feedback_message=feedback.get("message", str),
        statusword_signal=feedback.get("statusword", str),
        actual_signal=feedback.get("actual", str),
        emcy_message=s.get("emcy", str),
        heartbeat_message=s.get("heartbeat", str),
        rpdo_transmission_type=rpdo,
        tpdo_transmission_type=synchronous_transmission_type(s, "tpdo_transmission_type"),
    )


def _sensor(name: str, s: Section, kind: RigKind) -> SensorConfig:
    s.only("quantity", "message", "signal", "heartbeat")
    return SensorConfig(
        name=name,
        quantity=s.choice("quantity", kind.quantities),
        message=s.get("message", str),
        signal=s.get("signal", str),
        heartbeat_message=s.get("heartbeat", str),
    )


def _truth(quantity: str, s: Section, kind: RigKind) -> TruthConfig:
    if quantity not in kind.quantities:
        raise s.error("", f"truth.{quantity}: quantity must be one of {', '.join(kind.quantities)}")
    s.only("message", "signal")
    return TruthConfig(quantity=quantity, message=s.get("message", str), signal=s.get("signal", str))


def _check_against_dbc(config: EmulatorConfig, top: Section) -> None:
    """Every message and signal the config names must be in the DBC, limits within its ranges."""
    db = config.db
    try:
        for name in config.rx_messages() + config.tx_messages():
            message_by_name(db, name)
        unprotected = {d.emcy_message for d in config.drives} | ({config.nmt.message} if config.nmt else set())
        require_e2e(db, [m for m in config.rx_messages() + config.tx_messages() if m not in unprotected],
                    config.counter_signal, config.crc_signal)
        for d in config.drives:
            require_signal(db, d.command_message, d.controlword_signal)
            require_signal(db, d.command_message, d.setpoint_signal)
            require_signal(db, d.feedback_message, d.statusword_signal)
            require_signal(db, d.feedback_message, d.actual_signal)
            _require_range(db, d.feedback_message, d.actual_signal, d.limit)
            require_signal(db, d.emcy_message, config.emcy_code_signal)
            require_signal(db, d.emcy_message, config.emcy_register_signal)
        for name in config.heartbeat_messages():
            require_signal(db, name, config.nmt_state_signal)
        for s in config.sensors:
            require_signal(db, s.message, s.signal)
        for t in config.truth:
            require_signal(db, t.message, t.signal)
    except ValueError as exc:
        raise ConfigError(f"{config.path}: DBC {top.values['dbc']} does not match: {exc}") from None


def _check_plant_inputs(config: EmulatorConfig, top: Section) -> None:
    """One drive per plant input (an optional one may be left out, and with it what only it gives)."""
    kind = RIGS[config.rig]
    driven = [d.plant_input for d in config.drives]
    required = [i for i in kind.plant_inputs if i not in kind.optional_inputs]
    if len(set(driven)) != len(driven) or not set(required) <= set(driven):
        optional = f" (optional: {', '.join(kind.optional_inputs)})" if kind.optional_inputs else ""
        raise top.error("drives", f"need exactly one drive for each plant input {kind.plant_inputs}{optional}")
    absent = {q: i for i, quantities in kind.optional_inputs.items() if i not in driven for q in quantities}
    for table, entries in (("sensors", {s.name: s.quantity for s in config.sensors}),
                           ("truth", {t.quantity: t.quantity for t in config.truth})):
        for name, quantity in entries.items():
            if quantity in absent:
                raise top.error(f"{table}.{name}", f"{quantity} exists only with a drive for {absent[quantity]}")


def _require_range(db: cantools.database.can.Database, message: str, signal: str, limit: float) -> None:
    sig = message_by_name(db, message).get_signal_by_name(signal)
    if sig.maximum is not None and limit > sig.maximum or sig.minimum is not None and -limit < sig.minimum:
        raise ValueError(f"{message}.{signal} range [{sig.minimum}, {sig.maximum}] cannot carry the limit {limit}")
