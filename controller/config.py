"""What every rig's controller config shares: roles mapped to DBC messages and signals, E2E and
CANopen conventions, timing. A rig's own config (controller/rigs/<rig>/config.py) extends `BusMap`."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import cantools

from canwire.bustiming import BusSpec
from canwire.codec import message_by_name, require_e2e, require_signal
from canwire.busfault import FaultLimits
from canwire.nmt import NmtMap, load_nmt
from canwire.config import ConfigError, Section, bus_fault_limits, bus_spec, dbc_named_by, synchronous_transmission_type
from controller.supervision import SupervisionMap, load_supervision

@dataclass(frozen=True)
class DriveRole:
    role: str
    command_message: str
    controlword_signal: str
    setpoint_signal: str
    feedback_message: str
    statusword_signal: str
    emcy_message: str
    heartbeat_message: str
    # The feedback's actual value (the setpoint as the drive applies it), where the map names one:
    # traced beside the commands, and what identification takes as the plant input.
    actual_signal: str | None = None
    # CiA 301 synchronous transmission types: commanded (RPDO) and answering (TPDO) every n-th SYNC.
    rpdo_transmission_type: int = 1
    tpdo_transmission_type: int = 1


@dataclass(frozen=True)
class SignalRef:
    message: str
    signal: str


@dataclass(frozen=True)
class Timing:
    period_s: float
    feedback_window: float  # realtime: fraction of the period to wait for feedback
    lockstep_feedback_timeout_s: float
    stale_feedback_cycles: int
    startup_timeout_s: float
    enable_timeout_cycles: int
    analysis_loop_delay_s: float
    # CiA 301 heartbeat consumer time: a drive whose heartbeat (wall clock) is older is lost
    heartbeat_consumer_s: float


class Scenario(Protocol):
    duration_s: float


@dataclass(frozen=True)
class BusMap:
    """What every rig's controller shares: roles mapped onto the DBC, E2E and CANopen
    conventions, timing, and a scenario with a duration. The loop and the bus I/O need no more."""

    path: Path
    db: cantools.database.can.Database
    counter_signal: str
    crc_signal: str
    nmt_state_signal: str
    emcy_code_signal: str
    emcy_register_signal: str
    timing: Timing
    bus: BusSpec  # the [bus] the frames travel on: classic CAN, or CAN FD with a data bitrate
    fault_limits: FaultLimits  # what of a second producer it tolerates (canwire/busfault.py)
    sync_message: str
    drives: dict[str, DriveRole]
    sensors: dict[str, SignalRef]
    evaluation: dict[str, SignalRef]
    scenario: Scenario  # the rig's own dataclass, with at least duration_s
    supervision: SupervisionMap | None = field(default=None, kw_only=True)  # the host's job request and the status (the daemon)
    nmt: NmtMap | None = field(default=None, kw_only=True)  # CiA 301 NMT command frame (None: none sent)
    reset_on_connect: bool = field(default=False, kw_only=True)  # NMT reset node to every node before connecting

    def rx_messages(self) -> list[str]:
        names = [m for d in self.drives.values() for m in (d.feedback_message, d.emcy_message, d.heartbeat_message)]
        names += [s.message for s in self.sensors.values()] + [e.message for e in self.evaluation.values()]
        names += [self.supervision.request_message] if self.supervision else []
        return list(dict.fromkeys(names))  # an encoder may ride in its drive's frame

    def setpoint_step(self, role: str) -> float:
        """One step of a drive's setpoint on the bus (its signal's DBC factor)."""
        drive = self.drives[role]
        return self.db.get_message_by_name(drive.command_message).get_signal_by_name(drive.setpoint_signal).scale

    def tx_messages(self) -> list[str]:
        names = [self.sync_message] + [d.command_message for d in self.drives.values()]
        if self.supervision:
            names += [self.supervision.status_message, self.supervision.heartbeat_message]
        return names + ([self.nmt.message] if self.nmt else [])


# The top-level tables every rig's controller config may have; a rig adds its own (its law's).
# An identification config extends a controller config with [identification].
SPINE_KEYS = ("rig", "dbc", "plant", "conventions", "e2e", "bus", "sync", "timing", "drives", "sensors",
              "evaluation", "supervision", "identification", "nmt")


def bus_map_fields(
    top: Section, drive_roles: tuple[str, ...], sensor_roles: tuple[str, ...], overrides: dict,
    evaluation_roles: tuple[str, ...] | None = None, *, rig_keys: tuple[str, ...],
) -> dict[str, Any]:
    """The BusMap part of any rig's controller config (the scenario excepted), as keywords.
    `evaluation_roles`: what the emulator-only frames may carry (default: the sensor roles' truth).
    `rig_keys`: the rig's own top-level tables; any other key fails (a misspelt table would
    silently take its defaults)."""
    top.only(*SPINE_KEYS, *rig_keys)
    conventions = top.section("conventions").only("nmt_state_signal", "emcy_code_signal", "emcy_register_signal")
    e2e = top.section("e2e").only("counter_signal", "crc_signal")
    db = dbc_named_by(top)
    return dict(
        path=top.path,
        db=db,
        counter_signal=e2e.get("counter_signal", str),
        crc_signal=e2e.get("crc_signal", str),
        nmt_state_signal=conventions.get("nmt_state_signal", str),
        emcy_code_signal=conventions.get("emcy_code_signal", str),
        emcy_register_signal=conventions.get("emcy_register_signal", str),
        timing=_timing(top.section("timing"), overrides),
        bus=bus_spec(top, db),
        fault_limits=bus_fault_limits(top),
        sync_message=top.section("sync").only("message").get("message", str),
        drives={role: _drive(role, top.section("drives").only(*drive_roles).section(role)) for role in drive_roles},
        sensors={role: _signal(top.section("sensors").only(*sensor_roles).section(role)) for role in sensor_roles},
        evaluation=_evaluation(top, sensor_roles if evaluation_roles is None else evaluation_roles),
        supervision=load_supervision(top, db, conventions.get("nmt_state_signal", str)),
        nmt=load_nmt(top, db, "reset_on_connect"),
        reset_on_connect="nmt" in top.values and top.section("nmt").get("reset_on_connect", bool, False),
    )


TIMING_KEYS = ("period_s", "feedback_window", "lockstep_feedback_timeout_s", "stale_feedback_cycles",
               "startup_timeout_s", "enable_timeout_cycles", "analysis_loop_delay_s", "heartbeat_consumer_s")


def _timing(s: Section, overrides: dict) -> Timing:
    s.only(*TIMING_KEYS)
    return Timing(
        period_s=s.positive_or_override("period_s", overrides.get("period_s")),
        feedback_window=_fraction(s, "feedback_window"),
        lockstep_feedback_timeout_s=s.positive("lockstep_feedback_timeout_s"),
        stale_feedback_cycles=s.positive("stale_feedback_cycles", int),
        startup_timeout_s=s.positive("startup_timeout_s"),
        enable_timeout_cycles=s.positive("enable_timeout_cycles", int),
        analysis_loop_delay_s=s.get("analysis_loop_delay_s", float),
        heartbeat_consumer_s=s.positive("heartbeat_consumer_s"),
    )


def _fraction(s: Section, key: str) -> float:
    value = s.positive(key)
    if value >= 1.0:
        raise s.error(key, f"must be below 1 (a fraction of the period), got {value}")
    return value


def _drive(role: str, s: Section) -> DriveRole:
    s.only("command", "feedback", "emcy", "heartbeat", "rpdo_transmission_type", "tpdo_transmission_type")
    command = s.section("command").only("message", "controlword", "setpoint")
    feedback = s.section("feedback").only("message", "statusword", "actual")
    return DriveRole(
        role=role,
        command_message=command.get("message", str),
        controlword_signal=command.get("controlword", str),
        setpoint_signal=command.get("setpoint", str),
        feedback_message=feedback.get("message", str),
        statusword_signal=feedback.get("statusword", str),
        emcy_message=s.get("emcy", str),
        heartbeat_message=s.get("heartbeat", str),
        actual_signal=feedback.get("actual", str) if "actual" in feedback.values else None,
        rpdo_transmission_type=synchronous_transmission_type(s, "rpdo_transmission_type"),
        tpdo_transmission_type=synchronous_transmission_type(s, "tpdo_transmission_type"),
    )


def _signal(s: Section) -> SignalRef:
    s.only("message", "signal")
    return SignalRef(message=s.get("message", str), signal=s.get("signal", str))


def _evaluation(top: Section, roles: tuple[str, ...]) -> dict[str, SignalRef]:
    if "evaluation" not in top.values:
        return {}
    evaluation = top.section("evaluation").only(*roles)  # a misspelt role would be silently untraced
    return {role: _signal(evaluation.section(role)) for role in roles if role in evaluation.values}


def check_bus_map_against_dbc(config: BusMap, top: Section, limits: dict[str, float]) -> None:
    """Every message and signal the config names is in the DBC, and each drive role's setpoint
    range carries its command limit (`limits`: role -> limit); else one line."""
    db = config.db
    try:
        for name in config.rx_messages() + config.tx_messages():
            message_by_name(db, name)
        unprotected = {d.emcy_message for d in config.drives.values()} | ({config.nmt.message} if config.nmt else set())
        require_e2e(db, [m for m in config.rx_messages() + config.tx_messages() if m not in unprotected],
                    config.counter_signal, config.crc_signal)
        for d in config.drives.values():
            require_signal(db, d.command_message, d.controlword_signal)
            require_signal(db, d.command_message, d.setpoint_signal)
            require_signal(db, d.feedback_message, d.statusword_signal)
            if d.actual_signal is not None:
                require_signal(db, d.feedback_message, d.actual_signal)
            require_signal(db, d.emcy_message, config.emcy_code_signal)
            require_signal(db, d.heartbeat_message, config.nmt_state_signal)
        for ref in list(config.sensors.values()) + list(config.evaluation.values()):
            require_signal(db, ref.message, ref.signal)
        for role, limit in limits.items():
            _require_limit(db, config.drives[role], limit)
    except ValueError as exc:
        raise ConfigError(f"{config.path}: DBC {top.values['dbc']} does not match: {exc}") from None


def _require_limit(db: cantools.database.can.Database, drive: DriveRole, limit: float) -> None:
    sig = message_by_name(db, drive.command_message).get_signal_by_name(drive.setpoint_signal)
    if sig.maximum is not None and limit > sig.maximum or sig.minimum is not None and -limit < sig.minimum:
        raise ValueError(
            f"{drive.command_message}.{drive.setpoint_signal} range [{sig.minimum}, {sig.maximum}] "
            f"cannot carry the command limit {limit}"
        )
