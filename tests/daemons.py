"""Starting the two daemons as real OS processes on a bus of their own, for the tests."""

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
        return can.Bus(interface="socketcan", channel=self.channel)


AnyBus = LeanChannel | UdpBus | SocketCanBus


def env() -> dict[str, str]:
    environment = dict(os.environ)
    environment["PYTHONPATH"] = str(ROOT) + os.pathsep + environment.get("PYTHONPATH", "")
    return environment


def start_emulator(bus: AnyBus, tmp: Path, rig: str = "fine_stage", *extra: str) -> subprocess.Popen:
    command = [sys.executable, "-m", "emulator", "--config", str(RIGS / rig / "emulator.toml"), *bus.args(),
               "--results", str(tmp / "emulator.json"), *extra]
    return subprocess.Popen(command, stderr=open(tmp / "emulator.log", "w"), env=env(), cwd=ROOT)


def controller_command(bus: AnyBus, tmp: Path, rig: str | Path = "fine_stage", *extra: str) -> list[str]:
    """`rig` names a rig under rigs/, or is the path of a controller config."""
    config = rig if isinstance(rig, Path) else RIGS / rig / "controller.toml"
    return [sys.executable, "-m", "controller", "--config", str(config), *bus.args(),
            "--results", str(tmp / "controller.json"), *extra]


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


def run_pair(tmp: Path, *controller_args: str, rig: str = "fine_stage", emulator_args: tuple[str, ...] = (),
             bus: AnyBus | None = None, controller_config: Path | None = None, timeout_s: float = 300.0) -> Run:
    """Emulator in the background, controller to completion, emulator stopped with SIGTERM.

    The controller starts once the emulator listens, so that no SYNC goes unheard (the nodes
    must answer within the controller's startup timeout, and a slow machine is slow to import).
    """
    bus = bus or LeanChannel.fresh()
    tmp.mkdir(parents=True, exist_ok=True)
    emulator = start_emulator(bus, tmp, rig, *emulator_args)
    try:
        wait_for_line(tmp / "emulator.log", EMULATOR_READY, timeout_s, emulator)
        done = subprocess.run(controller_command(bus, tmp, controller_config or rig, *controller_args), capture_output=True,
                              text=True, env=env(), cwd=ROOT, timeout=timeout_s)
    finally:
        emulator_returncode = stop(emulator)
    return Run(done.returncode, done.stdout, done.stderr, read_json(tmp / "controller.json"),
               read_json(tmp / "emulator.json"), emulator_returncode)


def read_json(path: Path) -> dict | None:
    return json.loads(path.read_text()) if path.exists() else None


def wait_for_line(path: Path, text: str, timeout_s: float = 60.0, process: subprocess.Popen | None = None) -> None:
    """Poll a log file until `text` appears (for a process that has reached a phase)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if path.exists() and text in path.read_text():
            return
        if process is not None and process.poll() is not None:
            raise AssertionError(f"{text!r} never appeared in {path}: the process exited {process.returncode}")
        time.sleep(0.05)
    raise AssertionError(f"{text!r} never appeared in {path} within {timeout_s} s")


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
    if run.controller["outcome"] == "feedback_lost":
        return False, run.controller["reason"]
    assert run.returncode == 0, run.stderr
    cycle_time = run.controller["cycle_time"]
    incomplete = cycle_time["incomplete_feedback_cycles"] / cycle_time["cycles"]
    return incomplete <= max_incomplete_fraction, f"{incomplete:.0%} of cycles incomplete"


def one_delay_stands_for(delays: dict, period_s: float, missed_in_transient: int = 0) -> tuple[bool, str]:
    """Can one constant lockstep delay stand for a realtime run's timing? Only if 99 % of its
    commands (`delays`: the emulator's command_delay_after_sync_s) came within the period of the
    SYNC they answer, and no cycle of the compared transient went without feedback (the law then
    held its command, which no lockstep run does)."""
    how = (f"SYNC-to-command delay p50 {1e3 * delays['p50']:.2f} ms, p99 {1e3 * delays['p99']:.2f} ms "
           f"(period {1e3 * period_s:g} ms), {missed_in_transient} cycles without feedback in the transient")
    return delays["p99"] < period_s and missed_in_transient == 0, how
