"""canrig controller: a rig's motion controller as a daemon, taking jobs from a host over the bus.

It connects (every node answers SYNC; progress lines say which answer and which are missing),
enables the drives over CiA 402, holds the rig, and runs the jobs the rig offers one at a time,
each requested with the DBC's job request message and answered with its status message. It
stays up until SIGTERM: then it disables the drives and exits 0. Lost feedback (an emulator
restart) is reported in the status and the log, and it reconnects and re-enables on its own; a
drive fault waits for a `reset` request.

Holding between jobs: in realtime pacing SYNC runs on and the last job's law (or the rig's hold
law) keeps the reference. In lockstep pacing time is SYNC-driven, so between jobs no SYNC goes
out: simulated time stands still, the plant holds trivially, runs stay deterministic; the
daemon keeps listening for requests and sends its status and heartbeat on the wall clock.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import os
import shutil
import sys
import time
import traceback
from pathlib import Path
from typing import Any, Callable

from canwire.codec import COUNTER_ERRORS, FrameStats, Rx, RxError
from canwire.gc_quiet import quiet_gc
from canwire.nmt import NmtState
from canwire.config import ConfigError
from canwire.daemon import (
    EXIT_BAD_CONFIG,
    EXIT_OK,
    StopFlag,
    add_bus_arguments,
    fail,
    load_then_open_bus,
    positive,
    non_negative,
    setup_logging,
    write_json,
)
from controller.bus_io import ControllerBus, CycleFeedback
from controller.config import BusMap
from controller.loop import ControlLoop, Outcome, Pacing, RunResult
from controller.results import emcy_report
from controller.rig import ControllerRig, Job, JobFailed, JobOutcome
from controller.rigs import DEFAULT_RIG, RIGS, config_rig
from controller.supervision import REFUSALS, JobError, State, SupervisionMap

PROGRAM = "canrig controller"
log = logging.getLogger("canrig.controller")

IDLE_RECV_S = 0.02  # lockstep idle: how long one wait for a frame lasts (bounds the status's jitter)
FAULT_OF = {
    Outcome.FEEDBACK_LOST.value: JobError.FEEDBACK_LOST,
    Outcome.DRIVE_FAULT.value: JobError.DRIVE_FAULT,
    Outcome.BUS_FAULT.value: JobError.BUS_FAULT,
    Outcome.ENABLE_FAILED.value: JobError.ENABLE_FAILED,
    Outcome.NO_ANSWER.value: JobError.NO_ANSWER,
    Outcome.STOPPED.value: JobError.STOPPED,
}


def build_parser() -> tuple[argparse.ArgumentParser, dict[str, tuple[str, ...]]]:
    parser = argparse.ArgumentParser(
        prog=PROGRAM, description=__doc__.splitlines()[0],
        epilog="Jobs per rig: `canrig rigs`. Exit status: 0 stopped by SIGTERM/SIGINT (drives disabled), "
               "2 a bad config, 3 no bus.")
    parser.add_argument("--config", required=True, help="controller config (TOML) of any rig, e.g. rigs/xy_table/controller.toml")
    parser.add_argument("--results-dir", help="one sub-folder per job here (default: the config's [supervision] results_dir)")
    parser.add_argument("--pacing", choices=[p.value for p in Pacing], default="lockstep", help="default: %(default)s")
    parser.add_argument("--period", type=positive, help="control period in s (overrides the config)")
    parser.add_argument("--busy-poll-us", type=non_negative, default=0.0,
                        help="poll the bus without sleeping for up to this many us while a cycle's answers are "
                             "awaited; saves the wake-up of an idle CPU at the price of that CPU time (default: 0, off)")
    ident = parser.add_argument_group("the identify job")
    ident.add_argument("--identification", help="identification config the identify job runs "
                                                "(default: identify.toml beside --config, if there is one)")
    ident.add_argument("--model-delay", type=float, help="loop delay in s assumed by the model (overrides analysis_loop_delay_s)")
    ident.add_argument("--periods", type=int, help="analysed multisine periods (overrides the identification config)")
    ident.add_argument("--settle-periods", type=int, help="discarded multisine periods (overrides the identification config)")
    ident.add_argument("--no-plots", action="store_true", help="identify job: write data only")
    rig_flags = {name: rig.identification.add_arguments(parser) for name, rig in RIGS.items()}
    add_bus_arguments(parser)
    return parser, rig_flags


def main(argv: list[str] | None = None) -> int:
    parser, rig_flags = build_parser()
    args = parser.parse_args(argv)
    setup_logging(args.log_level, PROGRAM)
    try:
        rig = RIGS[config_rig(args.config) if Path(args.config).is_file() else DEFAULT_RIG]
    except ConfigError as exc:
        return fail(PROGRAM, str(exc), EXIT_BAD_CONFIG)
    stop = StopFlag()
    started = load_then_open_bus(PROGRAM, args, lambda: _load(rig, args, rig_flags))
    if isinstance(started, int):
        return started
    (config, identification), bus, where = started
    results_dir = Path(args.results_dir or config.supervision.results_dir or "results/controller")
    try:
        cbus = ControllerBus(config, bus, busy_poll_s=args.busy_poll_us * 1e-6)
        daemon = Daemon(rig, config, cbus, Pacing(args.pacing), results_dir, identification, stop)
        log.info("%s controller on %s, %s pacing; jobs: %s; results in %s", rig.title, where, args.pacing,
                 ", ".join(daemon.jobs), results_dir)
        with quiet_gc() as quiet:  # no collector pause inside a cycle; young objects after each one
            cbus.cycle_hooks.append(quiet.collect_if_due)
            daemon.run()
    finally:
        bus.shutdown()
    return EXIT_OK


def _load(rig: ControllerRig, args: argparse.Namespace, rig_flags: dict[str, tuple[str, ...]]):
    config = rig.load_config(args.config, args.period)
    if config.supervision is None:
        raise ConfigError(f"{args.config}: no [supervision] section: the daemon takes its jobs from the bus through it")
    for job in rig.jobs:
        if job.name in config.supervision.job_parameters:
            mapped = config.supervision.job_parameters[job.name]
            missing = [p.key for p in job.parameters if p.key not in mapped]
            if missing:
                raise ConfigError(f"{args.config}: [supervision.jobs.{job.name}] maps no signal for {', '.join(missing)}")
            unknown = sorted(set(mapped) - {p.key for p in job.parameters})
            if unknown:
                raise ConfigError(f"{args.config}: [supervision.jobs.{job.name}] maps {', '.join(unknown)}, which the "
                                  f"job does not take (it takes {', '.join(p.key for p in job.parameters) or 'none'})")
    unknown = set(config.supervision.job_parameters) - {job.name for job in rig.jobs}
    if unknown:
        raise ConfigError(f"{args.config}: [supervision.jobs] names jobs the {rig.title} does not offer: {', '.join(sorted(unknown))}")
    for name, dests in rig_flags.items():
        given = ["--" + d.replace("_", "-") for d in dests if name != rig.name and getattr(args, d) is not None]
        if given:
            raise ConfigError(f"{args.config}: {' and '.join(given)} for the {RIGS[name].title}, this is the {rig.title}")
    path = args.identification or (Path(args.config).parent / "identify.toml")
    identification = None
    if args.identification or Path(path).is_file():
        ident_args = argparse.Namespace(**{**vars(args), "config": str(path), "out": None})
        try:
            ident_config, plan = rig.identification.load(ident_args)
            if set(ident_config.drives) != set(config.drives):  # it would command drives not enabled, or miss some
                raise ConfigError(f"{path}: maps the drives {', '.join(ident_config.drives)}, the controller config "
                                  f"{', '.join(config.drives)}")
            identification = (ident_config, plan, ident_args)
        except ConfigError as exc:
            if args.identification:
                raise
            # The default one does not fit (another period, say): no identify job, said once.
            log.warning("no identify job: %s", exc)
    return config, identification


@dataclasses.dataclass
class _Pending:
    job: Job
    counter: int
    parameters: dict[str, Any]
    prepared: Any = None
    ready: "_Flag" = dataclasses.field(default_factory=lambda: _Flag())
    error: str | None = None


class _Flag:
    def __init__(self) -> None:
        self._set = False

    def set(self) -> None:
        self._set = True

    def is_set(self) -> bool:
        return self._set


class _Context:
    """What a running job sees of the daemon (controller.rig.JobContext)."""

    def __init__(self, daemon: "Daemon", out: Path, prepared: Any):
        self._daemon = daemon
        self.config = daemon.config
        self.bus = daemon.bus
        self.pacing = daemon.pacing
        self.out = out
        self.should_stop = daemon.stop
        self.identification = daemon.identification
        self.prepared = prepared

    def closed_loop(self, law, reference, duration_s: float) -> RunResult:
        self._daemon.expect_cycles(round(duration_s / self.config.timing.period_s))
        run = self._daemon.loop.run_job(law, reference, duration_s)
        if run.outcome is not Outcome.COMPLETED:
            raise JobFailed(run.outcome.value, run.reason)
        return run

    def measured(self) -> dict[str, float]:
        return self._daemon.measured()

    def held_reference(self) -> dict[str, float]:
        return self._daemon.held_reference()

    def held_law(self):
        return self._daemon.hold_law

    def expect_cycles(self, cycles: int) -> None:
        self._daemon.expect_cycles(cycles)

    def set_progress(self, fraction: float) -> None:
        self._daemon.set_progress(fraction)


class Daemon:
    def __init__(self, rig: ControllerRig, config: BusMap, bus: ControllerBus, pacing: Pacing, results_dir: Path,
                 identification, stop: StopFlag, clock: Callable[[], float] = time.monotonic):
        self.rig, self.config, self.bus, self.pacing = rig, config, bus, pacing
        self.sup: SupervisionMap = config.supervision
        self.results_dir = results_dir
        self.identification = identification
        self.stop = stop
        self.clock = clock
        self.jobs = {job.name: job for job in rig.jobs if job.name in self.sup.job_codes}
        self.loop = ControlLoop(config, bus, _NoLaw(), lambda t: {}, pacing, should_stop=stop)
        self.state, self.error = State.CONNECTING, JobError.NONE
        self._bus_fault_handled = False  # the codec's bus fault has put the daemon in fault
        self.job_name: str | None = None
        self.job_counter = 0
        self.request_counter = 0
        self.progress = 0.0
        self.pending: _Pending | None = None
        self.running = False
        self.hold_law: tuple[Any, Any, float] | None = None  # (law, reference, law time it stopped at)
        self.history: list[dict] = []
        self.reconnects = 0
        self.rig_reset: dict = {}  # how the rig was brought up at the last connect (_note_reset)
        self.lifetime_frames = FrameStats()
        self._changed = True
        self._next_status = 0.0
        self._next_heartbeat = 0.0
        self._job_cycles = 0
        self._expected_cycles = 0
        self._ready_told = False
        bus.cycle_hooks.append(self._after_cycle)

    # ---- the daemon's life -----------------------------------------------------------

    def run(self) -> None:
        while not self.stop():
            if self._new_bus_fault():
                self._on_bus_fault()
            elif self.state is State.CONNECTING:
                self._connect_and_enable()
            elif self.state is State.FAULT:
                self._wait(until=lambda: self.pending is not None)
                if self.pending is not None:
                    self._run_job(self.pending)
            else:  # IDLE, DONE: hold until a request is ready to run
                self._hold_until_a_job()
                if self.pending is not None and self.pending.ready.is_set() and not self.stop():
                    self._run_job(self.pending)
        self._shut_down()

    def _connect_and_enable(self) -> None:
        self._set_state(State.CONNECTING)
        self.bus.boot_ups.clear()
        if self.config.reset_on_connect:
            self.loop.reset_nodes()
        outcome, reason = self.loop.connect(report=self._report_nodes)
        if outcome is Outcome.STOPPED:
            return
        if outcome is Outcome.NO_ANSWER:
            log.warning("still connecting: %s; trying again", reason)
            return
        self._set_state(State.ENABLING)
        outcome, reason = self.loop.enable()
        if outcome is Outcome.STOPPED:
            return
        if outcome is not None:
            log.error("%s: %s; a reset request tries again", outcome.value, reason)
            self._set_state(State.FAULT, JobError.ENABLE_FAILED)
            return
        self.hold_law = None  # hold where the rig is now
        self._note_reset()
        self.bus.boot_ups.clear()  # the boot-ups of the nodes just connected
        if self.history and self.history[-1]["state"] == State.DONE.value:
            self._set_state(State.DONE, JobError.NONE)
        else:  # no job yet, or the last one failed: its error stays until the next request
            self._set_state(State.IDLE)
        log.info("holding; ready for jobs (%s)", ", ".join(self.jobs))
        if not self._ready_told:
            self.stop.notifier.ready(f"controlling {self.config.path.parent.name}, {self.pacing.value}: ready for jobs")
            self._ready_told = True

    def _note_reset(self) -> None:
        """What the jobs from this connect on start from: the rig as reset (every drive announced
        its boot-up after the NMT reset) or as it was found; logged, and in each job's results."""
        silent = sorted(set(self.config.drives) - self.bus.boot_ups) if self.config.reset_on_connect else []
        if silent:
            log.warning("no boot-up from %s after the NMT reset node: not reset, as it was found", ", ".join(silent))
        self.rig_reset = {"nmt_reset_at_connect": self.config.reset_on_connect, "drives_without_boot_up": silent,
                          "jobs_since": 0}

    def _report_nodes(self, answering: list[str], missing: list[str]) -> None:
        log.info("waiting for nodes: answering %s; missing %s", ", ".join(answering) or "none", ", ".join(missing))

    def _hold_until_a_job(self) -> None:
        def keep_going() -> bool:
            if self.bus.boot_ups:
                return False
            return not self.stop() and not (self.pending is not None and self.pending.ready.is_set())

        if self.pacing is Pacing.LOCKSTEP:
            silent = self._wait(until=lambda: not keep_going(), watch_heartbeats=True)
            if silent:  # no SYNC, but heartbeats: the emulator died meanwhile
                self._lost(Outcome.FEEDBACK_LOST, f"no heartbeat from {', '.join(silent)} within the consumer time "
                                                  f"({self.config.timing.heartbeat_consumer_s:g} s) while holding")
                return
        else:
            outcome, reason = self._hold(keep_going)
            if outcome is not None:
                self._lost(outcome, reason)
                return
        if self.bus.boot_ups:
            log.warning("node(s) %s announced a boot-up: they restarted; reconnecting", ", ".join(sorted(self.bus.boot_ups)))
            self.reconnects += 1
            self.hold_law = None
            self._set_state(State.CONNECTING, JobError.FEEDBACK_LOST)

    def _new_bus_fault(self) -> bool:
        """A bus fault (a second producer) the daemon has not yet gone to fault for."""
        return self.bus.codec.bus_fault is not None and not self._bus_fault_handled

    def _on_bus_fault(self) -> None:
        """Seen outside a job (lockstep idle, connecting): the drives disabled, the daemon in
        fault until a reset request. (In a job, the job ends in bus_fault: ControlLoop.)"""
        log.error("bus fault: %s; a reset request tries again", self.bus.codec.bus_fault)
        self._bus_fault_handled = True
        if self.state not in (State.CONNECTING, State.FAULT):
            self.loop.shut_down(Outcome.BUS_FAULT)
        self._set_state(State.FAULT, JobError.BUS_FAULT)

    def _wait(self, until: Callable[[], bool], watch_heartbeats: bool = False) -> list[str]:
        """Without SYNC: listen for requests (and boot-ups), status and heartbeat on the wall clock.
        `watch_heartbeats`: also until a drive's heartbeat is overdue (its roles are returned),
        judged only with nothing queued (heartbeats may wait unread after a pause)."""
        scratch = CycleFeedback()
        while not self.stop() and not until() and not self._new_bus_fault():
            frame = self.bus.bus.recv(timeout=IDLE_RECV_S)
            if frame is not None:
                self.bus.receive(frame, scratch)
            elif watch_heartbeats and (silent := self.bus.heartbeat_consumer.expired(self.clock())):
                return silent
            self._supervise()
        return []

    def _lost(self, outcome: Outcome, reason: str) -> None:
        log.error("%s: %s", outcome.value, reason)
        self.loop.shut_down(outcome)  # feedback lost: voltage removed at once, the drives' states are unknown
        self._after_shut_down(outcome)

    def _after_shut_down(self, outcome: Outcome) -> None:
        """The daemon's state after the rig was lost: reconnect if the feedback was, else fault."""
        if outcome is Outcome.FEEDBACK_LOST:
            self.reconnects += 1
            self.hold_law = None
            self._set_state(State.CONNECTING, JobError.FEEDBACK_LOST)
        else:
            self._set_state(State.FAULT, FAULT_OF.get(outcome.value, JobError.DRIVE_FAULT))

    def _shut_down(self) -> None:
        self.stop.notifier.stopping()
        log.info("stopping: disabling the drives")
        connected = self.state not in (State.CONNECTING,)
        self.loop.shut_down(Outcome.STOPPED if connected else Outcome.FEEDBACK_LOST, give_up_when_silent=True)
        self.bus.send_message(self.sup.heartbeat_message, {self.config.nmt_state_signal: int(NmtState.STOPPED)})
        self._merge_frames()  # after the last frame, so the report counts every one sent
        write_json(self.results_dir / "daemon.json", {
            "rig": self.rig.name, "pacing": self.pacing.value, "jobs": self.history, "reconnects": self.reconnects,
            "frames": self.lifetime_frames.as_dict(), "total_cycles": self.loop.total_cycles,
        })
        log.info("stopped after %d job(s)", len(self.history))

    # ---- a job -----------------------------------------------------------------------

    def _run_job(self, pending: _Pending) -> None:
        job, counter = pending.job, pending.counter
        self.pending = None
        if pending.error is not None:  # its preparation failed: refused after all
            self._refuse(counter, JobError.PARAMETER_OUT_OF_RANGE, pending.error)
            return
        if job.resets_faults and self.bus.codec.monitor is not None:
            self.bus.codec.monitor.clear()  # a second producer still there is seen anew
            self._bus_fault_handled = False
        self.running = True
        self.job_name, self.job_counter, self.progress = job.name, counter, 0.0
        self._job_cycles, self._expected_cycles = 0, 0
        self._set_state(State.RUNNING, JobError.NONE)
        out = self.results_dir / f"{counter:03d}_{job.name}"
        if out.exists():
            shutil.rmtree(out)  # a request counter that wrapped around
        out.mkdir(parents=True)
        log.info("job %d: %s %s", counter, job.name, _describe(pending.parameters))
        self._merge_frames()  # the job's results count the job's own frames
        entry = {"request_counter": counter, "job": job.name, "parameters": pending.parameters, "folder": str(out),
                 "rig_reset": dict(self.rig_reset)}
        self.rig_reset["jobs_since"] = self.rig_reset.get("jobs_since", 0) + 1
        try:
            outcome = job.run(_Context(self, out, pending.prepared), pending.parameters)
        except JobFailed as exc:
            self._job_failed(entry, exc.outcome_value, exc.reason, out)
        except Exception as exc:  # a job's own error must not take the machine down
            log.exception("job %d %s failed", counter, job.name)
            self._job_failed(entry, "job_failed", f"{type(exc).__name__}: {exc}", out)
        else:
            self._job_done(entry, outcome, out)
        finally:
            self.running = False
            self._changed = True

    def _job_done(self, entry: dict, outcome: JobOutcome, out: Path) -> None:
        self.hold_law = outcome.hold
        lost_after: Outcome | None = None  # the hold lost while the report was written
        if outcome.report is not None:
            report, lost_after = self._report_while_holding(entry, outcome, out)
            if report is None:
                return
            outcome.passed, outcome.verdict = report["passed"], report["verdict"]
        entry.update(passed=outcome.passed, verdict=outcome.verdict, state=State.DONE.value)
        if outcome.report is None:
            write_json(out / "results.json", {**outcome.results, **entry})
        self.history.append(entry)
        log.info("job %d %s done: %s", entry["request_counter"], entry["job"], outcome.verdict)
        if lost_after is None and outcome.reenable:
            result, reason = self.loop.enable()
            if result is not None:
                log.error("%s after job %d: %s", result.value, entry["request_counter"], reason)
                self._set_state(State.FAULT, FAULT_OF.get(result.value, JobError.ENABLE_FAILED))
                return
        self.progress = 1.0
        self._set_state(State.DONE, JobError.NONE)
        if lost_after is not None:  # the job's end on the bus first, then the daemon's fault
            self._after_shut_down(lost_after)

    def _report_while_holding(self, entry: dict, outcome: JobOutcome, out: Path) -> tuple[dict | None, Outcome | None]:
        """The job's report in a forked child (it only computes and writes files, never touches
        the bus) while this process holds the rig: the child's {"passed", "verdict"} (None if it
        failed), and why the hold was lost meanwhile, if it was. A hold lost after the job's last
        cycle does not undo the job: its cycles and results are complete; the drives are shut
        down at once, the report is still awaited, and the daemon's fault follows the job's end.
        Realtime holds with SYNC; lockstep without (time stands still), but it reads the bus and
        sends its status and heartbeat meanwhile: a long report neither overflows its socket
        with the nodes' heartbeats nor silences its own, which the drives consume."""
        read_end, write_end = os.pipe()
        pid = os.fork()
        if pid == 0:  # the child
            code = 1
            try:
                os.close(read_end)
                _yield_to_the_loop()
                passed, verdict, results = outcome.report()
                write_json(out / "results.json", {**results, **entry, "passed": passed, "verdict": verdict,
                                                  "state": State.DONE.value})
                os.write(write_end, json.dumps({"passed": passed, "verdict": verdict}).encode())
                code = 0
            except BaseException:
                traceback.print_exc()
            finally:
                os._exit(code)
        os.close(write_end)
        status: list[int] = []

        def child_running() -> bool:
            if not status:
                done_pid, code = os.waitpid(pid, os.WNOHANG)
                if done_pid:
                    status.append(code)
            return not status and not self.stop()

        if self.pacing is Pacing.REALTIME:
            lost, reason = self._hold(child_running)
        else:
            silent = self._wait(until=lambda: not child_running(), watch_heartbeats=True)
            lost, reason = ((Outcome.FEEDBACK_LOST, f"no heartbeat from {', '.join(silent)} within the consumer time")
                            if silent else (None, ""))
        if lost is not None:
            log.error("%s while job %d's report was written: %s", lost.value, entry["request_counter"], reason)
            self.loop.shut_down(lost)
        if not status:
            status.append(os.waitpid(pid, 0)[1])
        with os.fdopen(read_end) as pipe:
            text = pipe.read()
        if status[0] != 0 or not text:  # no result: the job failed, with the hold's loss if there was one
            if lost is not None:
                self._job_failed(entry, lost.value, reason, out)
            else:
                self._job_failed(entry, "job_failed", "its report failed (see the log)", out)
            return None, lost
        return json.loads(text), lost

    def _job_failed(self, entry: dict, outcome_value: str, reason: str, out: Path) -> None:
        error = FAULT_OF.get(outcome_value, JobError.JOB_FAILED)
        entry.update(passed=False, verdict=f"{outcome_value}: {reason}", state=State.FAULT.value, error=error.value,
                     outcome=outcome_value, reason=reason)
        write_json(out / "results.json", {**entry, **emcy_report(self.loop.emergencies)})  # a drive fault's code
        self.history.append(entry)
        log.error("job %d %s ended in %s", entry["request_counter"], entry["job"], entry["verdict"])
        self.hold_law = None
        if error is JobError.FEEDBACK_LOST:
            self._set_state(State.FAULT, error)  # the job's end on the bus, before reconnecting
            self._lost(Outcome.FEEDBACK_LOST, reason)
        elif error is JobError.STOPPED:
            self._set_state(State.FAULT, error)
        elif error is JobError.JOB_FAILED:
            # The experiment failed, the drives did not: enable them again (a job may have
            # disabled them) and hold.
            result, why = self.loop.enable()
            self._set_state(State.DONE if result is None else State.FAULT, error)
            if result is not None:
                log.error("%s: %s", result.value, why)
        else:
            self.loop.shut_down(Outcome.DRIVE_FAULT)
            self._set_state(State.FAULT, error)
            self._bus_fault_handled = error is JobError.BUS_FAULT

    def _merge_frames(self) -> None:
        stats = self.bus.codec.stats
        for name in ("tx", "rx", "ignored", "errors", "errors_by_id"):
            getattr(self.lifetime_frames, name).update(getattr(stats, name))
        self.lifetime_frames.socket_drops += stats.socket_drops
        self.bus.codec.stats = FrameStats()

    def expect_cycles(self, cycles: int) -> None:
        self._expected_cycles = self._job_cycles + cycles

    def set_progress(self, fraction: float) -> None:
        self.progress = min(max(fraction, 0.0), 1.0)

    def measured(self) -> dict[str, float]:
        return dict(self.loop.last_feedback.sensors)

    def held_reference(self) -> dict[str, float]:
        """What the rig holds now: the hold law's reference, else the measured position."""
        if self.hold_law is not None:
            _law, reference, t_after = self.hold_law
            return dict(reference(t_after))
        return self.measured()

    def _hold(self, keep_going: Callable[[], bool]) -> tuple[Outcome | None, str]:
        law, reference, t_after = self._hold_law()
        result = self.loop.hold(law, reference, keep_going, t_after)
        self.hold_law = (law, reference, self.loop.hold_t)
        return result

    def _hold_law(self) -> tuple[Any, Any, float]:
        if self.hold_law is None:
            law, reference = self.rig.hold(self.config, self.measured())
            law.reset()
            self.hold_law = (law, reference, -self.config.timing.period_s)
        return self.hold_law

    # ---- requests and status ---------------------------------------------------------

    def _after_cycle(self) -> None:
        if self.running:
            self._job_cycles += 1
            if self._expected_cycles:
                self.progress = min(0.99, self._job_cycles / self._expected_cycles)
        self._supervise()

    def _supervise(self) -> None:
        while self.bus.requests:
            self._answer(self.bus.requests.pop(0))
        now = self.clock()
        if self._changed or now >= self._next_status:
            self._send_status()
            self._next_status = now + self.sup.status_period_s
            self._changed = False
            self.bus.note_socket_drops()
        if now >= self._next_heartbeat:
            # CiA 301: a node's first heartbeat after its start is the boot-up (0), then operational
            state = NmtState.BOOT_UP if self._next_heartbeat == 0.0 else NmtState.OPERATIONAL
            self.bus.send_message(self.sup.heartbeat_message, {self.config.nmt_state_signal: int(state)})
            self._next_heartbeat = now + 0.1

    def _send_status(self) -> None:
        s = self.sup.status_signals
        self.bus.send_message(self.sup.status_message, {
            s["state"]: self.sup.state_codes[self.state],
            s["job"]: self.sup.job_codes.get(self.job_name, 0) if self.job_name else 0,
            s["job_counter"]: self.job_counter,
            s["request_counter"]: self.request_counter,
            s["error"]: self.sup.error_codes[self.error],
            s["progress"]: round(100 * self.progress),
        })

    def _answer(self, request: Rx | RxError) -> None:
        if isinstance(request, RxError):
            # A request of the right length that cantools cannot decode selects no multiplexed
            # layout: its job code is in no value table of the DBC.
            error = (JobError.BAD_COUNTER if request in COUNTER_ERRORS else
                     JobError.PARAMETER_OUT_OF_RANGE if request is RxError.OUT_OF_RANGE else
                     JobError.UNKNOWN_JOB if request is RxError.UNDECODABLE else JobError.BAD_FRAME)
            self._refuse(self.request_counter, error, f"request frame rejected: {request.value}")
            return
        counter = int(request.signals[self.config.counter_signal])
        code = int(request.signals[self.sup.job_signal])
        name = self.sup.job_names.get(code)
        job = self.jobs.get(name)
        if job is None:
            self._refuse(counter, JobError.UNKNOWN_JOB, f"job code {code} ({name or 'not in the DBC'}) is not a job of the {self.rig.title}")
            return
        if self.running or self.pending is not None:
            self._refuse(counter, JobError.BUSY, f"{name}: job {self.job_counter} {self.job_name} is running")
            return
        if self.state in (State.CONNECTING, State.ENABLING) or (self.state is State.FAULT and not job.resets_faults):
            self._refuse(counter, JobError.NOT_READY, f"{name}: the controller is {self.state.value}")
            return
        parameters, problem = self._parameters(job, request.signals)
        if problem is None:
            problem = job.check(self.config, parameters)
        if problem is not None:
            self._refuse(counter, JobError.PARAMETER_OUT_OF_RANGE, f"{name}: {problem}")
            return
        self.request_counter, self.error = counter, JobError.NONE
        self._changed = True
        self.pending = pending = _Pending(job, counter, parameters)
        log.info("request %d accepted: %s %s", counter, name, _describe(parameters))
        if job.prepare is None:
            pending.ready.set()
        else:
            self._prepare(pending)  # cheap by contract: SYNC waits for it in realtime

    def _prepare(self, pending: _Pending) -> None:
        try:
            pending.prepared = pending.job.prepare(self.config, pending.parameters)
        except ValueError as exc:
            pending.error = str(exc)
        finally:
            pending.ready.set()

    def _parameters(self, job: Job, signals) -> tuple[dict[str, Any], str | None]:
        mapping = self.sup.job_parameters[job.name]
        values: dict[str, Any] = {}
        for p in job.parameters:
            raw = float(signals[mapping[p.key]])
            if p.choices:
                named = self.sup.choice_names(self.config.db, mapping[p.key]).get(int(raw))
                if named not in p.choices:
                    return values, f"{p.key} = {raw:g} is none of {', '.join(p.choices)}"
                values[p.key] = named
                continue
            if (p.minimum is not None and raw < p.minimum - 1e-12) or (p.maximum is not None and raw > p.maximum + 1e-12):
                return values, f"{p.key} = {raw:g} {p.unit} outside [{p.minimum:g}, {p.maximum:g}] {p.unit}".replace("  ", " ")
            values[p.key] = raw
        return values, None

    def _refuse(self, counter: int, error: JobError, why: str) -> None:
        assert error in REFUSALS
        log.warning("request %d refused (%s): %s", counter, error.value, why)
        self.request_counter, self.error = counter, error
        self._changed = True

    def _set_state(self, state: State, error: JobError | None = None) -> None:
        if state is not self.state:
            log.info("state: %s", state.value)
            self.stop.notifier.status(f"{state.value}" + (f", job {self.job_counter} {self.job_name}" if self.job_name else ""))
        self.state = state
        if error is not None:
            self.error = error
        self._changed = True
        self._supervise()  # the status at once, also where no cycle runs


class _NoLaw:
    """The loop's law before any job (connect and enable command no setpoints)."""

    def reset(self) -> None:
        pass

    def update(self, t, references, measurements):
        return {}


def _yield_to_the_loop() -> None:
    """The report child runs only on CPU time the realtime loop leaves idle (SCHED_IDLE): on a
    2-vCPU machine a report computed beside two daemons otherwise delays the holding loop's
    SYNCs and commands by milliseconds. Where the policy is not available, the lowest nice."""
    try:
        os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
    except (AttributeError, OSError):
        os.nice(19)


def _describe(parameters: dict[str, Any]) -> str:
    return ", ".join(f"{k} = {v:g}" if isinstance(v, float) else f"{k} = {v}" for k, v in parameters.items()) or "(no parameters)"


if __name__ == "__main__":
    sys.exit(main())
