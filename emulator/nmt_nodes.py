"""The emulated nodes' CiA 301 NMT states: which node each message belongs to, which nodes an
NMT command addresses, and what each node's state lets it exchange.

A node is its heartbeat: a drive, and the sensors that share its heartbeat (its encoder); a
sensor with a heartbeat of its own is a node by itself. The emulator's evaluation frames (the
truth) belong to no node. Nodes are self-starting: after a boot-up they are operational at
once, as many drives can be set up to be, so a master that never sends NMT still runs them.
"""

from __future__ import annotations

from canwire.nmt import ALL_NODES, EMCY_STATES, PDO_STATES, NmtState
from emulator.config import EmulatorConfig

STATE_AFTER_BOOT_UP = NmtState.OPERATIONAL  # self-starting


def node_of_message(config: EmulatorConfig) -> dict[str, str]:
    """Each message of a node (its drives' command, feedback and EMCY, its sensors', its
    heartbeat) -> the node's heartbeat."""
    node_of: dict[str, str] = {}
    for d in config.drives:
        for message in (d.command_message, d.feedback_message, d.emcy_message, d.heartbeat_message):
            node_of[message] = d.heartbeat_message
    for s in config.sensors:
        node_of[s.message] = node_of[s.heartbeat_message] = s.heartbeat_message
    return node_of


def node_of_device(config: EmulatorConfig) -> dict[str, str]:
    """Each drive and sensor (by name) -> the heartbeat of the node it is on."""
    return {**{d.name: d.heartbeat_message for d in config.drives}, **{s.name: s.heartbeat_message for s in config.sensors}}


class NodeStates:
    def __init__(self, config: EmulatorConfig):
        self._heartbeats = config.heartbeat_messages()
        self._node_ids = config.node_ids  # heartbeat -> node ID (empty without an [nmt] table)
        self._node_of_message = node_of_message(config)
        self._drives_of = {hb: [d.name for d in config.drives if d.heartbeat_message == hb] for hb in self._heartbeats}
        self.state: dict[str, NmtState] = {}
        self.boot_up(self._heartbeats)

    @property
    def all(self) -> list[str]:
        return list(self._heartbeats)

    def addressed(self, node_id: int) -> list[str]:
        """The nodes (heartbeat messages) an NMT command to `node_id` addresses: all for node 0."""
        if node_id == ALL_NODES:
            return self.all
        return [hb for hb, n in self._node_ids.items() if n == node_id]

    def boot_up(self, nodes: list[str]) -> None:
        for node in nodes:
            self.state[node] = STATE_AFTER_BOOT_UP

    def enter(self, nodes: list[str], state: NmtState) -> None:
        for node in nodes:
            self.state[node] = state

    def messages_of(self, nodes: list[str]) -> list[str]:
        return [m for m, node in self._node_of_message.items() if node in nodes]

    def drives_of(self, nodes: list[str]) -> list[str]:
        return [drive for node in nodes for drive in self._drives_of[node]]

    def exchanges_pdos(self, node: str) -> bool:
        """A node's PDOs (its answers to SYNC, its commands) travel only while it is operational."""
        return self.state[node] in PDO_STATES

    def may_send_emcy(self, node: str) -> bool:
        return self.state[node] in EMCY_STATES

    def report(self) -> dict[str, str]:
        return {node: state.name for node, state in self.state.items()}
