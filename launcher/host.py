"""A host of the motion controller daemon: requests jobs over the bus and follows their status,
as a PLC or a PC would, with cantools from the rig's DBC (the names come from the controller
config's [supervision] section). It imports neither side.

`Daemons` starts an emulator and a controller daemon as two processes on a bus of their own and
stops both; `Host` sends a request and waits for its status. The request's E2E alive counter is
its request counter: the one after the counter the status answers.
"""

from __future__ import annotations

import argparse
import math
import os
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import can
import cantools

from canwire.bus import LEAN_INTERFACE, fresh_bus_arguments, open_bus, resolve_bus_config
from canwire.config import load_toml
from canwire.crc8 import crc8_sae_j1850
from canwire.daemon import finite_non_negative, positive

ROOT = Path(__file__).resolve().parent.parent
READY_TIMEOUT_S = 120.0  # a slow machine is slow to import numpy, scipy and cantools
STOP_TIMEOUT_S = 30.0
ANSWER_TIMEOUT_S = 10.0  # the controller answers a request in its next status (100 ms)
EMULATOR_READY = "emulating"  # the emulator's log line once its bus is open
REFUSALS = ("unknown_job", "parameter_out_of_range", "busy", "not_ready", "bad_frame", "bad_counter")


class HostError(RuntimeError):
    pass


class BadRequest(ValueError):
    """A job or a parameter value the request frame cannot carry: refused before anything starts."""


class Refused(HostError):
    def __init__(self, job: str, status: "Status"):
        super().__init__(f"{job} refused: {status.error}")
        self.status = status


@dataclass(frozen=True)
class Status:
    state: str
    job: str
    job_counter: int
    request_counter: int
    error: str
    progress: int


RESET_JOB = "reset"  # every rig's job that clears a drive or bus fault (the DBC's job code 15)


class Host:
    def __init__(self, controller_config: str | Path, bus: can.BusABC, log: Callable[[str], None] | None = None):
        top = load_toml(controller_config)
        self.db = cantools.database.load_file(str(top.path_to("dbc")), database_format="dbc", strict=True)
        s = top.section("supervision")
        self.request = self.db.get_message_by_name(s.section("request").get("message", str))
        self.job_signal = s.section("request").get("job", str)
        status = s.section("status")
        self.status_message = self.db.get_message_by_name(status.get("message", str))
        self.status_signals = {key: status.get(key, str) for key in
                               ("state", "job", "job_counter", "request_counter", "error", "progress")}
        self.parameters = {name: dict(section.values) for name, section in s.named_sections("jobs").items()}
        e2e = top.section("e2e")
        self.counter_signal, self.crc_signal = e2e.get("counter_signal", str), e2e.get("crc_signal", str)
        self.modulus = 1 << self.request.get_signal_by_name(self.counter_signal).length
        self.bus = bus
        self.log = log or (lambda line: print(line, file=sys.stderr, flush=True))
        self.last: Status | None = None

    def status_filters(self) -> list[dict]:
        """python-can filters that pass the status frames alone."""
        extended = self.status_message.is_extended_frame
        return [{"can_id": self.status_message.frame_id, "can_mask": 0x1FFFFFFF if extended else 0x7FF,
                 "extended": extended}]

    # ---- status --------------------------------------------------------------------------

    def poll(self, timeout_s: float) -> Status | None:
        """The next valid status frame within timeout_s (others are skipped)."""
        deadline = time.monotonic() + timeout_s
        while True:
            frame = self.bus.recv(timeout=max(deadline - time.monotonic(), 0.0))
            if frame is None:
                return None
            if frame.arbitration_id != self.status_message.frame_id:
                continue
            status = self._decode_status(frame)
            if status is not None:
                self.last = status
                return status

    def wait(self, done: Callable[[Status], bool], timeout_s: float, what: str,
             on_status: Callable[[Status], None] | None = None) -> Status:
        deadline = time.monotonic() + timeout_s
        while (remaining := deadline - time.monotonic()) > 0:
            status = self.poll(remaining)
            if status is None:
                break
            if on_status is not None:
                on_status(status)
            if done(status):
                return status
        raise HostError(f"no status {what} within {timeout_s:g} s (last: {self.last})")

    def wait_ready(self, timeout_s: float = READY_TIMEOUT_S, fault_too: bool = False) -> Status:
        """Until the controller holds the rig and takes jobs (idle or done; with `fault_too`, also
        in fault: it takes a reset there), saying what it does meanwhile."""
        seen: list[str] = []

        def note(status: Status) -> None:
            if not seen or seen[-1] != status.state:
                seen.append(status.state)
                self.log(f"controller: {status.state}" + (f" ({status.error})" if status.error != "none" else ""))

        ready = ("idle", "done", "fault") if fault_too else ("idle", "done")
        return self.wait(lambda s: s.state in ready, timeout_s, " or ".join(ready), note)

    # ---- requests ------------------------------------------------------------------------

    def send(self, job: str, counter: int | None = None, **parameters: Any) -> int:
        """One request frame; returns its counter (default: the one after what the status answers)."""
        if counter is None:
            last = self.last or self.wait(lambda s: True, ANSWER_TIMEOUT_S, "at all")
            counter = (last.request_counter + 1) % self.modulus
        self.bus.send(self.encode(job, counter, **parameters))
        return counter

    def encode(self, job: str, counter: int, **parameters: Any) -> can.Message:
        """The request frame as cansend would put it: cantools-encoded, CRC over the frame with the CRC zeroed."""
        signals: dict[str, Any] = {**self.request_signals(job, **parameters), self.counter_signal: counter,
                                   self.crc_signal: 0}
        data = self.request.encode(signals, strict=False)
        signals[self.crc_signal] = crc8_sae_j1850(data)
        data = self.request.encode(signals, strict=False)
        return can.Message(arbitration_id=self.request.frame_id, is_extended_id=self.request.is_extended_frame, data=data)

    def request_signals(self, job: str, **parameters: Any) -> dict[str, Any]:
        """The request's job code and parameter signals; BadRequest, naming the parameter and
        what the signal carries, for a job or a value the frame cannot hold."""
        job_signal = self.request.get_signal_by_name(self.job_signal)
        codes = {str(name): int(code) for code, name in job_signal.choices.items()}
        if job not in codes:
            raise BadRequest(f"job {job!r} is not in {self.request.name}.{self.job_signal} (one of {', '.join(codes)})")
        signals: dict[str, Any] = {self.job_signal: codes[job]}
        mapping = self.parameters.get(job, {})
        for key, value in parameters.items():
            if key not in mapping:
                continue  # a parameter this rig's job does not have (one launcher serves every rig)
            signals[mapping[key]] = self._parameter_value(job, key, mapping[key], value)
        for name in mapping.values():
            signals.setdefault(name, 0)
        return signals

    def _parameter_value(self, job: str, key: str, name: str, value: Any) -> Any:
        sig = self.request.get_signal_by_name(name)
        if isinstance(value, str):
            labels = {str(label): int(code) for code, label in (sig.choices or {}).items()}
            if value not in labels:
                raise BadRequest(f"{job}: {key} = {value!r} is not one of {', '.join(labels)}")
            return labels[value]
        low, high = sig.minimum, sig.maximum
        if not math.isfinite(value) or (low is not None and value < low) or (high is not None and value > high):
            unit = f" {sig.unit}" if sig.unit else ""
            raise BadRequest(f"{job}: {key} = {value:g}{unit} is outside what {self.request.name}.{name} "
                             f"carries, [{_bound(low, '-inf')}, {_bound(high, 'inf')}]{unit}")
        return value

    def run(self, job: str, timeout_s: float, **parameters: Any) -> Status:
        """Request a job and wait for its end (done or fault), with progress lines; a refusal raises
        Refused. A `reset` may be asked of a controller in fault: it is what clears one."""
        self.wait_ready(fault_too=job == RESET_JOB)
        counter = self.send(job, **parameters)
        answer = self.wait(lambda s: s.request_counter == counter, ANSWER_TIMEOUT_S, f"answering request {counter}")
        if answer.error in REFUSALS and answer.job_counter != counter:
            raise Refused(job, answer)
        shown = {"progress": -10}

        def note(status: Status) -> None:
            if status.job_counter == counter and status.state == "running" and status.progress >= shown["progress"] + 10:
                shown["progress"] = status.progress
                self.log(f"{job} {counter}: {status.progress} %")

        # The end: done or fault; a job that lost its feedback is then reconnecting (or already
        # idle again, its error kept), which also ends it.
        return self.wait(lambda s: s.job_counter == counter and (s.state in ("done", "fault") or
                                                                  (s.state in ("connecting", "idle") and s.error != "none")),
                         timeout_s, f"ending job {counter}", note)

    def _decode_status(self, frame: can.Message) -> Status | None:
        try:
            raw = self.status_message.decode(bytes(frame.data), decode_choices=False)
        except Exception:
            return None
        crc = int(raw[self.crc_signal])
        if crc8_sae_j1850(self.status_message.encode({**raw, self.crc_signal: 0}, strict=False)) != crc:
            return None
        named = self.status_message.decode(bytes(frame.data), decode_choices=True)
        s = self.status_signals
        return Status(str(named[s["state"]]), str(named[s["job"]]), int(raw[s["job_counter"]]),
                      int(raw[s["request_counter"]]), str(named[s["error"]]), int(raw[s["progress"]]))


# ---- the two daemons as processes ---------------------------------------------------------


def _bound(value: float | None, unbounded: str) -> str:
    return unbounded if value is None else f"{value:g}"


def output_directory(text: str) -> Path:
    """--out: the directory, created and checked writable at start (one line and status 2, not
    a traceback after the whole run)."""
    path = Path(text)
    try:
        path.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=path):
            pass
    except OSError as exc:
        raise argparse.ArgumentTypeError(f"cannot write results to {text}: {exc.strerror or exc}") from None
    return path


def add_pacing_options(parser: argparse.ArgumentParser) -> None:
    """--pacing, --period and --busy-poll-us, which a launcher hands to both daemons."""
    parser.add_argument("--pacing", choices=("lockstep", "realtime"), default="lockstep", help="default: %(default)s")
    parser.add_argument("--period", type=positive, help="control period in s (both daemons)")
    parser.add_argument("--busy-poll-us", type=finite_non_negative, default=0.0,
                        help="both daemons poll the bus without sleeping where a frame is due (see canrig controller "
                             "--help); what holds 1 kHz realtime on a machine whose idle CPUs halt (default: 0, off)")


def pacing_arguments(args: argparse.Namespace) -> list[str]:
    """The daemons' flags for add_pacing_options' options."""
    flags = ["--pacing", args.pacing] + (["--period", str(args.period)] if args.period is not None else [])
    return flags + (["--busy-poll-us", f"{args.busy_poll_us:g}"] if args.busy_poll_us else [])


def bus_arguments(interface: str = LEAN_INTERFACE, channel: str | None = None) -> list[str]:
    """The bus flags of one pair of daemons: a fresh channel (a multicast group and port for
    udp_multicast) unless a channel is given."""
    return ["--interface", interface, "--channel", channel] if channel else fresh_bus_arguments(interface)


def open_host_bus(bus_args: list[str]) -> can.BusABC:
    values = dict(zip(bus_args[::2], bus_args[1::2]))
    port = values.get("--port")
    return open_bus(resolve_bus_config(values.get("--interface"), values.get("--channel"), int(port) if port else None))


def env() -> dict[str, str]:
    environment = dict(os.environ)
    environment["PYTHONPATH"] = str(ROOT) + os.pathsep + environment.get("PYTHONPATH", "")
    return environment


def wait_for_line(path: Path, text: str, process: subprocess.Popen, timeout_s: float = READY_TIMEOUT_S) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and process.poll() is None:
        if path.exists() and text in path.read_text():
            return
        time.sleep(0.05)
    raise HostError(f"{text!r} never appeared in {path} (status {process.poll()})")


def stop_process(process: subprocess.Popen) -> int:
    if process.poll() is None:
        process.send_signal(signal.SIGTERM)
    try:
        return process.wait(timeout=STOP_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        process.kill()
        return process.wait()


class Daemons:
    """An emulator and a controller daemon on a bus of their own, and a Host on it; both stopped
    with SIGTERM at the end (the controller's exit status in `controller_returncode`)."""

    def __init__(self, out: Path, tag: str, emulator_args: list[str], controller_config: str | Path,
                 controller_args: list[str], bus_args: list[str]):
        self.out, self.tag = out, tag
        self.emulator_args, self.controller_args = emulator_args, controller_args
        self.controller_config, self.bus_args = str(controller_config), bus_args
        self.results_dir = out / f"jobs_{tag}"
        self.controller_returncode: int | None = None
        self.emulator_returncode: int | None = None

    def __enter__(self) -> Host:
        self.out.mkdir(parents=True, exist_ok=True)
        self._bus = open_host_bus(self.bus_args)  # listening before the controller's first status
        try:
            host = Host(self.controller_config, self._bus)
        except BaseException:
            self._bus.shutdown()
            raise
        # The status frames only: on the lean bus the senders then skip this process for every
        # other frame, so a 1 kHz loop does not wake a third process on a 2-vCPU machine.
        self._bus.set_filters(host.status_filters())
        emulator_log = self.out / f"emulator_{self.tag}.log"
        self.emulator = subprocess.Popen([sys.executable, "-m", "emulator", *self.emulator_args, *self.bus_args],
                                         stderr=open(emulator_log, "w"), env=env())
        self.controller = None
        try:
            wait_for_line(emulator_log, EMULATOR_READY, self.emulator)
            self.controller = subprocess.Popen(
                [sys.executable, "-m", "controller", "--config", self.controller_config, *self.controller_args,
                 *self.bus_args, "--results-dir", str(self.results_dir)],
                stderr=open(self.out / f"controller_{self.tag}.log", "w"), env=env())
        except BaseException:
            self.__exit__(None, None, None)
            raise
        return host

    def __exit__(self, *_exc) -> None:
        if self.controller is not None:
            self.controller_returncode = stop_process(self.controller)
        self.emulator_returncode = stop_process(self.emulator)
        self._bus.shutdown()

    def job_folder(self, counter: int, job: str) -> Path:
        return self.results_dir / f"{counter:03d}_{job}"


def keep_plot_and_trace(results: dict, out: Path, stem: str) -> None:
    """Copy a job's plot.png and trace.csv from its folder to out/<stem>.png and .csv, where it wrote them."""
    folder = Path(results["folder"])
    for name, suffix in (("plot.png", ".png"), ("trace.csv", ".csv")):
        if (folder / name).exists():
            (out / (stem + suffix)).write_bytes((folder / name).read_bytes())


def run_one_job(out: Path, tag: str, emulator_args: list[str], controller_config: str | Path, controller_args: list[str],
                bus_args: list[str], job: str, timeout_s: float, **parameters: Any) -> tuple[dict, Status]:
    """A fresh pair of daemons, one job, its results (results.json of its folder) and its final status."""
    import json

    Host(controller_config, bus=None).request_signals(job, **parameters)  # a bad request fails before anything starts
    daemons = Daemons(out, tag, emulator_args, controller_config, controller_args, bus_args)
    with daemons as host:
        status = host.run(job, timeout_s, **parameters)
    results_path = daemons.job_folder(status.job_counter, job) / "results.json"
    if daemons.controller_returncode != 0:
        raise HostError(f"the controller exited {daemons.controller_returncode} after SIGTERM; see {out}/controller_{tag}.log")
    if status.state != "done":
        raise HostError(f"{job} ended in {status.state} ({status.error}); see {out}/controller_{tag}.log")
    return json.loads(results_path.read_text()), status
