"""The controller's one scheduler: SYNC starts each cycle, on absolute deadlines.

A cycle is: wait for the deadline (realtime only), send SYNC, collect the drives' and
sensors' answers, compute, send the commands. A one-shot run (`run`) goes through four phases:
connect (every node answers a SYNC), enable (CiA 402 sequence), closed loop (the scenario),
disable. The controller daemon (controller/daemon.py) uses the same phases one by one: connect
and enable once (and again after a lost emulator), then a closed loop per job (`run_job`) and
holding cycles (`hold`) between jobs. Time inside the laws is the cycle count times the period,
in both pacings.
"""

from __future__ import annotations

import enum
import logging
import math
import time
from dataclasses import dataclass, field
from typing import Callable, Protocol

from canwire.nmt import ALL_NODES, NmtCommand
from canwire.pacing import Pacing
from controller.bus_io import ControllerBus, CycleFeedback
from controller.config import BusMap
from controller.drive_master import (
    CW_DISABLE_VOLTAGE,
    CW_ENABLE_OPERATION,
    DriveStatus,
    controlword_towards_disabled,
    controlword_towards_enabled,
    drive_status,
    is_disabled,
)

log = logging.getLogger("canrig.controller")

NAN = float("nan")
MISSES_KEPT = 50  # realtime deadline misses kept with their links in the results


class Outcome(enum.Enum):
    COMPLETED = "completed"
    STOPPED = "stopped"  # SIGINT/SIGTERM: drives disabled, results written
    NO_ANSWER = "no_answer"  # some node never answered SYNC at start
    ENABLE_FAILED = "enable_failed"
    FEEDBACK_LOST = "feedback_lost"  # stale feedback beyond the configured hold
    DRIVE_FAULT = "drive_fault"
    BUS_FAULT = "bus_fault"  # a second producer on the bus (canwire/busfault.py)


class Law(Protocol):
    def reset(self) -> None: ...

    def update(self, t: float, references: dict[str, float], measurements: dict[str, float]) -> dict[str, float]: ...


class Reference(Protocol):
    def __call__(self, t: float) -> dict[str, float]: ...


@dataclass
class Trace:
    """One row per closed-loop cycle; NaN where a value did not arrive."""

    t: list[float] = field(default_factory=list)
    references: dict[str, list[float]] = field(default_factory=dict)
    measured: dict[str, list[float]] = field(default_factory=dict)
    true: dict[str, list[float]] = field(default_factory=dict)
    commands: dict[str, list[float]] = field(default_factory=dict)
    # The drives' actual values (where the bus map names them) from the cycle's feedback: the
    # setpoint each drive was applying at the SYNC, so row k + 1 holds what became of row k's command.
    actuals: dict[str, list[float]] = field(default_factory=dict)
    fresh: list[bool] = field(default_factory=list)

    def append(self, t: float, refs: dict, measured: dict, true: dict, commands: dict, fresh: bool,
               actuals: dict | None = None) -> None:
        self.t.append(t)
        self.fresh.append(fresh)
        for store, values in ((self.references, refs), (self.measured, measured), (self.true, true),
                              (self.actuals, actuals or {})):
            for key, value in values.items():
                store.setdefault(key, []).append(value)
        for key, value in commands.items():
            self.commands.setdefault(key, []).append(value)

    def record_late(self, measured: dict[str, float], actuals: dict[str, float]) -> int:
        """Answers to the last row's SYNC that came after its window (the law went without them;
        the row stays not fresh): recorded in that row for the analysis, where the row before has
        that value, so that the frame cannot answer an older SYNC (a node answers in order).
        Returns how many."""
        recorded = 0
        for store, values in ((self.measured, measured), (self.actuals, actuals)):
            for key, value in values.items():
                column = store.get(key)
                if column is not None and len(column) >= 2 and math.isnan(column[-1]) and not math.isnan(column[-2]):
                    column[-1] = value
                    recorded += 1
        return recorded

    def last_t(self, period_s: float) -> float:
        """The last row's time (a realtime run that skipped slots has fewer rows than periods);
        a period before the start for an empty trace."""
        return self.t[-1] if self.t else -period_s


@dataclass
class CycleTiming:
    """Wall-clock facts of each cycle, for the results' cycle-time statistics."""

    sync_lateness_s: list[float] = field(default_factory=list)  # SYNC sent - deadline (realtime)
    cycle_busy_s: list[float] = field(default_factory=list)  # commands sent - cycle start
    deadline_misses: int = 0  # commands went out after the next cycle's deadline
    started: float = 0.0  # clock at the first closed-loop cycle
    incomplete_feedback: int = 0
    skipped_slots: int = 0  # realtime: SYNC slots dropped because the loop ran late
    late_frames: int = 0  # feedback that arrived after its cycle's window (lockstep: its timeout)
    late_frames_recorded: int = 0  # of their values, those the trace has at their SYNC's row
    # The controller's links of the critical path, per complete cycle: SYNC sent to the first
    # answer received, first answer to the last one the law needs, that one to the commands sent.
    sync_to_first_feedback_s: list[float] = field(default_factory=list)
    feedback_burst_s: list[float] = field(default_factory=list)
    feedback_to_commands_s: list[float] = field(default_factory=list)
    # Realtime: misses whose SYNC went out more than half a period late (the process was not
    # running at its deadline), and the first MISSES_KEPT misses with their links.
    late_start_misses: int = 0
    missed_cycles: list[dict] = field(default_factory=list)
    wall_s: float = 0.0
    cycles: int = 0


@dataclass
class RunResult:
    outcome: Outcome
    reason: str
    trace: Trace
    timing: CycleTiming
    emergencies: list[tuple[str, int, int]]
    total_cycles: int


class ControlLoop:
    def __init__(
        self,
        config: BusMap,
        bus: ControllerBus,
        law: Law,
        reference: Reference,
        pacing: Pacing,
        should_stop: Callable[[], bool] = lambda: False,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
        progress: Callable[[float, float], None] | None = None,
    ):
        self.config = config
        self.bus = bus
        self.law = law
        self.reference = reference
        self.pacing = pacing
        self.should_stop = should_stop
        self.clock = clock
        self.sleep = sleep
        self.progress = progress  # called (t, duration) after each closed-loop cycle, for long runs
        self.period = config.timing.period_s
        self.trace = Trace()
        self.timing = CycleTiming()
        self.emergencies: list[tuple[str, int, int]] = []
        self._statuses = {role: DriveStatus.UNKNOWN for role in config.drives}
        self._controlwords = {role: 0 for role in config.drives}
        self.total_cycles = 0  # every SYNC of the run, all phases (for the bus load)
        self._k = 0  # slots of the absolute deadline grid since the loop started
        self._t0 = 0.0
        self._controlled_setpoints: dict[str, float] = {}  # the last closed-loop setpoints sent
        self._recording = False  # in a closed loop: its trace takes the last cycle's late answers
        self._actual_roles = [role for role, d in config.drives.items() if d.actual_signal]  # traced actual values
        self.last_feedback = CycleFeedback()  # the latest cycle's (for a hold at the current position)

    def restart_clock(self) -> None:
        """A new absolute deadline grid from now (a daemon after a pause without SYNC)."""
        self._t0, self._k = self.clock(), 0

    # ---- phases --------------------------------------------------------------------

    def run(self) -> RunResult:
        self._t0 = self.clock()
        outcome, reason = self.connect()  # from the state the rig is in: the daemon resets it at its connect
        if outcome is None:
            outcome, reason = self.enable()
        closed_loop_timing = CycleTiming()  # the statistics describe the closed loop only
        if outcome is None:
            self.timing = closed_loop_timing = CycleTiming(started=self.clock())
            outcome, reason = self._closed_loop()
            closed_loop_timing.wall_s = self.clock() - closed_loop_timing.started
            self.timing = CycleTiming()
        self.shut_down(outcome)
        log.info("run %s: %s", outcome.value, reason)
        return RunResult(outcome, reason, self.trace, closed_loop_timing, self.emergencies, self.total_cycles)

    def run_job(self, law: Law, reference: Reference, duration_s: float) -> RunResult:
        """One closed loop of `duration_s` from the state the drives are in (connected and
        enabled): a daemon's job. Its own trace, timing and emergencies; no disable after it."""
        self.law, self.reference, self.trace, self.emergencies = law, reference, Trace(), []
        cycles_before = self.total_cycles
        self.timing = timing = CycleTiming(started=self.clock())
        outcome, reason = self._closed_loop(duration_s)
        timing.wall_s = self.clock() - timing.started
        self.timing = CycleTiming()
        log.info("job %s: %s", outcome.value, reason)
        return RunResult(outcome, reason, self.trace, timing, self.emergencies, self.total_cycles - cycles_before)

    def hold(
        self, law: Law, reference: Reference, keep_going: Callable[[], bool], t_after: float = -1.0
    ) -> tuple[Outcome | None, str]:
        """Cycles of `law` at a constant `reference` while `keep_going()`: the rig held between a
        daemon's jobs (realtime pacing). Not traced. Law time goes on from `t_after` (the last
        instant the law saw: a job's law holds on without a reset). (None, "") when keep_going
        ended it, else why holding stopped (feedback lost, a drive fault)."""
        held = {role: 0.0 for role in self.config.drives}
        held.update(self._controlled_setpoints)
        stale, i = 0, 1
        self.hold_t = t_after  # the law time the hold reached (a later hold goes on from it)
        while keep_going():
            t = t_after + i * self.period
            feedback = self._cycle(lambda fb: self._commands_of(law, reference, t, fb, held))
            i += 1
            stale = 0 if self.bus.is_complete(feedback) else stale + 1
            self.hold_t = t
            outcome = self._lost_or_faulted(stale, feedback)
            if outcome is not None:
                return outcome
        return None, ""

    def shut_down(self, outcome: Outcome, give_up_when_silent: bool = False) -> None:
        """The end of a run: walk the drives to disabled, or, with feedback lost (their states
        unknown), remove voltage at once rather than step down. `give_up_when_silent`: a cycle
        without any drive's answer (the emulator stopped with us) removes voltage at once
        instead of waiting out the whole enable timeout (a daemon stopping)."""
        if outcome is Outcome.FEEDBACK_LOST:
            self._disable(self.config.timing.stale_feedback_cycles, wait_s=self.period, blind=True)
        elif outcome is not Outcome.NO_ANSWER:
            self._disable(self.config.timing.enable_timeout_cycles, give_up_when_silent=give_up_when_silent)

    def reset_nodes(self) -> None:
        """NMT reset node to every node, then NMT start: the rig as at power-on (an emulator's
        plant in its initial state, not where a last run left it). The connect that follows
        finds the nodes booted: a node handles frames in their order, so the reset comes before
        its first SYNC; which nodes announced their boot-up is `bus.boot_ups`."""
        self.bus.boot_ups.clear()
        self.bus.send_nmt(NmtCommand.RESET_NODE, ALL_NODES)
        self.bus.send_nmt(NmtCommand.START, ALL_NODES)  # nodes that do not start on their own

    def connect(self, report: Callable[[list[str], list[str]], None] | None = None) -> tuple[Outcome | None, str]:
        """SYNC until every node answers. `report(answering, missing)` is called about once a
        second while some are missing (progress for the user), with the roles of each."""
        # Realtime: a SYNC every slot (at least 50 ms apart) until all answer. Lockstep: each
        # SYNC waits the whole feedback timeout, so that on a slow machine a first answer that
        # takes long is not mistaken for the answer to the next SYNC.
        self.bus.heartbeat_consumer.reset()  # armed again by each drive's first heartbeat
        wait_s = max(self.period, 0.05) if self.pacing is Pacing.REALTIME else self.config.timing.lockstep_feedback_timeout_s
        cycles = max(1, round(self.config.timing.startup_timeout_s / wait_s))
        next_report = self.clock() + 1.0
        for _ in range(cycles):
            if self.should_stop():
                return Outcome.STOPPED, "stop requested while connecting"
            feedback = self._cycle(self._idle_commands, wait_s=wait_s)
            if self.bus.is_complete(feedback):
                log.info("all nodes answer SYNC; heartbeats: %s", self.bus.heartbeats)
                return None, ""
            if report is not None and self.clock() >= next_report:
                next_report = self.clock() + 1.0
                missing = self._missing(feedback)
                report([r for r in [*self.config.drives, *self.config.sensors] if r not in missing], missing)
        missing = self._missing(feedback)
        return Outcome.NO_ANSWER, f"no answer to SYNC from {', '.join(missing)} within {self.config.timing.startup_timeout_s} s"

    def enable(self) -> tuple[Outcome | None, str]:
        for _ in range(self.config.timing.enable_timeout_cycles):
            if self.should_stop():
                return Outcome.STOPPED, "stop requested while enabling"
            self._cycle(self._enable_commands)
            if all(s is DriveStatus.OPERATION_ENABLED for s in self._statuses.values()):
                log.info("all drives operation enabled")
                return None, ""
        return Outcome.ENABLE_FAILED, f"drives not enabled: {self._status_text()}"

    def _closed_loop(self, duration_s: float | None = None) -> tuple[Outcome, str]:
        self.law.reset()
        duration_s = self.config.scenario.duration_s if duration_s is None else duration_s
        self._recording = True
        try:
            return self._closed_loop_cycles(duration_s)
        finally:
            self._recording = False

    def _closed_loop_cycles(self, duration_s: float) -> tuple[Outcome, str]:
        """A cycle's time is its slot's on the deadline grid: in realtime a slot the loop was too
        late for is skipped, and the plant's time went on (the reference follows it, and the
        trace has no row for the slot); in lockstep slot and cycle are one."""
        n_slots = round(duration_s / self.period)
        held: dict[str, float] = {role: 0.0 for role in self.config.drives}
        first_slot, stale, cycles, slot = self._k, 0, 0, 0
        while self._k - first_slot < n_slots:
            if self.should_stop():
                return Outcome.STOPPED, "stop requested during the scenario"

            def commands(fb: CycleFeedback) -> dict[str, tuple[int, float]]:
                nonlocal slot
                slot = self._k - first_slot  # the slot this cycle's SYNC went out in
                return self._closed_loop_commands(slot * self.period, fb, held)

            feedback = self._cycle(commands)
            cycles += 1
            t = slot * self.period
            complete = self.bus.is_complete(feedback)
            self._record(t, feedback, held, complete)
            stale = 0 if complete else stale + 1
            outcome = self._lost_or_faulted(stale, feedback)
            if outcome is not None:
                return outcome
            if self.progress is not None:
                self.progress(t, duration_s)
        skipped = self._k - first_slot - cycles
        return Outcome.COMPLETED, f"{cycles} closed-loop cycles" + (f" ({skipped} slots skipped)" if skipped else "")

    def _lost_or_faulted(self, stale: int, feedback: CycleFeedback) -> tuple[Outcome, str] | None:
        if self.bus.codec.bus_fault is not None:
            return Outcome.BUS_FAULT, self.bus.codec.bus_fault
        silent = self.bus.heartbeat_consumer.expired(self.clock())
        if silent:
            return Outcome.FEEDBACK_LOST, (f"no heartbeat from {', '.join(silent)} within the consumer time "
                                           f"({self.config.timing.heartbeat_consumer_s:g} s): the node is gone")
        if stale >= self.config.timing.stale_feedback_cycles:
            return Outcome.FEEDBACK_LOST, f"no valid feedback from {', '.join(self._missing(feedback))} for {stale} cycles"
        faulted = [r for r, s in self._statuses.items() if s in (DriveStatus.FAULT, DriveStatus.FAULT_REACTION_ACTIVE)]
        if faulted:
            return Outcome.DRIVE_FAULT, f"drive fault on {', '.join(faulted)}"
        # A drive that left OPERATION_ENABLED on its own (a restarted drive answers
        # switch-on-disabled) no longer follows the commands.
        dropped = [r for r, s in self._statuses.items() if s is not DriveStatus.OPERATION_ENABLED]
        if dropped:
            return Outcome.DRIVE_FAULT, f"drive left operation enabled: {', '.join(f'{r}={self._statuses[r].value}' for r in dropped)}"
        return None

    def _disable(self, max_cycles: int, wait_s: float | None = None, blind: bool = False,
                 give_up_when_silent: bool = False) -> None:
        """Zero setpoints and walk the drives to disabled; bounded, as the drives may be gone."""
        commands = self._disable_voltage_commands if blind else self._disable_commands
        for _ in range(max_cycles):
            feedback = self._cycle(commands, wait_s)
            if all(is_disabled(s) for s in self._statuses.values()):
                log.info("all drives disabled")
                return
            if give_up_when_silent and set(self.config.drives) <= set(self.bus.missing(feedback)):
                self._cycle(self._disable_voltage_commands, wait_s=self.period)
                log.warning("no drive answers: voltage removed without confirmation")
                return
        log.warning("drives did not confirm disable: %s", self._status_text())

    # ---- commands per phase --------------------------------------------------------

    def _idle_commands(self, _feedback: CycleFeedback) -> dict[str, tuple[int, float]]:
        return {}

    def _enable_commands(self, _feedback: CycleFeedback) -> dict[str, tuple[int, float]]:
        return {
            role: (controlword_towards_enabled(status, self._controlwords[role]), 0.0)
            for role, status in self._statuses.items()
        }

    def _disable_commands(self, _feedback: CycleFeedback) -> dict[str, tuple[int, float]]:
        return {role: (controlword_towards_disabled(status), 0.0) for role, status in self._statuses.items()}

    def _disable_voltage_commands(self, _feedback: CycleFeedback) -> dict[str, tuple[int, float]]:
        return {role: (CW_DISABLE_VOLTAGE, 0.0) for role in self._statuses}

    def _closed_loop_commands(
        self, t: float, feedback: CycleFeedback, held: dict[str, float]
    ) -> dict[str, tuple[int, float]]:
        return self._commands_of(self.law, self.reference, t, feedback, held)

    def _commands_of(
        self, law: Law, reference: Reference, t: float, feedback: CycleFeedback, held: dict[str, float]
    ) -> dict[str, tuple[int, float]]:
        if self.bus.is_complete(feedback):
            held.update(law.update(t, reference(t), feedback.sensors))
        # else: hold the last command (stale feedback never reaches the law)
        self._controlled_setpoints = held
        return {role: (CW_ENABLE_OPERATION, value) for role, value in held.items()}

    def _record(self, t: float, feedback: CycleFeedback, held: dict[str, float], fresh: bool) -> None:
        measured = {role: feedback.sensors.get(role, NAN) for role in self.config.sensors}
        true = {role: feedback.evaluation.get(role, NAN) for role in self.config.evaluation}
        actuals = {role: feedback.actuals.get(role, NAN) for role in self._actual_roles}
        self.trace.append(t, self.reference(t), measured, true, dict(held), fresh, actuals)

    # ---- one cycle -----------------------------------------------------------------

    def _cycle(
        self,
        commands_for: Callable[[CycleFeedback], dict[str, tuple[int, float]]],
        wait_s: float | None = None,
    ) -> CycleFeedback:
        if self.pacing is Pacing.REALTIME:
            deadline = self._next_deadline()
            self._sleep_until(deadline)
        self._discard_late_frames()
        start = self.clock()
        self.bus.send_sync()
        if self.pacing is Pacing.REALTIME:
            self.timing.sync_lateness_s.append(start - deadline)
            # from the SYNC actually sent, but never into the next slot
            window = wait_s or self.config.timing.feedback_window * self.period
            collect_until = min(start + window, deadline + max(window, 0.95 * self.period))
        else:
            collect_until = start + (wait_s or self.config.timing.lockstep_feedback_timeout_s)
        feedback = self.bus.collect(collect_until, self.clock)
        if not self.bus.is_complete(feedback):
            self.timing.incomplete_feedback += 1
            log.debug("slot %d: no answer in time from %s", self._k, ", ".join(self._missing(feedback)))
        self._note_feedback(feedback)
        commands = commands_for(feedback)
        self.bus.send_commands(commands)
        for role, (controlword, _) in commands.items():
            self._controlwords[role] = controlword
        end = self.clock()
        self._note_links(start, feedback, end)
        self.bus.collect_evaluation(feedback, collect_until, self.clock)
        self.last_feedback = feedback
        self.bus.end_of_cycle()
        self.timing.cycle_busy_s.append(end - start)
        if self.pacing is Pacing.REALTIME and end > deadline + self.period:
            self._note_miss(deadline, start, feedback, end)
        self.timing.cycles += 1
        self.total_cycles += 1
        self._k += 1
        return feedback

    def _note_links(self, start: float, feedback: CycleFeedback, end: float) -> None:
        if feedback.first_at is None or feedback.complete_at is None:
            return  # an incomplete cycle has no critical path to speak of
        self.timing.sync_to_first_feedback_s.append(feedback.first_at - start)
        self.timing.feedback_burst_s.append(feedback.complete_at - feedback.first_at)
        self.timing.feedback_to_commands_s.append(end - feedback.complete_at)

    def _note_miss(self, deadline: float, start: float, feedback: CycleFeedback, end: float) -> None:
        """A cycle whose commands went out after the next SYNC was due, kept with its links
        (the first few: a run with many misses has one cause to find, not thousands)."""
        self.timing.deadline_misses += 1
        self.timing.late_start_misses += start - deadline > 0.5 * self.period
        if len(self.timing.missed_cycles) >= MISSES_KEPT:
            return
        first, complete = feedback.first_at, feedback.complete_at
        self.timing.missed_cycles.append({
            "cycle": self.timing.cycles, "sync_lateness_s": start - deadline, "busy_s": end - start,
            "sync_to_first_feedback_s": None if first is None else first - start,
            "feedback_burst_s": None if first is None or complete is None else complete - first,
            "feedback_to_commands_s": None if complete is None else end - complete,
        })

    def _next_deadline(self) -> float:
        """The next slot on the absolute grid; slots already past are skipped, not crammed in."""
        late_slots = int((self.clock() - self._t0) / self.period) - self._k
        if late_slots > 0:
            self.timing.skipped_slots += late_slots
            self._k += late_slots
        return self._t0 + self._k * self.period

    def _discard_late_frames(self) -> None:
        """Answers to an earlier SYNC that came after its window: decoded (the E2E sequence and
        the statuswords stay current) but never used as this cycle's measurement; in the closed
        loop, the last cycle's are recorded in its trace row (Trace.record_late)."""
        late = self.bus.drain()
        self.timing.late_frames += len(late.sensors) + len(late.statuswords)
        if self._recording:
            self.timing.late_frames_recorded += self.trace.record_late(late.sensors, late.actuals)
        self._note_feedback(late)

    def _sleep_until(self, deadline: float) -> None:
        """Sleep to the deadline; with busy-polling, sleep to busy_poll_s before it and spin
        the rest: a sleeping vCPU halts, and its timer wake-up comes tens of microseconds late."""
        spin_s = self.bus.busy_poll_s
        remaining = deadline - self.clock()
        if remaining > spin_s:
            self.sleep(remaining - spin_s)
        while self.clock() < deadline and spin_s > 0:
            pass

    def _note_feedback(self, feedback: CycleFeedback) -> None:
        for role, word in feedback.statuswords.items():
            self._statuses[role] = drive_status(word)
        self.emergencies.extend(feedback.emergencies)

    def _missing(self, feedback: CycleFeedback) -> list[str]:
        return self.bus.missing(feedback)

    def _status_text(self) -> str:
        return ", ".join(f"{r}={s.value}" for r, s in self._statuses.items())
