"""Starting the two daemons as real OS processes on a bus of their own, for the tests.

The controller is a daemon that takes jobs over the bus: `DaemonPair` starts an emulator and a
controller daemon with a host (launcher.host.Host) beside them; `run_pair` runs one job on a fresh
pair, translating the flags of the old one-scenario program (--L-fx, --decoupling, --duration,
--trace, --plot, --json) into the job's parameters and the results' files.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import can
import numpy as np

from canwire.bus import LEAN_INTERFACE, fresh_lean_channel, fresh_udp_bus
from canwire.config import load_toml
from launcher.host import Host, Status

ROOT = Path(__file__).resolve().parent.parent
RIGS = ROOT / "rigs"
STOP_TIMEOUT_S = 15.0
EMULATOR_READY = "emulating"  # the emulator's log line once its bus is open


@dataclass(frozen=True)
class LeanChannel:
    """A lean-bus channel of the test's own (canrig's default bus where there is no vcan0)."""

    channel: str

    @classmethod
    def fresh(cls) -> "LeanChannel":
        return cls(fresh_lean_channel())

    def args(self) -> list[str]:
        return ["--interface", LEAN_INTERFACE, "--channel", self.channel]

    def open(self) -> can.BusABC:
        return can.Bus(interface=LEAN_INTERFACE, channel=self.channel)


@dataclass(frozen=True)
class UdpBus:
    group: str
    port: int

    @classmethod
    def fresh(cls) -> "UdpBus":
        return cls(*fresh_udp_bus())

    def args(self) -> list[str]:
        return ["--interface", "udp_multicast", "--channel", self.group, "--port", str(self.port)]

    def open(self) -> can.BusABC:
        return can.Bus(interface="udp_multicast", channel=self.group, port=self.port)


@dataclass(frozen=True)
class SocketCanBus:
    """A SocketCAN interface (vcan0 in the vcan suite): one bus that every test shares in turn."""

    channel: str = "vcan0"

    def args(self) -> list[str]:
        return ["--interface", "socketcan", "--channel", self.channel]

    def open(self) -> can.BusABC:
        return can.Bus(interface="socketcan", channel=self.channel, fd=True)  # the PDOs are CAN FD frames


AnyBus = LeanChannel | UdpBus | SocketCanBus


def env() -> dict[str, str]:
    environment = dict(os.environ)
    environment["PYTHONPATH"] = str(ROOT) + os.pathsep + environment.get("PYTHONPATH", "")
    return environment


def start_emulator(bus: AnyBus, tmp: Path, rig: str = "fine_stage", *extra: str) -> subprocess.Popen:
    command = [sys.executable, "-m", "emulator", "--config", str(RIGS / rig / "emulator.toml"), *bus.args(),
               "--results", str(tmp / "emulator.json"), *extra]
    return subprocess.Popen(command, stderr=open(tmp / "emulator.log", "w"), env=env(), cwd=ROOT)


def controller_config(rig: str | Path) -> Path:
    """`rig` names a rig under rigs/, or is the path of a controller config."""
    return rig if isinstance(rig, Path) else RIGS / rig / "controller.toml"


def controller_command(bus: AnyBus, tmp: Path, rig: str | Path = "fine_stage", *extra: str) -> list[str]:
    """The controller daemon, its job results under tmp/jobs."""
    return [sys.executable, "-m", "controller", "--config", str(controller_config(rig)), *bus.args(),
            "--results-dir", str(tmp / "jobs"), *extra]


def start_controller(bus: AnyBus, tmp: Path, rig: str | Path = "fine_stage", *extra: str,
                     environment: dict | None = None) -> subprocess.Popen:
    return subprocess.Popen(controller_command(bus, tmp, rig, *extra), stderr=open(tmp / "controller.log", "w"),
                            env=environment or env(), cwd=ROOT)


def tolerant_configs(tmp: Path, rig: str = "fine_stage") -> tuple[Path, Path]:
    """The rig's emulator and controller configs with the bus-fault limits raised: a third
    node's bad frames on the daemons' own IDs (by default a second producer, a bus fault:
    canwire/busfault.py) are only counted."""
    tmp.mkdir(parents=True, exist_ok=True)
    limits = "[bus]\nforeign_frames_limit = 1000000\ncounter_rejects_per_s = 1000000\n"
    emulator, controller = tmp / "emulator.toml", tmp / "controller.toml"
    emulator.write_text(f'extends = "{RIGS / rig / "emulator.toml"}"\n\n{limits}')
    controller.write_text(f'extends = "{controller_config(rig)}"\n\n{limits}')
    return emulator, controller


class DaemonPair:
    """An emulator and a controller daemon on one bus, and a host on it (`host`); both daemons
    stopped with SIGTERM at the end, their exit statuses kept."""

    def __init__(self, tmp: Path, rig: str = "fine_stage", controller_args: tuple[str, ...] = (),
                 emulator_args: tuple[str, ...] = (), bus: AnyBus | None = None, config: Path | None = None):
        self.tmp, self.rig = tmp, rig
        self.controller_args, self.emulator_args = controller_args, emulator_args
        self.bus = bus or LeanChannel.fresh()
        self.config = config or controller_config(rig)
        self.controller_returncode: int | None = None
        self.emulator_returncode: int | None = None

    def __enter__(self) -> "DaemonPair":
        self.tmp.mkdir(parents=True, exist_ok=True)
        self.host_bus = self.bus.open()
        self.host = Host(self.config, self.host_bus, log=lambda line: None)
        self.emulator = start_emulator(self.bus, self.tmp, self.rig, *self.emulator_args)
        self.controller = None
        try:
            wait_for_line(self.tmp / "emulator.log", EMULATOR_READY, 120.0, self.emulator)
            self.controller = start_controller(self.bus, self.tmp, self.config, *self.controller_args)
        except BaseException:
            self.__exit__()
            raise
        return self

    def __exit__(self, *_exc) -> None:
        if self.controller is not None:
            self.controller_returncode = stop(self.controller)
        self.emulator_returncode = stop(self.emulator)
        self.host_bus.shutdown()

    def restart_emulator(self, *extra: str) -> None:
        """Kill the emulator (SIGKILL, as a crash) and start a fresh one on the same bus."""
        self.emulator.kill()
        self.emulator.wait()
        (self.tmp / "emulator.log").rename(self.tmp / f"emulator.{self.emulator.pid}.log")
        self.emulator = start_emulator(self.bus, self.tmp, self.rig, *(extra or self.emulator_args))
        wait_for_line(self.tmp / "emulator.log", EMULATOR_READY, 120.0, self.emulator)

    def restart_controller(self, config: Path | None = None) -> int:
        """Stop the controller (SIGTERM) and start another on the same bus (`config`, or the
        pair's): its exit status. The host's job counter goes on, so the jobs' folders differ."""
        returncode = stop(self.controller)
        (self.tmp / "controller.log").rename(self.tmp / f"controller.{self.controller.pid}.log")
        self.controller = start_controller(self.bus, self.tmp, config or self.config, *self.controller_args)
        return returncode

    def job(self, job: str, timeout_s: float = 300.0, **parameters) -> tuple[Status, dict]:
        """Request a job, wait for its end; its status and results.json."""
        status = self.host.run(job, timeout_s, **parameters)
        return status, read_json(self.folder(status.job_counter, job) / "results.json")

    def folder(self, counter: int, job: str) -> Path:
        return self.tmp / "jobs" / f"{counter:03d}_{job}"


def job_of(config: Path) -> str:
    """The scenario job of a rig's controller config: the fine stage's step, the XY table's circle."""
    return {"xy_table": "circle"}.get(load_toml(config).values.get("rig", "fine_stage"), "step")


def job_arguments(controller_args: tuple[str, ...]) -> tuple[list[str], dict, dict[str, str], bool]:
    """The old one-scenario flags split into: daemon flags, the job's parameters, files to copy
    from the job's folder (name -> target), and whether the results go to stdout (--json)."""
    daemon, parameters, files, as_json = [], {}, {}, False
    args = list(controller_args)
    while args:
        flag = args.pop(0)
        if flag in ("--pacing", "--period", "--busy-poll-us"):
            daemon += [flag, args.pop(0)]
        elif flag == "--L-fx":
            parameters["L_fx"] = float(args.pop(0))
        elif flag == "--decoupling":
            parameters["decoupling"] = args.pop(0)
        elif flag == "--duration":
            parameters["duration"] = float(args.pop(0))
        elif flag == "--trace":
            files["trace.csv"] = args.pop(0)
        elif flag == "--plot":
            files["plot.png"] = args.pop(0)
        elif flag == "--json":
            as_json = True
        else:
            raise ValueError(f"run_pair: no job parameter for {flag}")
    return daemon, parameters, files, as_json


def stop(process: subprocess.Popen, sig: int = signal.SIGTERM) -> int:
    if process.poll() is None:
        process.send_signal(sig)
    try:
        return process.wait(timeout=STOP_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        process.kill()
        return process.wait()


@dataclass
class Run:
    returncode: int
    stdout: str
    stderr: str
    controller: dict | None
    emulator: dict | None
    emulator_returncode: int
    daemon: dict | None = None  # the controller daemon's own report at exit (lifetime frames, jobs)
    status: Status | None = None  # the job's final status


def run_pair(tmp: Path, *controller_args: str, rig: str = "fine_stage", emulator_args: tuple[str, ...] = (),
             bus: AnyBus | None = None, controller_config: Path | None = None, timeout_s: float = 300.0) -> Run:
    """A fresh emulator and controller daemon, the rig's scenario job (step or circle) requested
    over the bus, both stopped with SIGTERM. The job's results land in tmp/controller.json
    (returncode 0 if it ended done, 1 in fault), the daemon's own report in Run.daemon."""
    config = controller_config or controller_config_of(rig)
    daemon_args, parameters, files, as_json = job_arguments(controller_args)
    pair = DaemonPair(tmp, rig, tuple(daemon_args), emulator_args, bus, config)
    with pair:
        status = pair.host.run(job_of(config), timeout_s, **parameters)
    folder = pair.folder(status.job_counter, job_of(config))
    results = read_json(folder / "results.json")
    if results is not None:
        (tmp / "controller.json").write_text(json.dumps(results))
    for name, target in files.items():
        if (folder / name).exists():
            Path(target).write_bytes((folder / name).read_bytes())
    stdout = json.dumps(results) if as_json and results is not None else ""
    assert pair.controller_returncode == 0, (tmp / "controller.log").read_text()
    return Run(0 if status.state == "done" else 1, stdout, (tmp / "controller.log").read_text(), results,
               read_json(tmp / "emulator.json"), pair.emulator_returncode, read_json(tmp / "jobs" / "daemon.json"), status)


controller_config_of = controller_config


def read_json(path: Path) -> dict | None:
    return json.loads(path.read_text()) if path.exists() else None


def wait_for_line(path: Path, text: str, timeout_s: float = 60.0, process: subprocess.Popen | None = None) -> None:
    """Poll a log file until `text` appears (for a process that has reached a phase)."""
    wait_for_any_line(path, (text,), timeout_s, process)


def wait_for_any_line(path: Path, texts: tuple[str, ...], timeout_s: float = 60.0,
                      process: subprocess.Popen | None = None) -> int:
    """Poll a log file until one of `texts` appears; which one (its index; the first if several)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        log = path.read_text() if path.exists() else ""
        for index, text in enumerate(texts):
            if text in log:
                return index
        if process is not None and process.poll() is not None:
            raise AssertionError(f"none of {texts} appeared in {path}: the process exited {process.returncode}")
        time.sleep(0.05)
    raise AssertionError(f"none of {texts} appeared in {path} within {timeout_s} s")


def read_trace(path: Path) -> dict[str, np.ndarray]:
    """A --trace CSV as columns."""
    table = np.genfromtxt(path, delimiter=",", names=True)
    return {name: table[name] for name in table.dtype.names}


def cycles_missed_in(trace: dict[str, np.ndarray], start_s: float, length_s: float) -> int:
    """Cycles without complete feedback (the law held its last command) within a time window."""
    window = (trace["t"] >= start_s - 1e-9) & (trace["t"] < start_s + length_s)
    return int((trace["fresh"][window] == 0).sum())


def rms_difference(a: np.ndarray, b: np.ndarray) -> float:
    both = np.isfinite(a) & np.isfinite(b)
    assert both.sum() > 0.9 * len(a)
    return float(np.sqrt(np.mean((a[both] - b[both]) ** 2)))


def realtime_held(run: Run, max_incomplete_fraction: float) -> tuple[bool, str]:
    """Did the machine hold the realtime rate? (A completed run with few late cycles.)"""
    if run.controller is None:
        raise AssertionError(f"the realtime run wrote no results: {run.stderr}")
    if run.controller.get("outcome") == "feedback_lost":  # the job failed: the daemon reconnects
        return False, run.controller["reason"]
    if watchdog_tripped(run):
        return False, watchdog_verdict(run)
    assert run.returncode == 0, run.stderr
    cycle_time = run.controller["cycle_time"]
    incomplete = cycle_time["incomplete_feedback_cycles"] / cycle_time["cycles"]
    return incomplete <= max_incomplete_fraction, f"{incomplete:.0%} of cycles incomplete"


RPDO_TIMEOUT = "0x8250"  # CiA 301: a drive's command watchdog


def watchdog_tripped(run: Run) -> bool:
    """Did a realtime job end because drives' command watchdogs tripped, and for nothing else?
    Either process stalled for the watchdog's span (50 periods): the machine did not hold real time."""
    emergencies = run.controller.get("emergencies", [])
    return (run.controller.get("outcome") == "drive_fault" and bool(emergencies)
            and all(e["error_code"] == RPDO_TIMEOUT for e in emergencies))


def watchdog_verdict(run: Run) -> str:
    """Which process stalled: the controller skips SYNC slots, the emulator's loop shows a gap."""
    skipped = run.controller["cycle_time"].get("skipped_slots")
    gap = (run.emulator or {}).get("links", {}).get("longest_loop_gap_s")
    gap_text = "unknown" if gap is None else f"{gap * 1e3:.1f} ms"
    return (f"drives' command watchdogs tripped (RPDO timeout): the controller skipped {skipped} SYNC slots, "
            f"the emulator's longest loop gap {gap_text}")


# What holds the papers' 1 kHz here: both daemons busy-polling (on this VM an idle vCPU halts, and
# waking it costs a third of a period: README "Timing"). The realtime agreement tests run there
# and at 250 Hz without, which this machine holds under more load than 1 kHz.
BUSY_POLL_1KHZ = ("--busy-poll-us", "400")
REALTIME_RATES = {"1kHz": (0.001, BUSY_POLL_1KHZ), "250Hz": (0.004, ())}  # name -> (period, daemon flags)
MAX_LATE_COMMAND_FRACTION = 0.01  # cycles whose commands went out after the next SYNC was due


def one_delay_stands_for(cycle_time: dict, period_s: float, missed_in_transient: int = 0) -> tuple[bool, str]:
    """Can one constant lockstep delay stand for a realtime job's timing? Only if 99 % of the
    job's cycles sent their commands before the next SYNC was due (`cycle_time`: the job's
    results, whose deadline misses are those cycles: a command after the next SYNC is a delay of
    more than a period, which no single lockstep delay stands for), and no cycle of the compared
    transient went without feedback (the law then held its command, which no lockstep run does).
    The job's own cycles, not the emulator's lifetime: the hold around a job (its report is
    computed meanwhile) is not the experiment."""
    late = cycle_time["deadline_misses"] / max(cycle_time["cycles"], 1)
    busy = cycle_time["busy_s"]
    how = (f"{late:.1%} of the cycles' commands after the next SYNC was due, SYNC to commands sent p50 "
           f"{1e3 * busy['p50']:.2f} ms, p99 {1e3 * busy['p99']:.2f} ms (period {1e3 * period_s:g} ms), "
           f"{missed_in_transient} cycles without feedback in the transient")
    return late <= MAX_LATE_COMMAND_FRACTION and missed_in_transient == 0, how
