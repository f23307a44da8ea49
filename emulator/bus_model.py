"""The rig's CAN bus as the emulator models it: every frame of a cycle on one wire, in time.

The physics never sees the transport's own timing (vcan or the lean bus deliver a frame at
once, whatever its length). Here each frame of the machine's bus is placed on a modelled
wire (`canwire.bustiming`: its exact length at the rig's declared bitrate, arbitration by
identifier, one frame at a time), and in lockstep a command takes effect when the machine
would take it:

- the controller's SYNC is queued at its nominal instant k * period;
- every node answers when the SYNC has reached it (the SYNC frame's end);
- the controller sends its commands `controller_compute_s` after the last answer its law
  waits for has ended (the drives' and sensors' PDOs of that cycle);
- a drive takes a command, a synchronous RPDO (CiA 301), at the first SYNC instant after the
  command's frame has ended. When the bus carries the cycle in time that is the next SYNC,
  one period after the SYNC the command answers; a command that ends after it waits one more;
- a node keeps one frame per message waiting: on a bus too slow for its frame set a newer
  frame replaces one that never got the wire, and that one is lost (a lost command never
  takes effect).

Drives act on SYNC at its nominal instants: a CiA 402 drive in a cyclic synchronous mode
locks its cycle to SYNC with a PLL, so a SYNC held back by a frame already on the wire
shows as jitter in the figures, not in the physics. The evaluation (truth) frames are not on the
modelled bus: a real machine has none; they travel on the emulator's transport only. Nor are
the controller's status and heartbeat and a host's requests: they go by the wall clock, which
in lockstep has nothing to do with rig time, and placing them would make a rerun differ; the
emulator's own heartbeats and EMCYs go by rig time and are on it.
"""

from __future__ import annotations

import logging
import math
from collections import Counter, defaultdict
from dataclasses import dataclass
from typing import Any, Callable, Iterable

import can

from canwire.bustiming import BusSpec, BusTimeline, Transmission

log = logging.getLogger("canrig.emulator")

MICROSECOND = 1e-6
FIRST_LATE_KEPT = 10
MAX_BACKLOG = 4096  # realtime: frames noted and not yet placed


@dataclass(frozen=True)
class CycleFrame:
    """A frame of the cyclic set, as the start-time budget counts it."""

    message: str
    length: int
    extended: bool
    fd: bool
    bitrate_switch: bool
    every_n_syncs: int  # CiA 301 transmission type: 1 = every SYNC
    sender: str  # "controller" or "emulator"
    pdo: bool = True  # a command or an answer (not SYNC, not a heartbeat)


@dataclass(frozen=True)
class Budget:
    """What the rig's cyclic frames need of its bus, worst-case stuffing."""

    bus: BusSpec
    period_s: float
    compute_s: float
    load: float  # of the bus, averaged over the transmission types' common period
    busiest_cycle_s: float  # SYNC, the answers, the compute time and the commands of the busiest cycle

    longest_frame_s: float = 0.0  # of the whole set: the most a frame already on the wire can hold a cycle up

    @property
    def fits(self) -> bool:
        return self.load <= 1.0 and self.busiest_cycle_s <= self.period_s

    @property
    def guarantees_next_sync(self) -> bool:
        """Even its busiest cycle, held up by the longest frame on the wire when SYNC came (a
        heartbeat, another's late frame), ends before the next SYNC: every command takes effect
        at the next SYNC and none is lost, whatever the data. (Frames outside the set, an EMCY
        say, are rare; the model checks the guarantee on every frame all the same.)"""
        return self.load < 1.0 and self.busiest_cycle_s + self.longest_frame_s <= self.period_s

    def describe(self) -> str:
        return (f"on {self.bus.describe()} at a {self.period_s * 1e3:g} ms period the cyclic frames load the bus "
                f"{100 * self.load:.1f} % (worst-case stuffing) and the busiest cycle's SYNC, answers, "
                f"{self.compute_s * 1e6:.0f} us of compute and commands take {self.busiest_cycle_s * 1e6:.0f} us; "
                f"the fastest period it fits is {self.fastest_period_s() * 1e3:.3g} ms")

    def fastest_period_s(self) -> float:
        """The shortest period at which both figures fit (the load scales with 1 / period)."""
        return max(self.load * self.period_s, self.busiest_cycle_s)


def cycle_budget(bus: BusSpec, period_s: float, compute_s: float, frames: Iterable[CycleFrame]) -> Budget:
    """The worst case of the cyclic frame set: its average load, and the span of its busiest cycle,
    the one where every transmission type's frames come together (CiA 301 counts them all from the
    same SYNC). Heartbeats count in the load only: of the lowest priority, they wait for an idle bus."""
    frames = list(frames)
    span = 1
    for frame in frames:
        span = math.lcm(span, frame.every_n_syncs)
    wire_s = busiest_s = longest_s = 0.0
    for frame in frames:
        duration = bus.duration_s(bus.worst_case_bits(frame.length, frame.extended, frame.fd, frame.bitrate_switch))
        wire_s += duration * span / frame.every_n_syncs
        longest_s = max(longest_s, duration)
        if frame.pdo or frame.every_n_syncs == 1:  # the PDOs and SYNC
            busiest_s += duration
    return Budget(bus, period_s, compute_s, wire_s / (span * period_s), busiest_s + compute_s, longest_s)


class LockstepBus:
    """One lockstep run's frames on the modelled wire, and when each command takes effect.

    Deferred (when the rig's budget guarantees every command the next SYNC, `Budget.
    guarantees_next_sync`): the caller applies each command at the next SYNC itself, the calls
    are only noted, and `catch_up` plays them out later, after the emulator's answers have gone,
    while the controller computes; so the model costs the loop's path nothing. Played out, each
    command must indeed take effect at the next SYNC: one that does not breaks the guarantee,
    which is counted and logged, never silent."""

    def __init__(self, bus: BusSpec, period_s: float, compute_s: float, deferred: bool = False):
        self.timeline = BusTimeline(bus)
        self.period_s = period_s
        self.compute_s = compute_s
        self.deferred = deferred
        self.stats = BusStats(period_s)
        self.guarantee_broken = 0  # deferred: commands played out later than the next SYNC, or lost
        self._backlog: list[tuple[Callable, tuple]] = []
        self._sync_key: tuple | None = None
        self._answers_release_s = 0.0
        self._commands_release_s = 0.0
        self._waiting_commands: dict[tuple, tuple[Any, float]] = {}  # frame key -> (command, its SYNC's instant)
        self._applied: list[tuple[float, Any]] = []  # commands on the wire, not yet handed out
        self._cycle_sync_t = 0.0
        self._sequence = 0
        self._babblers: dict[str, tuple[can.Message, float]] = {}  # name -> (its frame, when it stops)
        # Frames the transport gets only once the modelled wire has carried them (a babbler's;
        # an answer that did not get the wire before the next SYNC), in wire order.
        self._carried: list[tuple[str, can.Message]] = []
        self._held_back: dict[tuple, can.Message] = {}  # answers waiting on the wire for the transport

    def babble(self, name: str, frame: can.Message, at_s: float, end_s: float) -> None:
        """A babbling node: from at_s to end_s its frame waits again as soon as the last one has
        ended, so it takes every arbitration its identifier wins (frames below it in priority
        get the wire only when it stops) and all the idle time. Not deferred: the commands then
        take effect when the wire has carried them."""
        if self.deferred:
            raise ValueError("a babbling node breaks the next-SYNC guarantee: the model cannot be deferred")
        self._babblers[name] = (frame, end_s)
        self._queue(name, frame, at_s)

    @property
    def babbling(self) -> bool:
        return bool(self._babblers)

    def take_carried(self) -> list[tuple[str, can.Message]]:
        """The frames for the transport that the wire has carried since the last call, in wire
        order, by name: a babbler's, and the answers `place_answers_first` held back."""
        carried, self._carried = self._carried, []
        return carried

    def on_sync(self, frame: can.Message, t_sync: float) -> tuple[bool, list[tuple[float, Any]]]:
        """SYNC at its nominal instant; the wire up to its end. Returns whether it reached the
        nodes, and (apply time, command) for every command that has gone on the wire since the
        last SYNC that did (deferred: always, and none)."""
        if self.deferred:
            self._backlog.append((self._place_sync, (frame, t_sync)))
            return True, []
        return self._place_sync(frame, t_sync)

    def on_answers(self, needed: Iterable[tuple[str, can.Message]], others: Iterable[tuple[str, can.Message]] = ()) -> None:
        """The nodes' answers to the SYNC: `needed` are those the controller's law waits for."""
        self._call(self._place_answers, list(needed), list(others))

    def place_answers_first(self, needed: list[tuple[str, can.Message]]) -> list[tuple[str, can.Message]]:
        """With a babbler: the answers placed before the transport gets them; returns those the
        wire carried before the next SYNC. The others wait on the wire and reach the transport
        from `take_carried` once they have gone, or never, replaced by their node's next ones."""
        held = self._place_answers(needed, [])
        self._held_back.update(held)
        held_frames = {id(frame) for frame in held.values()}
        return [(name, frame) for name, frame in needed if id(frame) not in held_frames]

    def on_command(self, name: str, frame: can.Message, command: Any) -> None:
        """A command from the controller: released with the cycle's commands; it takes effect once
        its frame is on the wire (returned by the next on_sync)."""
        self._call(self._place_command, name, frame, command)

    def on_emulator_frame(self, name: str, frame: can.Message, t: float) -> None:
        """A frame the emulator sends outside the cycle (a heartbeat, an EMCY) at time t."""
        self._call(self._queue, name, frame, t)

    def catch_up(self) -> None:
        """Deferred: play out the noted calls, in order."""
        backlog, self._backlog = self._backlog, []
        for place, args in backlog:
            place(*args)  # the commands it hands out the caller applied at the next SYNC: _note checks

    def _call(self, place: Callable, *args) -> None:
        if self.deferred:
            self._backlog.append((place, args))
        else:
            place(*args)

    def _place_sync(self, frame: can.Message, t_sync: float) -> tuple[bool, list[tuple[float, Any]]]:
        """A SYNC that loses every arbitration for a period from its first chance at the wire (a
        babbler of higher priority holds it) never reaches the nodes: the producer's next SYNC
        replaces it. No cyclic frame outranks SYNC, so without a babbler every SYNC goes. The
        commands that went on the wire meanwhile take effect at the first SYNC that reaches them."""
        self._sync_key = self._queue("SYNC", frame, t_sync)
        give_up_at = max(self.timeline.next_start_s(), t_sync) + self.period_s
        while True:
            if self.timeline.next_start_s() >= give_up_at:
                self.timeline.withdraw(self._sync_key)
                self.stats.lost["SYNC"] += 1
                return False, []
            sent = self._commit_next()
            if sent.key == self._sync_key:
                break
        self._cycle_sync_t = t_sync
        self._answers_release_s = sent.end_s
        self.stats.note_sync(t_sync, sent)
        applied, self._applied = self._applied, []
        return True, [(max(apply_t, t_sync), command) for apply_t, command in applied]

    def _place_answers(self, needed: list[tuple[str, can.Message]],
                       others: list[tuple[str, can.Message]]) -> dict[tuple, can.Message]:
        """Returns the needed answers that could not start before the next SYNC, by key."""
        waiting = {self._queue(name, frame, self._answers_release_s): frame for name, frame in needed}
        for name, frame in others:
            self._queue(name, frame, self._answers_release_s)
        last_end, next_sync = self._answers_release_s, self._cycle_sync_t + self.period_s
        while waiting and self.timeline.next_start_s() < next_sync:
            sent = self._commit_next()
            waiting.pop(sent.key, None)
            last_end = max(last_end, sent.end_s)
        # Answers that cannot start before the next SYNC (frames of higher priority hold the
        # wire) wait there, to go later or be replaced by their node's next ones; the
        # controller's window has closed without them, and its commands go at the next SYNC.
        self._commands_release_s = next_sync if waiting else last_end + self.compute_s
        return waiting

    def _place_command(self, name: str, frame: can.Message, command: Any) -> None:
        # Whatever starts before the commands' release does so whatever they are: put it on the
        # wire first, so that only a frame still waiting then is replaced (lost).
        self._commit_until(self._commands_release_s)
        self._waiting_commands[self._queue(name, frame, self._commands_release_s)] = (command, self._cycle_sync_t)

    def sync_instant_at_or_after(self, t: float) -> float:
        return math.ceil(t / self.period_s - 1e-9) * self.period_s

    def report(self) -> dict:
        """At the run's end: the frames still waiting (the last cycle's commands) go on the wire too."""
        self.catch_up()
        self._babblers = _stopped(self._babblers, self.timeline.free_at_s)
        while self.timeline.pending:
            self._commit_next()
        return {"bus": self.timeline.spec.describe(), "controller_compute_s": self.compute_s,
                "deferred": self.deferred, "guarantee_broken": self.guarantee_broken,
                **self.stats.report(), **self.stats.lockstep_report()}

    def _queue(self, name: str, frame: can.Message, release_s: float) -> tuple:
        self._sequence += 1
        key = (name, self._sequence)
        replaced = self.timeline.queue(key, frame, release_s)
        if replaced is not None:  # its node's newer frame took its place: a command so lost never applies
            self._held_back.pop(replaced, None)  # an answer so lost never reaches the transport
            if self._waiting_commands.pop(replaced, None) is not None and self.deferred:
                self._break_guarantee(f"{replaced[0]} lost on the modelled bus")
            self.stats.lost[replaced[0]] += 1
        return key

    def _commit_next(self) -> Transmission:
        sent = self.timeline.commit_next()
        self._note(sent)
        return sent

    def _commit_until(self, t: float) -> None:
        for sent in self.timeline.commit_until(t):
            self._note(sent)

    def _note(self, sent: Transmission) -> None:
        self.stats.note(sent)
        if sent.key[0] in self._babblers:
            frame, end_s = self._babblers[sent.key[0]]
            self._carried.append((sent.key[0], frame))
            if sent.end_s < end_s:
                self._queue(sent.key[0], frame, sent.end_s)
        elif sent.key in self._held_back:
            self._carried.append((sent.key[0], self._held_back.pop(sent.key)))
        if sent.key in self._waiting_commands:
            command, answered_sync_t = self._waiting_commands.pop(sent.key)
            apply_t = self.sync_instant_at_or_after(sent.end_s)
            self.stats.note_command(sent.key[0], answered_sync_t, apply_t - answered_sync_t)
            self._applied.append((apply_t, command))
            if self.deferred and apply_t > answered_sync_t + self.period_s * (1 + 1e-9):
                self._break_guarantee(f"{sent.key[0]} of the SYNC at {answered_sync_t:.6f} s took effect at {apply_t:.6f} s")

    def _break_guarantee(self, what: str) -> None:
        """Deferred, a command was applied at the next SYNC that the modelled bus would have
        carried later (or lost): the budget's guarantee did not hold. Never expected; said."""
        self.guarantee_broken += 1
        log.error("the bus budget promised every command the next SYNC, but %s", what)


class RealtimeBus:
    """Realtime: the frames the machine's bus would carry, placed on the modelled wire at the
    instants the emulator met them (a received frame on arrival, its own when it sent them). The
    physics is not changed by it (a command acts when the transport delivered it); the figures say
    whether the machine's bus would have carried the loop the transport did. Frames are noted on
    the loop's path (a list append) and placed in idle time (`catch_up`), off the critical path."""

    def __init__(self, bus: BusSpec, period_s: float):
        self.timeline = BusTimeline(bus)
        self.stats = BusStats(period_s)
        self._backlog: list[tuple[str, can.Message, float]] = []
        self._sequence = 0
        self._babblers: dict[str, tuple[can.Message, float]] = {}

    def babble(self, name: str, frame: can.Message, at_s: float, end_s: float) -> None:
        """A babbling node, as on the lockstep model: its frame waits again as each one ends."""
        self._babblers[name] = (frame, end_s)
        self._place(name, frame, at_s)

    def note(self, name: str, frame: can.Message, t: float) -> None:
        self._backlog.append((name, frame, t))
        if len(self._backlog) > MAX_BACKLOG:  # a loop never idle: place the oldest now, memory stays bounded
            self.catch_up(len(self._backlog) - MAX_BACKLOG // 2)

    @property
    def backlog(self) -> int:
        return len(self._backlog)

    def catch_up(self, at_most: int | None = None) -> None:
        """Place the noted frames (the oldest `at_most`), in the order they came."""
        count = len(self._backlog) if at_most is None else min(at_most, len(self._backlog))
        todo, self._backlog = self._backlog[:count], self._backlog[count:]
        for name, frame, t in todo:
            while (start := self.timeline.next_start_s()) is not None and start < t:  # what started before it
                self._note(self.timeline.commit_next())
            self._place(name, frame, t)

    def _place(self, name: str, frame: can.Message, t: float) -> None:
        self._sequence += 1
        replaced = self.timeline.queue((name, self._sequence), frame, t)
        if replaced is not None:
            self.stats.lost[replaced[0]] += 1

    def _note(self, sent: Transmission) -> None:
        self.stats.note(sent)
        babbler = self._babblers.get(sent.key[0])
        if babbler is not None and sent.end_s < babbler[1]:
            self._place(sent.key[0], babbler[0], sent.end_s)

    def report(self) -> dict:
        self.catch_up()
        self._babblers = _stopped(self._babblers, self.timeline.free_at_s)
        while self.timeline.pending:
            self._note(self.timeline.commit_next())
        return {"bus": self.timeline.spec.describe(), "placed_at": "where the emulator met each frame",
                **self.stats.report()}


class BusStats:
    """Per-message latency on the modelled wire (queued to end, to the microsecond) and the
    wire's busy time per cycle, kept as histograms so a daemon's long life costs no memory."""

    def __init__(self, period_s: float):
        self.period_s = period_s
        self.latency_us: dict[str, Counter] = defaultdict(Counter)
        self.load_percent = Counter()  # a cycle's wire time (of the frames that start in it), to 0.1 %
        self._cycle, self._cycle_busy_s = 0, 0.0  # transmissions come in time order
        self._next_cycle_s = self._cycle_start_before(1)
        self.sync_delay_us = Counter()  # a SYNC's start after its nominal instant
        self.command_periods = Counter()  # periods from the SYNC a command answers to its effect
        self.first_late_commands: list[dict] = []  # the first few, to find them in a trace
        self.lost = Counter()  # frames replaced by their node's next one before they got the wire

    def note(self, sent: Transmission) -> None:
        self.latency_us[sent.key[0]][round((sent.end_s - sent.release_s) / MICROSECOND)] += 1
        if sent.start_s >= self._next_cycle_s:  # perhaps in a later cycle: the floor decides
            cycle = math.floor(sent.start_s / self.period_s + 1e-9)
            if cycle > self._cycle:  # the cycle under way is over, and the idle ones between
                self.load_percent[round(1000 * self._cycle_busy_s / self.period_s) / 10] += 1
                self.load_percent[0.0] += cycle - self._cycle - 1
                self._cycle, self._cycle_busy_s = cycle, 0.0
                self._next_cycle_s = self._cycle_start_before(cycle + 1)
        self._cycle_busy_s += sent.end_s - sent.start_s

    def _cycle_start_before(self, cycle: int) -> float:
        """A little before `cycle`'s start: no frame before it can be in that cycle."""
        return (cycle - 1e-6) * self.period_s

    def note_sync(self, t_nominal: float, sent: Transmission) -> None:
        self.sync_delay_us[round((sent.start_s - t_nominal) / MICROSECOND)] += 1

    def note_command(self, name: str, answered_sync_t: float, delay_s: float) -> None:
        periods = round(delay_s / self.period_s)
        self.command_periods[periods] += 1
        if periods > 1 and len(self.first_late_commands) < FIRST_LATE_KEPT:
            self.first_late_commands.append({"message": name, "sync_t_s": answered_sync_t, "periods": periods})

    def report(self) -> dict:
        """The wire's figures, in either pacing."""
        load = self.load_percent.copy()
        load[round(1000 * self._cycle_busy_s / self.period_s) / 10] += 1  # the cycle under way too
        return {
            "latency_us": {name: _summary(h) for name, h in sorted(self.latency_us.items())},
            "load_percent_per_cycle": _summary(load),
            "frames_lost": dict(self.lost),
        }

    def lockstep_report(self) -> dict:
        """SYNC against its nominal instants, and when the commands took effect (lockstep only)."""
        commands = sum(self.command_periods.values())
        late = sum(n for periods, n in self.command_periods.items() if periods > 1)
        return {
            "sync_start_after_nominal_us": _summary(self.sync_delay_us),
            # 1: at the next SYNC, as when the bus carries the cycle in time; more: held back
            "command_effect_after_periods": dict(sorted(self.command_periods.items())),
            "commands_late": late,
            "commands_late_fraction": late / commands if commands else None,
            "first_late_commands": self.first_late_commands,
        }


def _stopped(babblers: dict[str, tuple[can.Message, float]], t: float) -> dict[str, tuple[can.Message, float]]:
    """The babblers as they are when the run ends at t: none babbles on past it."""
    return {name: (frame, min(end_s, t)) for name, (frame, end_s) in babblers.items()}


def _summary(histogram: Counter) -> dict | None:
    """p50 / max / mean / count of a histogram {value: count}."""
    count = sum(histogram.values())
    if not count:
        return None
    ordered = sorted(histogram.items())
    seen, median = 0, ordered[-1][0]
    for value, n in ordered:
        seen += n
        if 2 * seen >= count:
            median = value
            break
    return {"p50": median, "max": ordered[-1][0], "mean": sum(v * n for v, n in ordered) / count, "count": count}
