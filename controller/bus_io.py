"""The controller's view of the bus: roles in, roles out, signals by name through the DBC."""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import Callable

import can

from canwire.bus import SocketDrops, burst, echoes_own_frames
from canwire.codec import COUNTER_ERRORS, BusCodec, Rx, RxError
from canwire.nmt import NmtCommand, NmtState
from controller.config import BusMap

log = logging.getLogger("canrig.controller")



@dataclass
class CycleFeedback:
    """The valid frames one cycle brought, by role."""

    statuswords: dict[str, int] = field(default_factory=dict)
    actuals: dict[str, float] = field(default_factory=dict)  # drives whose map names an actual value
    sensors: dict[str, float] = field(default_factory=dict)
    evaluation: dict[str, float] = field(default_factory=dict)
    emergencies: list[tuple[str, int, int]] = field(default_factory=list)  # every EMCY: (role, code, register)
    first_at: float | None = None  # clock when the cycle's first frame arrived
    complete_at: float | None = None  # clock when every drive and sensor had answered


class HeartbeatConsumer:
    """CiA 301 heartbeat consumer: a drive whose last heartbeat is older than the consumer time
    is lost. Armed per drive by its first heartbeat; nothing here reads a clock (`now` is given)."""

    def __init__(self, consumer_s: float):
        self.consumer_s = consumer_s
        self._seen: dict[str, float] = {}  # role -> when its last heartbeat was noticed
        self._heard: list[str] = []  # heartbeats received since the last look
        self._earliest = math.inf  # when the first armed drive's heartbeat expires

    def heard(self, role: str) -> None:
        self._heard.append(role)

    def expiry(self, now: float) -> float:
        """When the first drive's heartbeat expires (inf while none is armed)."""
        if self._heard:
            for role in self._heard:
                self._seen[role] = now
            self._heard.clear()
            self._earliest = min(self._seen.values()) + self.consumer_s
        return self._earliest

    def expired(self, now: float) -> list[str]:
        """The drives whose heartbeat has not come within the consumer time."""
        if now < self.expiry(now):
            return []
        return [role for role, seen in self._seen.items() if now - seen > self.consumer_s]

    def reset(self) -> None:
        """A reconnect: armed again by each drive's next heartbeat."""
        self._seen.clear()
        self._heard.clear()
        self._earliest = math.inf


class ControllerBus:
    def __init__(self, config: BusMap, bus: can.BusABC, busy_poll_s: float = 0.0):
        self.config = config
        self.bus = bus
        # Poll without blocking for up to this long while a cycle's answers are awaited, then
        # block: an idle vCPU halts, and waking it costs tens of microseconds on the critical
        # path; the price is that CPU time.
        self.busy_poll_s = busy_poll_s
        self.codec = BusCodec(config.db, config.rx_messages(), config.tx_messages(), config.counter_signal,
                              config.crc_signal, config.fault_limits, echoes_own_frames(bus))
        self._route: dict[str, Callable[[CycleFeedback, Rx], None]] = {}
        for role, d in config.drives.items():
            self._route[d.feedback_message] = self._feedback_handler(role, d.statusword_signal, d.actual_signal)
            self._route[d.emcy_message] = self._emcy_handler(role)
            self._route[d.heartbeat_message] = self._heartbeat_handler(role)
        for role, ref in config.sensors.items():
            self._add_route(ref.message, self._value_handler("sensors", role, ref.signal))
        for role, ref in config.evaluation.items():
            self._add_route(ref.message, self._value_handler("evaluation", role, ref.signal))
        self.heartbeats: dict[str, int] = {}  # role -> last NMT state
        self.heartbeat_consumer = HeartbeatConsumer(config.timing.heartbeat_consumer_s)
        self._socket_drops = SocketDrops(bus)
        self._drops_noted = 0
        # Drives answering every n-th SYNC (a TPDO transmission type n > 1): each one's last answer
        # counts for n cycles; `cycle` counts this bus's cycles (end_of_cycle).
        self.cycle = 0
        self._slow_drives = {role: d.tpdo_transmission_type for role, d in config.drives.items()
                             if d.tpdo_transmission_type > 1}
        self._heard_at: dict[str, int] = {}
        # The daemon's supervisory side: requests from a host (valid ones as Rx, rejected ones as
        # the RxError), nodes that announced a boot-up, and what runs after every cycle.
        self.requests: list[Rx | RxError] = []
        self.boot_ups: set[str] = set()
        self._awaiting_boot_up: set[str] = set()  # drives this side reset, until their boot-up
        self.cycle_hooks: list[Callable[[], None]] = []
        self._heartbeat_roles = {config.db.get_message_by_name(d.heartbeat_message).frame_id: (role, d.heartbeat_message)
                                 for role, d in config.drives.items()}
        self._request_id = None
        self._host_messages = {config.supervision.request_message} if config.supervision is not None else set()
        if config.supervision is not None:
            request = config.db.get_message_by_name(config.supervision.request_message)
            self._request_id = (request.frame_id, request.is_extended_frame)
            self._route[request.name] = lambda _feedback, rx: self.requests.append(rx)

    # ---- out -----------------------------------------------------------------------

    def send_sync(self) -> None:
        self._send(self.codec.encode(self.config.sync_message, {}))

    def send_commands(self, commands: dict[str, tuple[int, float]]) -> None:
        """commands: role -> (controlword, setpoint in SI units); encoded first, sent as one burst."""
        frames = []
        for role, (controlword, setpoint) in commands.items():
            d = self.config.drives[role]
            if self.cycle % d.rpdo_transmission_type:
                continue  # an RPDO every n-th SYNC: not this cycle
            signals = {d.controlword_signal: controlword, d.setpoint_signal: setpoint}
            frames.append(self.codec.encode(d.command_message, signals))
        try:
            with burst(self.bus):
                for frame in frames:
                    self._send(frame)
        except can.CanError as exc:  # the batch as a whole
            self.codec.stats.errors["tx_failed"] += len(frames)
            log.warning("send of the commands failed: %s", exc)

    def send_nmt(self, command: NmtCommand, node_id: int) -> None:
        """A CiA 301 NMT command. A reset restarts the nodes' alive counters, so what this side
        knew of them is forgotten (after taking what is queued from before): each node's next
        frame counts as its first, and each drive's boot-up is awaited (_expect_boot_up)."""
        nmt = self.config.nmt
        if command in (NmtCommand.RESET_NODE, NmtCommand.RESET_COMMUNICATION):
            self.drain()
            self.codec.restart(rx=[m for m in self.config.rx_messages() if m not in self._host_messages])
            self._awaiting_boot_up = set(self.config.drives)
        self._send(self.codec.encode(nmt.message, {nmt.command_signal: int(command), nmt.node_signal: node_id}))

    def send_message(self, name: str, signals: dict[str, float]) -> None:
        """Any other message this side sends (the daemon's status and heartbeat)."""
        self._send(self.codec.encode(name, signals))

    def note_socket_drops(self) -> None:
        """Frames the kernel dropped at this side's socket since the last look: counted in the
        frame statistics and logged (they never reached the controller: lost, not late)."""
        total = self._socket_drops.count()
        if total is None or total == self._drops_noted:
            return
        log.warning("the bus socket dropped %d frame(s) before the controller read them (%d in all)",
                    total - self._drops_noted, total)
        self.codec.stats.socket_drops += total - self._drops_noted
        self._drops_noted = total

    def end_of_cycle(self) -> None:
        """After a cycle's commands went out: the supervisory work (status, requests), off the
        critical path from SYNC to the commands."""
        for hook in self.cycle_hooks:
            hook()
        self.cycle += 1

    def _send(self, frame: can.Message) -> None:
        try:
            self.bus.send(frame)
        except can.CanError as exc:
            self.codec.stats.errors["tx_failed"] += 1
            log.warning("send of 0x%x failed: %s", frame.arbitration_id, exc)

    # ---- in ------------------------------------------------------------------------

    def collect(self, deadline: float, clock: Callable[[], float]) -> CycleFeedback:
        """Receive until every drive and sensor has answered, or the clock passes `deadline`.

        A drive answering every n-th SYNC is waited for only when its answer is overdue (more
        than n cycles old): which SYNC it answers is its own count. Its answer travels in the
        burst of the answers that are awaited, so what already arrived is taken too."""
        feedback = CycleFeedback()
        awaited_in = self.is_complete if not self._slow_drives else lambda fb: not self._awaited(fb)
        self._receive_until(feedback, awaited_in, deadline, clock)
        if self.is_complete(feedback):
            feedback.complete_at = clock()
        if self._slow_drives:
            while (frame := self.bus.recv(timeout=0)) is not None:
                self.receive(frame, feedback)
        return feedback

    def _awaited(self, feedback: CycleFeedback) -> list[str]:
        """The roles `collect` still waits for (a slow drive never heard is not waited for)."""
        return [r for r in self.missing(feedback) if r not in self._slow_drives or r in self._heard_at]

    def collect_evaluation(self, feedback: CycleFeedback, deadline: float, clock: Callable[[], float]) -> None:
        """After the commands went out: wait for this cycle's evaluation frames too."""
        self._receive_until(feedback, self._has_evaluation, deadline, clock)

    def _receive_until(
        self,
        feedback: CycleFeedback,
        done: Callable[[CycleFeedback], bool],
        deadline: float,
        clock: Callable[[], float],
    ) -> None:
        poll_until = clock() + self.busy_poll_s
        while not done(feedback):
            now = clock()
            remaining = deadline - now
            if remaining <= 0:
                return
            # A drive's heartbeat expiring ends the wait too (a dead node: lockstep's timeout is
            # long), once nothing is queued: heartbeats may wait unread after a pause.
            expiry = self.heartbeat_consumer.expiry(now)
            frame = self.bus.recv(timeout=0.0 if now < poll_until else min(remaining, max(expiry - now, 0.0)))
            if frame is not None:
                self.receive(frame, feedback)
                if feedback.first_at is None and (feedback.statuswords or feedback.sensors):
                    feedback.first_at = clock()  # a drive's or sensor's answer, not any frame
            elif now >= expiry:
                return

    def _has_evaluation(self, feedback: CycleFeedback) -> bool:
        return len(feedback.evaluation) == len(self.config.evaluation)

    def drain(self) -> CycleFeedback:
        """Everything already waiting in the receive queue, without blocking."""
        pending = CycleFeedback()
        while (frame := self.bus.recv(timeout=0)) is not None:
            self.receive(frame, pending)
        return pending

    def receive(self, frame: can.Message, feedback: CycleFeedback) -> None:
        if self._awaiting_boot_up and frame.arbitration_id in self._heartbeat_roles:
            self._expect_boot_up(frame)
        decoded = self.codec.decode(frame)
        if isinstance(decoded, RxError):
            log.debug("rejected frame 0x%x: %s", frame.arbitration_id, decoded.value)
            self._on_rejected(frame, decoded)
        elif decoded is not None:
            self._route[decoded.name](feedback, decoded)

    def is_complete(self, feedback: CycleFeedback) -> bool:
        if not self._slow_drives:  # every drive answers every SYNC: counting is enough (once per frame)
            return len(feedback.statuswords) == len(self.config.drives) and len(feedback.sensors) == len(
                self.config.sensors
            )
        return not self.missing(feedback)

    def missing(self, feedback: CycleFeedback) -> list[str]:
        """The drive and sensor roles this cycle lacks: a drive that answers every n-th SYNC
        only once its last answer is more than n cycles old."""
        missing = [r for r in self.config.drives if r not in feedback.statuswords and not self._heard_lately(r)]
        return missing + [r for r in self.config.sensors if r not in feedback.sensors]

    def _heard_lately(self, role: str) -> bool:
        period = self._slow_drives.get(role)
        return period is not None and role in self._heard_at and self.cycle - self._heard_at[role] <= period

    def _on_rejected(self, frame: can.Message, error: RxError) -> None:
        if (frame.arbitration_id, frame.is_extended_id) == self._request_id:
            self.requests.append(error)
        elif error in COUNTER_ERRORS and frame.arbitration_id in self._heartbeat_roles:
            # A restarted node's boot-up heartbeat restarts its alive counter, so the sequence
            # check rejects it; its CRC and range passed (the sequence is checked last), so its
            # NMT state can be read: boot-up (0) means the drive came back after a reset.
            role, name = self._heartbeat_roles[frame.arbitration_id]
            if self._nmt_state_of(name, frame) == NmtState.BOOT_UP:
                self._booted(role)

    def _expect_boot_up(self, frame: can.Message) -> None:
        """After this side's NMT reset: a drive's boot-up is awaited, so its restarted counter
        is taken as the first of its new life, before the E2E check (a heartbeat of its last
        life still under way when it reset would otherwise make the boot-up a stale counter)."""
        role, name = self._heartbeat_roles[frame.arbitration_id]
        if role in self._awaiting_boot_up and self._nmt_state_of(name, frame) == NmtState.BOOT_UP:
            self._awaiting_boot_up.discard(role)
            self._booted(role)

    def _nmt_state_of(self, heartbeat: str, frame: can.Message) -> int:
        signals = self.config.db.get_message_by_name(heartbeat).decode(bytes(frame.data), decode_choices=False)
        return int(signals[self.config.nmt_state_signal])

    def _booted(self, role: str) -> None:
        """A drive announced its boot-up: its alive counters started again, so what came before
        (a frame of its last life still under way when it reset) no longer counts."""
        self.boot_ups.add(role)
        d = self.config.drives[role]
        self.codec.restart(rx=[d.feedback_message, d.emcy_message, d.heartbeat_message])

    # ---- routing -------------------------------------------------------------------

    def _add_route(self, message: str, handler: Callable[[CycleFeedback, Rx], None]) -> None:
        """A message with a handler already (an encoder in its drive's frame) gets both."""
        first = self._route.get(message)
        if first is None:
            self._route[message] = handler
            return

        def both(feedback: CycleFeedback, rx: Rx) -> None:
            first(feedback, rx)
            handler(feedback, rx)

        self._route[message] = both

    def _feedback_handler(self, role: str, statusword: str, actual: str | None) -> Callable[[CycleFeedback, Rx], None]:
        def handle(feedback: CycleFeedback, rx: Rx) -> None:
            feedback.statuswords[role] = int(rx.signals[statusword])
            if actual is not None:
                feedback.actuals[role] = float(rx.signals[actual])
            self._heard_at[role] = self.cycle

        return handle

    def _value_handler(self, kind: str, role: str, signal: str) -> Callable[[CycleFeedback, Rx], None]:
        def handle(feedback: CycleFeedback, rx: Rx) -> None:
            getattr(feedback, kind)[role] = float(rx.signals[signal])

        return handle

    def _emcy_handler(self, role: str) -> Callable[[CycleFeedback, Rx], None]:
        code, register = self.config.emcy_code_signal, self.config.emcy_register_signal

        def handle(feedback: CycleFeedback, rx: Rx) -> None:
            error_code = int(rx.signals[code])
            feedback.emergencies.append((role, error_code, int(rx.signals[register])))
            if error_code == 0:  # CiA 301 "error reset / no error": the end of an emergency, not one
                log.info("EMCY from %s: error reset", role)
            else:
                log.warning("EMCY from %s: code 0x%04x register 0x%02x", role, error_code, rx.signals[register])

        return handle

    def _heartbeat_handler(self, role: str) -> Callable[[CycleFeedback, Rx], None]:
        def handle(_feedback: CycleFeedback, rx: Rx) -> None:
            self.heartbeats[role] = int(rx.signals[self.config.nmt_state_signal])
            self.heartbeat_consumer.heard(role)
            if self.heartbeats[role] == NmtState.BOOT_UP:
                self._booted(role)

        return handle
