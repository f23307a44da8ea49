"""CANopen network management (CiA 301): the master's node-control commands, the states a
node's heartbeat reports, and where a rig's DBC carries the command (the `[nmt]` table both
daemons read).

The NMT command frame is CANopen's highest-priority frame, ID 0x000, two bytes (command
specifier, node ID; node 0 addresses every node), sent without an alive counter or CRC, as
CiA 301 defines it. A node's ID is fixed by its heartbeat's identifier, 0x700 + node ID.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import cantools

from canwire.codec import message_by_name, require_signal
from canwire.config import ConfigError, Section

ALL_NODES = 0  # the node ID that addresses every node
HEARTBEAT_BASE_ID = 0x700
MAX_NODE_ID = 127


class NmtCommand(enum.IntEnum):
    """CiA 301 NMT command specifiers."""

    START = 0x01
    STOP = 0x02
    ENTER_PRE_OPERATIONAL = 0x80
    RESET_NODE = 0x81
    RESET_COMMUNICATION = 0x82


class NmtState(enum.IntEnum):
    """The states a CiA 301 heartbeat reports."""

    BOOT_UP = 0x00
    STOPPED = 0x04
    OPERATIONAL = 0x05
    PRE_OPERATIONAL = 0x7F


# What a node in each state exchanges beside NMT and its heartbeat: PDOs only when operational;
# EMCY also when pre-operational; nothing else when stopped.
PDO_STATES = frozenset({NmtState.OPERATIONAL})
EMCY_STATES = frozenset({NmtState.OPERATIONAL, NmtState.PRE_OPERATIONAL})


@dataclass(frozen=True)
class NmtMap:
    """The rig DBC's NMT command message and its two signals."""

    message: str
    command_signal: str
    node_signal: str
    # The NMT master's heartbeat the nodes consume (None: they do not), and their consumer time
    master_heartbeat: str | None = None
    master_consumer_s: float = 0.0


def load_nmt(top: Section, db: cantools.database.can.Database, *extra_keys: str) -> NmtMap | None:
    """The config's `[nmt]` table (None when it has none: the rig's nodes then take no NMT
    command), checked against the DBC: the message exists, has both signals, and is unprotected
    and two bytes long, as CiA 301 sends it."""
    if "nmt" not in top.values:
        return None
    s = top.section("nmt").only("message", "command_signal", "node_signal", *extra_keys)
    master = (s.get("master_heartbeat", str, "") or None) if "master_heartbeat" in extra_keys else None
    if master is None and "master_consumer_s" in s.values:
        raise s.error("master_consumer_s", "a consumer time needs master_heartbeat, the heartbeat it consumes")
    consumer_s = s.positive("master_consumer_s") if master else 0.0
    nmt = NmtMap(s.get("message", str), s.get("command_signal", str), s.get("node_signal", str), master, consumer_s)
    if master:
        try:
            require_signal(db, master, top.section("conventions").get("nmt_state_signal", str))
        except ValueError as exc:
            raise s.error("master_heartbeat", f"DBC {top.values['dbc']} does not match: {exc}") from None
    try:
        message = message_by_name(db, nmt.message)
        require_signal(db, nmt.message, nmt.command_signal)
        require_signal(db, nmt.message, nmt.node_signal)
    except ValueError as exc:
        raise s.error("message", f"DBC {top.values['dbc']} does not match: {exc}") from None
    if message.frame_id != 0 or message.is_extended_frame or message.length != 2:
        raise s.error("message", f"{nmt.message} must be CiA 301's NMT frame: standard ID 0x000, 2 bytes "
                                 f"(the DBC has 0x{message.frame_id:x}, {message.length} bytes)")
    return nmt


def node_id_of(db: cantools.database.can.Database, heartbeat_message: str) -> int:
    """A node's ID from its heartbeat's identifier (0x700 + node ID); ValueError if it is not one."""
    frame_id = message_by_name(db, heartbeat_message).frame_id
    node = frame_id - HEARTBEAT_BASE_ID
    if not 1 <= node <= MAX_NODE_ID:
        raise ValueError(f"heartbeat {heartbeat_message} has ID 0x{frame_id:x}, not 0x700 + a node ID 1-127")
    return node


def node_ids(top: Section, db: cantools.database.can.Database, heartbeats: list[str]) -> dict[str, int]:
    """Each node's ID by its heartbeat message: `[nmt] node_ids` where the config gives them (a
    DBC off CANopen's identifiers), else from the heartbeats' IDs (0x700 + node ID)."""
    nmt = top.section("nmt")
    if "node_ids" not in nmt.values:
        try:
            return {name: node_id_of(db, name) for name in heartbeats}
        except ValueError as exc:
            raise nmt.error("node_ids", f"needed: {exc}") from None
    table = nmt.section("node_ids").only(*heartbeats)
    ids = {name: table.positive(name, int) for name in heartbeats}
    bad = [name for name, n in ids.items() if n > MAX_NODE_ID]
    if bad:
        raise table.error(bad[0], f"must be a node ID 1-{MAX_NODE_ID}, got {ids[bad[0]]}")
    if len(set(ids.values())) != len(ids):
        raise nmt.error("node_ids", f"two nodes share an ID: {ids}")
    return ids
