"""The emulator daemon's loop: bus frames in, rig advanced, feedback frames out.

Node I/O only: decoded commands are handed to the rig with their apply time, and at each
SYNC the rig is advanced, sampled, and every node answers. Two pacings, the same frames:
- realtime: rig time is the wall clock since start; a command applies on arrival, or with
  `realtime_commands = "at_next_sync"` (a CiA 402 cyclic synchronous mode) at the next SYNC;
- lockstep: each SYNC advances exactly one period and every frame is placed on the rig's
  modelled bus (emulator/bus_model.py): a command applies at the first SYNC after its frame
  has ended on that bus (or, with `command_delay_s`, a fixed delay after its SYNC, for delay
  experiments), so a run is deterministic.

Answer first, integrate in idle time: a SYNC's answer needs the plant at the SYNC's instant,
and most of the period's physics can be done before the SYNC comes, as long as no input can
change in between. Inputs change only when a command applies, so after each answer and each
command the plant is integrated ahead to the `_safe_horizon`: the earliest instant a command
not yet received could apply (lockstep: the SYNC's time plus the command delay; once every
drive's command is in, or when the delay is a whole period or more, the next SYNC's time), or
in realtime, once every drive's command is in (or, with synchronous commands, at once), a
little before the next SYNC is due. This is
exact: the same ticks with the same inputs, only computed earlier. A realtime SYNC that comes
before the plant's time (after a late one) is sampled at the plant's time and counted.
"""

from __future__ import annotations

import heapq
import itertools
import logging
import time
from collections import Counter
from typing import Callable

import can

from canwire.bus import SocketDrops, burst, echoes_own_frames
from canwire.bustiming import arbitration_key
from canwire.codec import COUNTER_ERRORS, BusCodec, Rx, RxError
from canwire.nmt import ALL_NODES, NmtCommand, NmtState
from canwire.gc_quiet import quiet_gc
from canwire.stats import distribution
from canwire.pacing import Pacing
from emulator.bus_model import LockstepBus, RealtimeBus
from emulator.config import DriveConfig, EmulatorConfig
from emulator.drives.cia402 import EMCY_HEARTBEAT_LOST, EMCY_ID_COLLISION, Emergency
from emulator.faults import Fault, FaultPlayer, babble_frame, babbler_name
from emulator.nmt_nodes import NodeStates
from emulator.rig import PlantSample
from emulator.rigs import RIGS

log = logging.getLogger("canrig.emulator")

# Realtime: integrate ahead to this fraction of a period after a SYNC, and only when that SYNC
# came about one period after the previous one (a late SYNC may be followed by an early one).
REALTIME_AHEAD_FRACTION = 0.7
REALTIME_ON_TIME_TOLERANCE = 0.2  # of a period, either way
# Realtime: the modelled bus places its backlog only when no frame is due for this long (the
# cycle's commands in, the next SYNC further off), this many frames at a time (about 5 us each
# here), so that the work stays in idle time.
MODEL_IN_IDLE_TIME_S = 300e-6
MODEL_FRAMES_AT_A_TIME = 16
BUS_FAULTS_KEPT = 20  # bus faults described in the report (all are counted)


class EmulatorService:
    def __init__(
        self,
        config: EmulatorConfig,
        bus: can.BusABC,
        pacing: Pacing,
        clock: Callable[[], float] = time.monotonic,
        command_delay_s: float | None = None,
        integrate_ahead: bool = True,
        busy_poll_s: float = 0.0,
        wire_timing: bool = False,
        faults: list[Fault] | None = None,
    ):
        self.config = config
        self.faults = FaultPlayer(faults, config) if faults else None  # injected faults (emulator/faults.py)
        self._delayed: list[tuple[float, int, can.Message]] = []  # frames a delay fault holds: (due, order, frame)
        self._delayed_order = itertools.count()
        self.bus = bus
        self.pacing = pacing
        self.clock = clock
        self.codec = BusCodec(config.db, config.rx_messages(), config.tx_messages(), config.counter_signal,
                              config.crc_signal, config.fault_limits, echoes_own_frames(bus))
        # Lockstep: each command applies a fixed delay after its SYNC (the command_delay_s given,
        # or one period where the rig's budget guarantees every command the next SYNC: the model
        # is then played out after the answers, off the loop's path), or, None, when the modelled
        # bus has carried it.
        # A babbling node holds the wire: commands then take effect when the model has carried them.
        self._babblers = {babbler_name(f): f for f in self.faults.babblers} if self.faults is not None else {}
        babbling = bool(self._babblers)
        guaranteed = command_delay_s is None and config.bus_budget().guarantees_next_sync and not babbling
        self.fixed_command_delay_s = config.period_s if guaranteed else command_delay_s
        self._model_deferred = guaranteed
        self._drive_of_command = {d.command_message: d for d in config.drives}
        # Drives commanded at every SYNC: once all of these are in, no command of this cycle is due
        # (a controller sends a cycle's commands as one burst, those of its slower drives among them).
        self._every_sync_drives = {d.name for d in config.drives if d.rpdo_transmission_type == 1}
        self._counts_layouts = {(n.message, n.signal): self._counts_layout(n.message, n.signal)
                                for n in (*config.sensors, *config.truth)}
        self._sensors_in = {d.name: config.sensors_in(d) for d in config.drives}  # encoders in their drive's frame
        shared = {s.name for sensors in self._sensors_in.values() for s in sensors}
        self._own_frame_sensors = [s for s in config.sensors if s.name not in shared]
        self.command_delays_s: list[float] = []  # realtime: SYNC -> command arrival
        self.integrate_ahead = integrate_ahead  # off only to show that it changes no result
        self.busy_poll_s = busy_poll_s  # poll, not block, this long where a frame is due (costs CPU)
        # Realtime: hold each answer until its modelled end on the rig's bus (costs a busy-wait).
        self.wire_timing = wire_timing and pacing is Pacing.REALTIME
        self._last_frame_at = -float("inf")
        self.synchronous_commands = pacing is Pacing.REALTIME and config.realtime_commands == "at_next_sync"
        self.timing = LinkTiming()
        self._loop_at: float | None = None  # clock when the loop last came back from its receive
        self.bus_faults: list[str] = []  # the first BUS_FAULTS_KEPT bus faults (a second producer), in order
        self.bus_fault_count = 0
        self._socket_drops = SocketDrops(bus)
        self._loop_gap_s = 0.0  # realtime: the loop's absence just before this pass (_note_loop_gap)
        self._started_at = clock()
        self.power_ups: list[dict] = []  # the machine's start and each NMT reset of every node, with its plant state
        self.nmt_commands: Counter = Counter()  # NMT commands taken, by name
        self.commands_not_operational = 0  # RPDOs to a node that was not operational: not taken
        self._master_heard_at: float | None = None  # the NMT master's last heartbeat (None: not armed)
        # The NMT messages this emulator takes (None: the rig has none): the command, the master's heartbeat
        self._nmt_message = config.nmt.message if config.nmt else None
        self._master_heartbeat = config.nmt.master_heartbeat if config.nmt else None
        master = self._master_heartbeat and self.codec.message(self._master_heartbeat)
        self._master_heartbeat_id = (master.frame_id, master.is_extended_frame) if master else None
        self.master_heartbeat_losses = 0
        self._power_up("start")

    def _power_up(self, cause: str) -> None:
        """The emulated machine as at power-on: the plant in its initial state, every drive
        booting, every node's alive counters from 0, rig time from 0 (and the lockstep bus model
        anew). At start, and at an NMT reset node to every node: a controller's way to bring the
        rig to a known state, so that a run does not start from where the last one left it."""
        config, pacing = self.config, self.pacing
        self.rig = RIGS[config.rig].rig_class(config)
        self.nodes = NodeStates(config)
        if self.faults is not None:
            self.faults.restart()
            for event in self.faults.plant_events():
                self.rig.schedule_plant_event(*event)
        self.codec.restart(tx=config.tx_messages(), rx=config.rx_messages())
        self.modelled_bus = (LockstepBus(config.bus, config.period_s, config.controller_compute_s, deferred=self._model_deferred)
                             if pacing is Pacing.LOCKSTEP else None)
        self.observed_bus = RealtimeBus(config.bus, config.period_s) if pacing is Pacing.REALTIME else None
        for model in (m for m in (self.modelled_bus, self.observed_bus) if m is not None):  # the babblers on the wire
            for name, fault in self._babblers.items():
                model.babble(name, babble_frame(fault, config.bus.fd), fault.at_s, fault.end_s)
        self._model_codec = (BusCodec(config.db, [], config.heartbeat_messages(), config.counter_signal, config.crc_signal)
                             if self.modelled_bus is not None else None)
        self._t0 = self.clock()
        self._last_sync_t: float | None = None
        self._last_sync_wall: float | None = None
        self._next_heartbeat_t = config.heartbeat_period_s  # the boot-up message is the first (CiA 301)
        self._next_modelled_heartbeat_t = 0.0  # lockstep: the model's heartbeats, the boot-up first
        self.sync_count = 0
        self._held_commands: dict[str, tuple[str, int, float]] = {}  # drive -> its latest command
        self._commanded_since_sync: set[str] = set()
        self._integrate_ahead_ok = False  # realtime: the last SYNC came on time
        self._delayed.clear()  # frames a delay fault held are lost with the power
        self.power_ups.append({"cause": cause, "at_s": self._t0 - self._started_at,
                               "plant_state": self.rig.sample().values})

    # ---- the loop ------------------------------------------------------------------

    def run(self, should_stop: Callable[[], bool]) -> None:
        self._send_heartbeats(0.0, self.nodes.all, boot_up=True)
        self._heartbeat_if_due()  # lockstep: the model's boot-up, before any SYNC
        with quiet_gc() as quiet:  # no collector pause inside a cycle; young objects in idle time
            while not should_stop():
                if self.observed_bus is not None and self.observed_bus.backlog and self._idle_for(MODEL_IN_IDLE_TIME_S):
                    self.observed_bus.catch_up(MODEL_FRAMES_AT_A_TIME)
                asked_s = self._recv_timeout()
                frame = self.bus.recv(timeout=asked_s)
                self._note_loop_gap(asked_s)
                if frame is not None:
                    self._last_frame_at = self.clock()
                    self.handle(frame)
                if self.pacing is Pacing.REALTIME:
                    self._advance(self._wall_t())
                    if self._delayed:
                        self._send_delayed_frames()
                    if self._babblers:
                        self._babble_if_due()
                self._advance(self._safe_horizon())
                self._heartbeat_if_due()
                quiet.collect_if_due()

    def handle(self, frame: can.Message) -> None:
        """One received frame; bad frames are counted by the codec and go no further."""
        if self.observed_bus is not None:  # every frame of the machine's bus, the controller's status too
            self.observed_bus.note(self.codec.name_of(frame), frame, self._wall_t())
        decoded = self.codec.decode(frame)
        if isinstance(decoded, RxError):
            log.debug("rejected frame 0x%x: %s", frame.arbitration_id, decoded.value)
            if self.codec.bus_fault is not None:
                self._on_bus_fault(self.codec.bus_fault)
            elif decoded in COUNTER_ERRORS and (frame.arbitration_id, frame.is_extended_id) == self._master_heartbeat_id:
                self._on_master_heartbeat(frame)  # a new master's first ones: their counters restarted
            return
        if decoded is None:
            return
        if decoded.name == self.config.sync_message:
            self._on_sync(frame)
        elif decoded.name == self._nmt_message:
            self._on_nmt(decoded)
        elif decoded.name == self._master_heartbeat:
            self._on_master_heartbeat(frame)
        else:
            self._on_command(decoded, frame)

    def _on_bus_fault(self, fault: str) -> None:
        """A second producer on the bus: commands and answers can no longer be trusted, so every
        drive faults (CiA 402 fault reaction, EMCY "CAN-ID collision"), and the fault is logged
        and reported. Watched anew afterwards: a producer still there faults them again."""
        log.error("bus fault: %s; every drive faults (EMCY 0x%04x)", fault, EMCY_ID_COLLISION.error_code)
        self.bus_fault_count += 1
        if len(self.bus_faults) < BUS_FAULTS_KEPT:
            self.bus_faults.append(fault)
        for drive in self.rig.drives.values():
            drive.fault(EMCY_ID_COLLISION)
        self.codec.monitor.clear()

    # ---- NMT ------------------------------------------------------------------------

    def _on_nmt(self, rx: Rx) -> None:
        """A CiA 301 NMT command: start, stop or pre-operational set the addressed nodes' state;
        a reset node to every node is the machine's power cycle (_power_up); a reset of some
        nodes restarts those nodes (their drives' state machines too: reset node) and their
        alive counters, the plant untouched. Each reset node sends its boot-up."""
        nmt = self.config.nmt
        try:
            command = NmtCommand(int(rx.signals[nmt.command_signal]))
        except ValueError:  # a valid frame, no command CiA 301 defines: taken, nothing done
            self.nmt_commands["unknown"] += 1
            return
        node_id = int(rx.signals[nmt.node_signal])
        nodes = self.nodes.addressed(node_id)
        if not nodes:
            return  # a command for a node this emulator does not play
        self.nmt_commands[command.name.lower()] += 1
        log.info("NMT %s to %s", command.name.lower(), "every node" if node_id == ALL_NODES else f"node {node_id}")
        if command is NmtCommand.RESET_NODE and node_id == ALL_NODES:
            self._power_up(f"nmt {command.name.lower()}")
        elif command in (NmtCommand.RESET_NODE, NmtCommand.RESET_COMMUNICATION):
            self._restart_nodes(nodes, reboot_drives=command is NmtCommand.RESET_NODE)
        else:
            self.nodes.enter(nodes, {NmtCommand.START: NmtState.OPERATIONAL, NmtCommand.STOP: NmtState.STOPPED,
                                     NmtCommand.ENTER_PRE_OPERATIONAL: NmtState.PRE_OPERATIONAL}[command])
            return
        self._send_heartbeats(self._last_sync_t or 0.0, nodes, boot_up=True)

    def _restart_nodes(self, nodes: list[str], reboot_drives: bool) -> None:
        messages = set(self.nodes.messages_of(nodes))
        self.codec.restart(tx=[m for m in self.config.tx_messages() if m in messages],
                           rx=[m for m in self.config.rx_messages() if m in messages])
        if reboot_drives:
            for drive in self.nodes.drives_of(nodes):
                self.rig.reboot_drive(drive)
                self._held_commands.pop(drive, None)
        self.nodes.boot_up(nodes)

    def _on_master_heartbeat(self, frame: can.Message) -> None:
        """CiA 301 heartbeat consumer of the NMT master (the controller): armed by its first
        heartbeat, disarmed by one that says it stopped (a controller's orderly exit). A new
        master's first heartbeats count too, though E2E rejects their restarted counters."""
        message = self.codec.message(self._master_heartbeat)
        state = int(message.decode(bytes(frame.data), decode_choices=False)[self.config.nmt_state_signal])
        self._master_heard_at = None if state == NmtState.STOPPED else self.clock()
        if state == NmtState.BOOT_UP:  # a new master: its counter starts again, what came before no longer counts
            self.codec.restart(rx=[message.name])

    def _master_lost_if_silent(self) -> None:
        """The master's heartbeat overdue: every drive's heartbeat-error reaction (a fault, EMCY
        0x8130), as a drive whose master died does, in both pacings: a lockstep plant, whose time
        stands still without SYNC, would otherwise hold its last commands for ever. Armed again
        by the master's next heartbeat."""
        if self._master_heard_at is None or self.clock() - self._master_heard_at <= self.config.nmt.master_consumer_s:
            return
        log.error("no heartbeat from the NMT master (%s) within %g s: every drive faults (EMCY 0x%04x)",
                  self.config.nmt.master_heartbeat, self.config.nmt.master_consumer_s, EMCY_HEARTBEAT_LOST.error_code)
        self._master_heard_at = None
        self.master_heartbeat_losses += 1
        for name in self.rig.drives:
            self.rig.fault_drive(name, EMCY_HEARTBEAT_LOST)
        self._advance(self.rig.t)  # their EMCYs now: no SYNC may come to carry them

    # ---- SYNC and commands ---------------------------------------------------------

    def _on_sync(self, frame: can.Message) -> None:
        received = self.clock()
        self.sync_count += 1
        if self.pacing is Pacing.LOCKSTEP:
            t = self.sync_count * self.config.period_s
        else:
            t = self._wall_t()
            self._note_realtime_sync(t)
        self._last_sync_t = t
        self._commanded_since_sync.clear()
        if self.rig.tick > self.rig.ticks_at(t):  # realtime only: integrated ahead past an early SYNC
            self.timing.early_syncs += 1
        self.timing.ticks_at_sync += max(self.rig.ticks_at(t) - self.rig.tick, 0)
        self._apply_held_commands(t)
        if self.faults is not None:
            self._send_delayed_frames()
            for drive, emergency in self.faults.drive_faults_due(t):
                log.warning("injected fault: drive %s faults (EMCY 0x%04x)", drive, emergency.error_code)
                self.rig.fault_drive(drive, emergency)
        on_the_wire = True  # lockstep: did the SYNC reach the machine's nodes (a babbler may hold the wire)
        if self.modelled_bus is not None:
            on_the_wire, applied = self.modelled_bus.on_sync(frame, t)
            for apply_t, command in applied:
                if command is not None:
                    self.rig.schedule_command(apply_t, *command)
            self._send_carried_frames()
        self._advance(t)
        if on_the_wire:
            self._publish(self.rig.sample(), received)
        if self.faults is not None:
            for _ in range(self.faults.error_frames_due(self.sync_count, t)):
                self._put_on_bus(can.Message(arbitration_id=0, is_error_frame=True, is_extended_id=False, data=bytes(8)))

    def _note_realtime_sync(self, t: float) -> None:
        period = self.config.period_s
        interval = None if self._last_sync_wall is None else t - self._last_sync_wall
        self._integrate_ahead_ok = interval is not None and abs(interval - period) <= REALTIME_ON_TIME_TOLERANCE * period
        self._last_sync_wall = t

    def _on_command(self, rx: Rx, frame: can.Message) -> None:
        drive = self._drive_of_command[rx.name]
        if not self.nodes.exchanges_pdos(drive.heartbeat_message):
            self.commands_not_operational += 1  # CiA 301: a node takes PDOs only when operational
            return
        if self.faults is not None and not self.faults.takes_commands(drive.name, self._fault_clock()):
            return  # its node is off the bus (an injected bus-off)
        command = (drive.name, int(rx.signals[drive.controlword_signal]), rx.signals[drive.setpoint_signal])
        self._commanded_since_sync.add(drive.name)
        if self.modelled_bus is not None:
            delay = self.fixed_command_delay_s
            if delay is not None:  # the model only reports
                self.rig.schedule_command((self._last_sync_t or 0.0) + delay, *command)
            self.modelled_bus.on_command(rx.name, frame, command if delay is None else None)
            return
        t_arrival = self._wall_t()
        if self._last_sync_wall is not None:
            self.command_delays_s.append(t_arrival - self._last_sync_wall)
        if self.synchronous_commands:
            self._held_commands[drive.name] = command  # the latest one counts, as in an RPDO buffer
        else:
            self.rig.schedule_command(t_arrival, *command)

    def _apply_held_commands(self, t_sync: float) -> None:
        """At a realtime SYNC: the setpoints that came since the previous SYNC take effect now."""
        for command in self._held_commands.values():
            self.rig.schedule_command(t_sync, *command)
        self._held_commands.clear()

    def _safe_horizon(self) -> float:
        """How far the plant may be integrated now with nothing that can still change its inputs."""
        if self._last_sync_t is None or not self.integrate_ahead:
            return self.rig.t
        period = self.config.period_s
        all_commanded = self._every_sync_drives <= self._commanded_since_sync
        if self.pacing is Pacing.LOCKSTEP:
            # A command on the modelled bus takes effect at a SYNC, the next one at the earliest.
            delay = self.fixed_command_delay_s
            if all_commanded or delay is None or delay >= period:
                return self._last_sync_t + period
            return self._last_sync_t + delay
        # Synchronous commands wait for the next SYNC: nothing can change the inputs before it.
        if (all_commanded or self.synchronous_commands) and self._integrate_ahead_ok:
            return self._last_sync_t + REALTIME_AHEAD_FRACTION * period
        return self.rig.t

    def _advance(self, t: float) -> None:
        for drive_name, emergency in self.rig.advance_to(t):
            drive = next(d for d in self.config.drives if d.name == drive_name)
            if not self.nodes.may_send_emcy(drive.heartbeat_message):
                continue
            log.warning("%s: EMCY 0x%04x (%s)%s", drive_name, emergency.error_code, self.rig.drives[drive_name].state.name,
                        f"; this emulator's loop was away {self._loop_gap_s * 1e3:.1f} ms before"
                        if self.pacing is Pacing.REALTIME else "")
            self._send_emcy(drive.emcy_message, emergency)
            # The status PDO is also event-driven (CiA 301 transmission type 254/255), so a fault
            # shows on the bus even when no SYNC comes any more (a dead SYNC producer).
            if self.nodes.exchanges_pdos(drive.heartbeat_message):
                self._transmit(self._drive_feedback_frame(drive))

    # ---- frames out ----------------------------------------------------------------

    def _publish(self, sample: PlantSample, received: float) -> None:
        """Every node's answer to one SYNC as one burst: first the drives and sensors the control
        law waits for, then the evaluation frames (the truth). One burst, not two: on the lean
        bus one datagram, so the controller wakes once per SYNC, not twice (a wake-up is the
        dearest item of a cycle on a VM), for the price of encoding the truth first."""
        values = self._reported(sample)
        sends = self.nodes.exchanges_pdos
        # (message, frame): what the machine's bus carries, the answers the law waits for
        answers = [(s.message, self._counts_frame(s.message, s.signal, values[s.quantity])) for s in self._own_frame_sensors
                   if sends(s.heartbeat_message)]
        answers += [(d.feedback_message, self._drive_feedback_frame(d, values)) for d in self.config.drives
                    if self.sync_count % d.tpdo_transmission_type == 0 and sends(d.heartbeat_message)]  # a TPDO every n-th SYNC
        truth = [self._counts_frame(t.message, t.signal, sample.values[t.quantity]) for t in self.config.truth]
        if self.modelled_bus is not None and self.modelled_bus.babbling:  # only what the wire carried in time
            answers = self.modelled_bus.place_answers_first(answers)
        first = self.clock()
        if self.wire_timing:
            self._send_at_wire_times([frame for _, frame in answers], truth, received)
        else:
            self._send_burst([frame for _, frame in answers] + truth)
        self.timing.note(first - received, self.clock() - first)
        if self.observed_bus is not None:
            for name, frame in answers:
                self.observed_bus.note(name, frame, first - self._t0)
        if self.modelled_bus is not None and not self.modelled_bus.babbling:  # after the burst: the controller is busy with it meanwhile
            self.modelled_bus.on_answers(answers)
            self.modelled_bus.catch_up()

    def _send_burst(self, frames: list[can.Message]) -> None:
        try:
            with burst(self.bus):
                for frame in frames:
                    self._transmit(frame)
        except can.CanError as exc:  # the batch as a whole: count its frames, keep running
            self.codec.stats.errors["tx_failed"] += len(frames)
            log.warning("send of a burst of %d frames failed: %s", len(frames), exc)

    def _send_at_wire_times(self, answers: list[can.Message], truth: list[can.Message], sync_received: float) -> None:
        """Each answer when the machine's bus would have carried it: in arbitration order, back to
        back from the SYNC's arrival (the SYNC has ended on the wire when a node has it), each held
        until its modelled end (a busy-wait: a sleep is too coarse for tens of microseconds). The
        evaluation frames, which the machine has not, go last and at once."""
        ends = sync_received
        for frame in sorted(answers, key=lambda f: arbitration_key(f.arbitration_id, f.is_extended_id)):
            ends += self.config.bus.wire_s(frame)
            while self.clock() < ends:
                pass
            self._transmit(frame)
        self._send_burst(truth)

    def _reported(self, sample: PlantSample) -> dict[str, float]:
        """What the sensors report of a sample, not what the plant is (the truth frames)."""
        if self.faults is None:
            return sample.values
        return {**sample.values, **{s.quantity: self.faults.sensor_value(s.name, sample.values[s.quantity], sample.t)
                                    for s in self.config.sensors}}

    def _drive_feedback_frame(self, drive_config: DriveConfig, values: dict[str, float] | None = None) -> can.Message:
        """Statusword and actual value, and the readings of the sensors in this frame (its drive's
        encoder, one frame per node): of `values`, or of the plant now."""
        drive = self.rig.drives[drive_config.name]
        signals = {drive_config.statusword_signal: drive.statusword(),
                   drive_config.actual_signal: self.rig.drive_actual(drive_config.name)}
        sensors = self._sensors_in[drive_config.name]
        if sensors:
            values = self._reported(self.rig.sample()) if values is None else values
            for s in sensors:  # whole counts, as in a frame of its own (their DBC factor's multiples)
                scale, low, high = self._counts_layouts[s.message, s.signal]
                signals[s.signal] = min(max(round(values[s.quantity] / scale), low), high) * scale
        return self.codec.encode(drive_config.feedback_message, signals)

    def _counts_frame(self, message: str, signal: str, value: float) -> can.Message:
        """A position as integer counts of the signal's DBC factor, clamped to its range."""
        scale, low, high = self._counts_layouts[message, signal]
        return self.codec.encode(message, {signal: min(max(round(value / scale), low), high)}, raw=True)

    def _counts_layout(self, message: str, signal: str) -> tuple[float, int, int]:
        """The signal's factor and its range in counts."""
        sig = self.codec.message(message).get_signal_by_name(signal)
        return sig.scale, round(sig.minimum / sig.scale), round(sig.maximum / sig.scale)

    def _send(self, message: str, signals: dict, t_due: float, modelled: bool = True) -> None:
        """An acyclic frame, due at rig time `t_due` (where the modelled bus queues it, unless
        `modelled` is False: a lockstep heartbeat, which the model places itself)."""
        frame = self.codec.encode(message, signals)
        self._transmit(frame)
        if self.modelled_bus is not None and modelled:
            self.modelled_bus.on_emulator_frame(message, frame, t_due)
        if self.observed_bus is not None:
            self.observed_bus.note(message, frame, self._wall_t())

    def _transmit(self, frame: can.Message) -> None:
        if self.faults is not None:
            now = self._fault_clock()
            name = self.codec.name_of(frame)
            frame = self.faults.frame_out(name, frame, now)
            if frame is None:
                return
            delay = self.faults.delay_of(name, now)
            if delay > 0.0:
                heapq.heappush(self._delayed, (now + delay, next(self._delayed_order), frame))
                return
        self._put_on_bus(frame)

    def _put_on_bus(self, frame: can.Message) -> None:
        try:
            self.bus.send(frame)
        except can.CanError as exc:  # a full queue or a bus-off: count, keep running
            self.codec.stats.errors["tx_failed"] += 1
            log.warning("send of 0x%x failed: %s", frame.arbitration_id, exc)

    def _fault_clock(self) -> float:
        """The time a frame fault goes by: lockstep, the last SYNC's (a held frame goes out at
        the first SYNC at or after its time); realtime, the wall clock's rig time."""
        return (self._last_sync_t or 0.0) if self.pacing is Pacing.LOCKSTEP else self._wall_t()

    def _send_delayed_frames(self) -> None:
        """The frames a delay fault held whose time has come, in the order of their times."""
        now = self._fault_clock()
        while self._delayed and self._delayed[0][0] <= now:
            self._put_on_bus(heapq.heappop(self._delayed)[2])

    def _send_carried_frames(self) -> None:
        """Lockstep: the frames the modelled wire carried since the last SYNC that the transport
        gets only then: a babbler's, and answers it held back (sent late: the controller has
        closed their cycle)."""
        carried = self.modelled_bus.take_carried()
        for name, _ in carried:
            if name in self._babblers:
                self._babblers[name].hits += 1
        if carried:
            self._send_burst([frame for _, frame in carried])

    def _babble_if_due(self) -> None:
        """Realtime: each babbling node's frames on the transport, one per frame time of the
        rig's bus (the realtime model places the babbler itself)."""
        for fault, frames in self.faults.babble_due(self._wall_t(), self._babble_wire_s):
            self._send_burst([babble_frame(fault, self.config.bus.fd)] * frames)

    def _babble_wire_s(self, fault: Fault) -> float:
        return self.config.bus.wire_s(babble_frame(fault, self.config.bus.fd))

    def _send_emcy(self, message: str, emergency: Emergency) -> None:
        """EMCY: error code and register; the manufacturer-specific bytes stay zero."""
        signals = {s.name: 0 for s in self.codec.message(message).signals}
        signals[self.config.emcy_code_signal] = emergency.error_code
        signals[self.config.emcy_register_signal] = emergency.error_register
        self._send(message, signals, self._last_sync_t or 0.0)  # a drive faults at its update, at a SYNC

    def _heartbeat_if_due(self) -> None:
        """CiA 301 heartbeat producer: on a fixed grid of the wall clock in both pacings (after a
        stall, from now on: no burst), so that a consumer sees a live node, even a lockstep one
        between jobs, and a dead one within its consumer time. The lockstep model carries them on
        the rig time's grid instead, as the machine's bus would (_model_heartbeats_if_due)."""
        t = self._wall_t()
        if t >= self._next_heartbeat_t:
            due = self._next_heartbeat_t
            self._next_heartbeat_t = max(due + self.config.heartbeat_period_s, t)
            self._send_heartbeats(due, self.nodes.all)
            self._note_socket_drops()
        if self.modelled_bus is not None:
            self._model_heartbeats_if_due()
        if self._master_heartbeat is not None:
            self._master_lost_if_silent()

    def _note_socket_drops(self) -> None:
        """Frames the kernel dropped at the emulator's socket since the last look (each heartbeat
        period): counted and logged. In lockstep a lost SYNC or command makes the run no longer
        the exact one, so there it is an error, and the emulator's exit status says so."""
        total = self._socket_drops.count()
        if total is None or total == self.codec.stats.socket_drops:
            return
        lost = total - self.codec.stats.socket_drops
        self.codec.stats.socket_drops = total
        if self.pacing is Pacing.LOCKSTEP:
            log.error("the bus socket dropped %d frame(s) before the emulator read them: this lockstep run is "
                      "no longer exact (%d in all)", lost, total)
        else:
            log.warning("the bus socket dropped %d frame(s) before the emulator read them (%d in all)", lost, total)

    @property
    def run_failed(self) -> bool:
        """A run whose results cannot be trusted: a bus fault, or frames lost in lockstep."""
        return self.bus_fault_count > 0 or (self.pacing is Pacing.LOCKSTEP and self.codec.stats.socket_drops > 0)

    def _send_heartbeats(self, t_due: float, names: list[str], boot_up: bool = False) -> None:
        """The nodes' heartbeats, each with its NMT state (or the boot-up message), as one burst
        (on the lean bus one datagram, not one per node: a receiver busy elsewhere, a controller
        writing a report, has its queue filled slower)."""
        lockstep = self.modelled_bus is not None
        try:
            with burst(self.bus):
                for name in names:
                    state = NmtState.BOOT_UP if boot_up else self.nodes.state[name]
                    self._send(name, {self.config.nmt_state_signal: int(state)}, t_due, modelled=not lockstep)
        except can.CanError as exc:  # the batch as a whole: count its frames, keep running
            self.codec.stats.errors["tx_failed"] += len(names)
            log.warning("send of the heartbeats failed: %s", exc)

    def _model_heartbeats_if_due(self) -> None:
        """Lockstep: every node's heartbeat on the modelled bus each heartbeat period of rig time
        (the boot-up at 0), encoded by a codec of the model's own so that its counters, hence its
        bits, do not depend on the wall clock's heartbeats: the model's report stays deterministic."""
        while self.rig.t >= self._next_modelled_heartbeat_t:
            due = self._next_modelled_heartbeat_t
            for name in self.config.heartbeat_messages():
                state = NmtState.BOOT_UP if due == 0.0 else self.nodes.state[name]
                frame = self._model_codec.encode(name, {self.config.nmt_state_signal: int(state)})
                self.modelled_bus.on_emulator_frame(name, frame, due)
            self._next_modelled_heartbeat_t = due + self.config.heartbeat_period_s

    # ---- time ----------------------------------------------------------------------

    def _wall_t(self) -> float:
        return self.clock() - self._t0

    def _recv_timeout(self) -> float:
        """How long the next receive may block. Busy-polling (busy_poll_s > 0) does not block
        where a frame is due soon: an idle vCPU halts, and waking it costs tens of microseconds
        on the critical path. Realtime: from busy_poll_s before the next SYNC is due until it
        comes, and after it for up to busy_poll_s until every drive's command is in; lockstep:
        for busy_poll_s after the last frame, as the next one follows at once."""
        if self.pacing is not Pacing.REALTIME:
            polling = self.busy_poll_s > 0 and self.clock() - self._last_frame_at < self.busy_poll_s
            return 0.0 if polling else 0.05
        timeout = self.config.period_s  # wake at least once a period: the watchdog and heartbeats run
        if self.busy_poll_s > 0 and self._last_sync_wall is not None:
            now = self._wall_t()
            awaiting_commands = not self._every_sync_drives <= self._commanded_since_sync
            if awaiting_commands and now - self._last_sync_wall < self.busy_poll_s:
                return 0.0  # the commands follow the answers within the controller's compute
            until_poll = self._last_sync_wall + self.config.period_s - self.busy_poll_s - now
            timeout = min(max(until_poll, 0.0), self.config.period_s)
        if self._delayed:  # a frame a delay fault holds is due
            timeout = min(timeout, max(self._delayed[0][0] - self._wall_t(), 0.0))
        return timeout

    def _note_loop_gap(self, asked_s: float) -> None:
        """Realtime: how long this process went without running its loop beyond the wait it
        asked for (its work plus the time the host did not schedule it). A drive's watchdog
        trips on a gap as on a silent controller, so the report tells the two apart."""
        now = self.clock()
        if self.pacing is Pacing.REALTIME and self._loop_at is not None:
            self._loop_gap_s = now - self._loop_at - asked_s
            self.timing.longest_loop_gap_s = max(self.timing.longest_loop_gap_s or 0.0, self._loop_gap_s)
        self._loop_at = now

    def _idle_for(self, span_s: float) -> bool:
        """Realtime: no frame is due for `span_s` (this cycle's commands are in, the next SYNC
        is further off), so work done now delays nothing on the loop's path."""
        if self._last_sync_wall is None or not self._every_sync_drives <= self._commanded_since_sync:
            return False
        return self._last_sync_wall + self.config.period_s - self._wall_t() >= span_s

    # ---- report --------------------------------------------------------------------

    def report(self) -> dict:
        self._note_socket_drops()
        report = {
            "pacing": self.pacing.value,
            "sync_count": self.sync_count,
            "simulated_time_s": self.rig.t,
            "frames": self.codec.stats.as_dict(),
            "drive_states": {n: d.state.name for n, d in self.rig.drives.items()},
            "bus_faults": self.bus_faults,
            "bus_fault_count": self.bus_fault_count,
            "nmt": {"node_states": self.nodes.report(), "commands": dict(self.nmt_commands),
                    "commands_not_operational": self.commands_not_operational,
                    "master_heartbeat_losses": self.master_heartbeat_losses},
            # counts and rig time above are since the last power-up; the machine's start is the first
            "power_ups": self.power_ups,
            "faults": [] if self.faults is None else self.faults.report(),
            "links": self.timing.report(),
        }
        model = self.modelled_bus or self.observed_bus
        report["bus_model"] = model.report()
        if self.command_delays_s:
            report["command_delay_after_sync_s"] = distribution(self.command_delays_s)
        return report


class LinkTiming:
    """The emulator's links of a cycle's critical path, on its own clock: SYNC received to its
    first answer sent (what it computes before answering), and the answers' burst."""

    def __init__(self) -> None:
        self.sync_to_first_answer_s: list[float] = []
        self.burst_s: list[float] = []
        self.early_syncs = 0  # realtime SYNCs that found the plant integrated past them
        self.ticks_at_sync = 0  # physics ticks left to integrate when a SYNC came: on the critical path
        self.longest_loop_gap_s: float | None = None  # realtime: the loop's longest absence beyond its asked wait

    def note(self, to_first: float, burst: float) -> None:
        self.sync_to_first_answer_s.append(to_first)
        self.burst_s.append(burst)

    def report(self) -> dict:
        report: dict = {"early_syncs": self.early_syncs, "ticks_integrated_at_sync": self.ticks_at_sync}
        if self.longest_loop_gap_s is not None:
            report["longest_loop_gap_s"] = self.longest_loop_gap_s
        if self.burst_s:
            report["sync_to_first_answer_s"] = distribution(self.sync_to_first_answer_s)
            report["burst_s"] = distribution(self.burst_s)
        return report
