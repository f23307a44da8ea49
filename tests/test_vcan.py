"""The integration suite on real SocketCAN: both daemons on vcan0, seen through can-utils.

Runs where vcan0 exists (`make test-vcan` boots a VM for it where the kernel has no CAN) and
is skipped elsewhere. Every run here is a real pair of OS processes on the `socketcan`
interface; `candump -L` captures the bus, `cantools decode` reads the capture, `canplayer`
replays it and `cansend` injects bad frames. Assertions are on frames, counts and results,
never on how long something took: the timeouts only bound a hang.

Realtime runs use rigs/fine_stage_50hz: in the CI's QEMU VM Python runs 15-35x slower than
on the host, and the 1 kHz loop cannot be held there (README "Running on vcan").
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import can
import cantools
import pytest

from canwire.busfault import RESYNC_AFTER_REJECTS
from canwire.config import load_toml
from canwire.crc8 import crc8_sae_j1850
from daemons import (
    EMULATOR_READY,
    ROOT,
    RIGS,
    DaemonPair,
    Run,
    SocketCanBus,
    UdpBus,
    cycles_missed_in,
    job_arguments,
    start_controller,
    env,
    read_json,
    read_trace,
    one_delay_stands_for,
    realtime_held,
    rms_difference,
    run_pair,
    start_emulator,
    stop,
    tolerant_configs,
    wait_for_line,
)
from launcher.host import Host

CHANNEL = "vcan0"
CANFD_BRS = 0x01  # linux/can.h: the bit-rate switch flag of a canfd_frame
CAN_UTILS = ("candump", "cansend", "canplayer")


def _why_no_vcan() -> str | None:
    if not Path(f"/sys/class/net/{CHANNEL}").exists():
        return f"no {CHANNEL} on this machine: `make test-vcan` runs this suite where there is (in a VM if need be)"
    missing = [tool for tool in CAN_UTILS if shutil.which(tool) is None]
    return f"can-utils missing: {', '.join(missing)}" if missing else None


# `make test-vcan` sets CANRIG_REQUIRE_VCAN: there a missing vcan0 is a failure, not a skip.
if os.environ.get("CANRIG_REQUIRE_VCAN") and _why_no_vcan():
    raise RuntimeError(f"CANRIG_REQUIRE_VCAN is set, but {_why_no_vcan()}")
pytestmark = [pytest.mark.vcan, pytest.mark.skipif(_why_no_vcan() is not None, reason=_why_no_vcan() or "")]

BUS = SocketCanBus(CHANNEL)
HANG_S = 900.0  # bounds a hung process only; in the VM a daemon takes 20-50 s to import
DBC = ROOT / "dbc" / "fine_stage_fd.dbc"  # the rig's: its PDOs are CAN FD frames
LOCKSTEP = ("--duration", "0.4", "--L-fx", "0.051")  # x settles at 0.09 s, theta_y at 0.12 s
REALTIME_RIG = "fine_stage_50hz"
PROBE_ID, PROBE_DATA = 0x7FF, "CAFE"  # an ID no DBC here uses: marks the capture as running


def _rig_toml(rig: str, daemon: str) -> dict:
    """A rig config's values, with what it `extends` underneath (the daemons' own reader)."""
    return load_toml(RIGS / rig / f"{daemon}.toml").values


# ---- the capture --------------------------------------------------------------------------------


@dataclass(frozen=True)
class CapturedFrame:
    t: float
    can_id: int
    data: bytes
    line: str
    fd_flags: int | None = None  # a CAN FD frame's flags (BRS 1, ESI 2, FDF 4); None for a classic frame


# `ID#data` for a classic frame, `ID##<flags>data` for an FD one (candump -L, lib.c's format).
CANDUMP_LINE = re.compile(r"^\((\d+\.\d+)\)\s+(\S+)\s+([0-9A-Fa-f]{3}|[0-9A-Fa-f]{8})#(#[0-9A-Fa-f])?([0-9A-Fa-f]*)$")


# candump's socket buffer, in bytes. The default (net.core.rmem_default, ~200 KB) holds a few
# hundred frames: when the VM is slowed (a loaded host), candump, writing to 9p, fell that far
# behind and the kernel dropped frames from the capture (seen: 17 of 408 SYNCs missing while
# both daemons got every one). 16 MB holds the whole of a run. Only root may force a buffer
# beyond rmem_max, and candump's fallback message would land in the capture: so root only.
CANDUMP_BUFFER_BYTES = 16 * 1024 * 1024
CANDUMP_ARGS = ["-L", *(["-r", str(CANDUMP_BUFFER_BYTES)] if os.geteuid() == 0 else [])]


class Candump:
    """`candump -L vcan0` into a file, from the moment a probe frame shows up in it."""

    def __init__(self, path: Path):
        self.path = path

    def __enter__(self) -> "Candump":
        self.process = subprocess.Popen(["candump", *CANDUMP_ARGS, CHANNEL], stdout=open(self.path, "w"),
                                        stderr=subprocess.PIPE, text=True)
        deadline = time.monotonic() + 60
        while f"{PROBE_ID:03X}#{PROBE_DATA}" not in self.path.read_text():
            assert self.process.poll() is None, f"candump exited: {self.process.stderr.read()}"
            assert time.monotonic() < deadline, "candump never captured the probe frame"
            cansend(f"{PROBE_ID:03X}#{PROBE_DATA}")
            time.sleep(0.2)
        return self

    def __exit__(self, *exc) -> None:
        stop(self.process, signal.SIGINT)

    def frames(self) -> list[CapturedFrame]:
        return read_capture(self.path)


def read_capture(path: Path) -> list[CapturedFrame]:
    """The frames of a `candump -L` log, without the probe frames (and without a last line
    that candump may still be writing)."""
    frames = []
    for line in path.read_text().split("\n")[:-1]:
        match = CANDUMP_LINE.match(line.strip())
        assert match, f"not a candump -L line: {line!r}"
        fd_flags = int(match[4][1], 16) if match[4] else None
        frame = CapturedFrame(float(match[1]), int(match[3], 16), bytes.fromhex(match[5]), line.strip(), fd_flags)
        if frame.can_id != PROBE_ID:
            frames.append(frame)
    return frames


def cansend(frame: str) -> None:
    subprocess.run(["cansend", CHANNEL, frame], check=True, timeout=60)


def cansend_text(can_id: int, data: bytes, fd: bool) -> str:
    """cansend's frame syntax: `ID#data`, or `ID##1data` for an FD frame with bit-rate switch."""
    return f"{can_id:03X}{'##1' if fd else '#'}{data.hex().upper()}"


@dataclass
class CapturedRun:
    run: Run
    capture: list[CapturedFrame]
    capture_path: Path
    trace_path: Path


def _captured_pair(tmp: Path, *controller_args: str, rig: str = "fine_stage", emulator_args: tuple[str, ...] = ()) -> CapturedRun:
    tmp.mkdir(parents=True, exist_ok=True)
    trace = tmp / "trace.csv"
    with Candump(tmp / "capture.log") as dump:
        run = run_pair(tmp, *controller_args, "--trace", str(trace), rig=rig, emulator_args=emulator_args,
                       bus=BUS, timeout_s=HANG_S)
    return CapturedRun(run, dump.frames(), dump.path, trace)


@pytest.fixture(scope="module")
def db() -> cantools.database.can.Database:
    return cantools.database.load_file(str(DBC))


@pytest.fixture(scope="module")
def lockstep(tmp_path_factory) -> CapturedRun:
    captured = _captured_pair(tmp_path_factory.mktemp("lockstep"), *LOCKSTEP)
    assert captured.run.returncode == 0, captured.run.stderr
    return captured


def _names(frames: list[CapturedFrame], db) -> Counter:
    return Counter(db.get_message_by_frame_id(f.can_id).name for f in frames)


def _emcy_names(db) -> set[str]:
    """CANopen EMCY COB-IDs are 0x080 + node ID."""
    return {m.name for m in db.messages if 0x081 <= m.frame_id <= 0x0FF}


# ---- lockstep: the step scenario, and what the capture shows -------------------------------------


def test_lockstep_on_vcan_is_bit_identical_to_udp_multicast(lockstep, tmp_path):
    """The transport must not matter: the same run over the host's udp_multicast bus."""
    reference = run_pair(tmp_path, *LOCKSTEP, "--trace", str(tmp_path / "trace.csv"), bus=UdpBus.fresh(), timeout_s=HANG_S)
    assert reference.returncode == 0, reference.stderr
    assert lockstep.trace_path.read_bytes() == (tmp_path / "trace.csv").read_bytes()
    assert lockstep.run.controller["metrics"] == reference.controller["metrics"]
    true = lockstep.run.controller["metrics"]["true"]
    assert true["x"]["settling_time_s"] is not None and true["theta_y"]["settling_time_s"] is not None
    assert lockstep.run.controller["frames"]["errors_total"] == 0
    assert lockstep.run.emulator["frames"]["errors_total"] == 0


def test_cantools_decodes_every_expected_message_of_the_capture_to_sane_values(lockstep, db):
    decoded = subprocess.run([sys.executable, "-m", "cantools", "decode", "--single-line", "--no-decode-choices",
                              str(DBC)], stdin=open(lockstep.capture_path), capture_output=True, text=True,
                             timeout=HANG_S, check=True).stdout.splitlines()
    values: dict[str, list[dict[str, float]]] = {}
    for line in decoded:
        frame_part, _, text = line.partition(" :: ")
        if text.startswith("Unknown frame id"):
            assert f" {PROBE_ID:03X}#" in frame_part, line  # only the capture's own probe
            continue
        match = re.fullmatch(r"(\w+)\((.*)\)", text)
        assert match, line
        values.setdefault(match[1], []).append(_signal_values(match[2]))

    assert set(values) == {m.name for m in db.messages} - _emcy_names(db)  # no EMCY in a clean run
    for name, rows in values.items():  # every value within its DBC range
        message = db.get_message_by_name(name)
        for signal_ in message.signals:
            # A multiplexed message (the job request) carries only its multiplexer value's signals.
            column = [row[signal_.name] for row in rows if signal_.name in row]
            assert signal_.multiplexer_ids is not None or column, (name, signal_.name)
            if column:
                assert signal_.minimum <= min(column) and max(column) <= signal_.maximum, (name, signal_.name)
    step_m = 100e-6
    for name in ("XSENS_Position", "TRUTH_Xm"):
        x = [next(iter(row.values())) for row in values[name]]
        assert -0.05 * step_m < min(x) and max(x) < 1.5 * step_m and abs(x[-1] - step_m) < 0.02 * step_m, name
    for name in ("THSENS_Angle", "TRUTH_ThetaY"):
        theta = [next(iter(row.values())) for row in values[name]]
        assert max(abs(t) for t in theta) < 1e-3, name  # the x step couples in, the loop holds it
    limits = {d["command"]["message"]: (d["command"]["setpoint"], d["limit"])
              for d in _rig_toml("fine_stage", "emulator")["drives"].values()}
    for name, (setpoint, limit) in limits.items():
        assert max(abs(row[setpoint]) for row in values[name]) <= limit, name
    for name in ("VCM1_Heartbeat", "XSENS_Heartbeat"):
        assert {row["NmtState"] for row in values[name]} == {0, 5}  # boot-up, then operational


def _signal_values(text: str) -> dict[str, float]:
    """'Position: 1e-05 m, AliveCounter: 3, CRC: 12' -> {'Position': 1e-05, ...}."""
    pairs = (item.split(": ", 1) for item in text.split(", "))
    return {name: float(value.split()[0]) for name, value in pairs}


def test_candump_shows_the_pdos_as_can_fd_frames_with_bit_rate_switch_and_the_rest_classic(lockstep, db):
    """The rig's DBC makes its commands, answers and evaluation frames CAN FD (vcan0 has MTU 72):
    candump -L writes those as ID##<flags>data with the BRS flag (1; the kernel adds FDF, 4),
    SYNC, heartbeats and the job frames as ID#data."""
    kinds: dict[str, set] = {}
    for frame in lockstep.capture:
        kinds.setdefault(db.get_message_by_frame_id(frame.can_id).name, set()).add(
            None if frame.fd_flags is None else frame.fd_flags & CANFD_BRS)
    assert kinds["VCM1_Command"] == kinds["XSENS_Position"] == {CANFD_BRS} and kinds["SYNC"] == {None}
    for name, flags in kinds.items():
        assert flags == ({CANFD_BRS} if db.get_message_by_name(name).is_fd else {None}), name
    model = lockstep.run.emulator["bus_model"]  # the emulator's modelled bus, on vcan too
    assert model["bus"] == "CAN FD 1 Mbit/s / 5 Mbit/s" and model["frames_lost"] == {}
    assert model["latency_us"]["VCM1_Command"]["count"] == lockstep.run.emulator["frames"]["rx"]["VCM1_Command"]


def test_capture_frame_counts_match_what_both_daemons_report(lockstep, db):
    captured = _names(lockstep.capture, db)
    # The controller daemon's own counts (its whole life: connect, enable, the job, the disable).
    controller, emulator = lockstep.run.daemon["frames"], lockstep.run.emulator["frames"]
    # Every frame either daemon says it sent is on the bus, and the host's one request, and nothing else.
    assert captured == Counter(controller["tx"]) + Counter(emulator["tx"]) + Counter({"CTRL_JobRequest": 1})
    # Everything the controller sent reached the emulator, valid (its status and heartbeat the
    # emulator knows and ignores).
    assert {name: captured[name] for name in controller["tx"] if name in emulator["rx"]} == emulator["rx"]
    # And everything the emulator sent reached the controller, but the heartbeats (they go by the
    # wall clock, CiA 301): those sent while no controller listened, before it started and after
    # it stopped, are missed; one between its first and its last frame is received, or counted
    # as dropped at its socket (in the VM a lockstep job's report takes half a minute, and the
    # heartbeats that came meanwhile overflow the queue: reported, not silent).
    heartbeats = {m.name for m in db.messages if 0x701 <= m.frame_id <= 0x77F} & set(emulator["tx"])  # the nodes'; not the controller's
    received = Counter(controller["rx"]) + Counter(controller["ignored"])
    missed = {n: captured[n] - received[n] for n in emulator["tx"]}
    assert {n: missed[n] for n in emulator["tx"] if n not in heartbeats} == {n: 0 for n in emulator["tx"] if n not in heartbeats}
    controller_ids = {db.get_message_by_name(n).frame_id for n in controller["tx"]}
    controller_times = [f.t for f in lockstep.capture if f.can_id in controller_ids]
    while_listening = _names([f for f in lockstep.capture if controller_times[0] < f.t < controller_times[-1]], db)
    assert all(received[n] <= captured[n] for n in heartbeats), (received, captured)
    unread = sum(max(while_listening[n] - received[n], 0) for n in heartbeats)
    assert unread <= controller["socket_drops"], (while_listening, received, controller["socket_drops"])
    assert sum(controller["errors"].values()) <= len(heartbeats) * RESYNC_AFTER_REJECTS  # counters after the gap
    assert lockstep.run.controller["cycle_time"]["late_frames"] == 0
    # One SYNC per cycle of every phase, none lost: its alive counter counts up without a gap.
    sync = db.get_message_by_name("SYNC")
    counters = [db.decode_message(sync.frame_id, f.data)["AliveCounter"] for f in lockstep.capture if f.can_id == sync.frame_id]
    assert len(counters) == controller["tx"]["SYNC"] == lockstep.run.emulator["sync_count"]
    assert all((b - a) % 256 == 1 for a, b in zip(counters, counters[1:]))


def test_replaying_the_captured_commands_into_a_fresh_emulator_reproduces_its_feedback(lockstep, db, tmp_path):
    """canplayer replays what the controller sent (SYNC, commands); the fresh emulator answers
    as the recorded one did, to the count (the sensors' resolution) and the statusword."""
    controller_ids = {db.get_message_by_name(n).frame_id for n in lockstep.run.daemon["frames"]["tx"]}
    replay = tmp_path / "replay.log"
    replay.write_text("".join(f.line + "\n" for f in lockstep.capture if f.can_id in controller_ids))
    n_sync = lockstep.run.daemon["frames"]["tx"]["SYNC"]
    answer_id = db.get_message_by_name("TRUTH_ThetaY").frame_id  # the last frame of each answer

    with Candump(tmp_path / "capture.log") as dump:
        emulator = start_emulator(BUS, tmp_path)
        try:
            wait_for_line(tmp_path / "emulator.log", EMULATOR_READY, HANG_S, emulator)
            subprocess.run(["canplayer", "-I", str(replay)], check=True, timeout=HANG_S)
            _wait_for(lambda: sum(f.can_id == answer_id for f in dump.frames()) >= n_sync, "the replay's answers")
        finally:
            assert stop(emulator) == 0
    recorded, replayed = _cyclic_feedback(lockstep.capture, db), _cyclic_feedback(dump.frames(), db)
    assert set(replayed) == set(recorded) and len(recorded) == 7
    for name, rows in recorded.items():
        assert len(replayed[name]) == len(rows) == n_sync, name
        for signal_ in db.get_message_by_name(name).signals:
            # Positions within one count of their sensor; statuswords, forces, counters exact.
            resolution = abs(signal_.scale) * (1 + 1e-9) if signal_.unit in ("m", "rad") else 0.0
            worst = max(abs(a[signal_.name] - b[signal_.name]) for a, b in zip(rows, replayed[name]))
            assert worst <= resolution, (name, signal_.name, worst)


def _cyclic_feedback(frames: list[CapturedFrame], db) -> dict[str, list[dict]]:
    """The emulator's answers to SYNC (sensors, drive feedback, truth), decoded, in order."""
    emulator = _rig_toml("fine_stage", "emulator")
    answers = {d["feedback"]["message"] for d in emulator["drives"].values()}
    answers |= {s["message"] for s in emulator["sensors"].values()} | {t["message"] for t in emulator["truth"].values()}
    rows: dict[str, list[dict]] = {}
    for frame in frames:
        message = db.get_message_by_frame_id(frame.can_id)
        if message.name in answers:
            rows.setdefault(message.name, []).append(db.decode_message(frame.can_id, frame.data, decode_choices=False))
    return rows


def _wait_for(condition, what: str, timeout_s: float = HANG_S) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.2)


# ---- bad input from cansend ---------------------------------------------------------------------


def test_bad_frames_from_cansend_are_counted_and_change_nothing(lockstep, db, tmp_path):
    """During a lockstep run, cansend puts on the bus: an unknown ID; and on a command (for the
    emulator) and on feedback (for the controller) a bad CRC, a wrong length and a stale
    alive counter. Each is counted by its receiver, exactly, and the trace is bit-identical. (The
    frames on each daemon's own IDs are a second producer's: tolerated here by the configs.)"""
    emulator_config, controller_config = tolerant_configs(tmp_path / "configs")
    listener = can.Bus(interface="socketcan", channel=CHANNEL, fd=True,
                       can_filters=[{"can_id": i, "can_mask": 0x7FF, "extended": False} for i in (0x080, 0x201, 0x181)])
    job_args, parameters, _files, _json = job_arguments(LOCKSTEP)
    try:
        with DaemonPair(tmp_path, bus=BUS, emulator_args=("--config", str(emulator_config)),
                        config=controller_config) as pair:
            pair.host.wait_ready(HANG_S)
            counter = pair.host.send("step", **parameters)
            sent = _inject_bad_frames(listener, db, rounds=2)
            status = pair.host.last
            assert status is None or status.job_counter != counter or status.state == "running", \
                "the job ended before all bad frames were sent: nothing proven"
            status = pair.host.wait(lambda s: s.job_counter == counter and s.state in ("done", "fault"), HANG_S, "the job's end")
            assert status.state == "done", (tmp_path / "controller.log").read_text()
    finally:
        listener.shutdown()
    folder = pair.folder(counter, "step")
    assert (folder / "trace.csv").read_bytes() == lockstep.trace_path.read_bytes()
    on_feedback = sum(n for kind, n in sent.items() if kind.startswith("feedback_"))  # the emulator's own ID
    on_commands = sum(n for kind, n in sent.items() if kind.startswith("command_"))  # the controller's
    assert read_json(tmp_path / "emulator.json")["frames"]["errors"] == {
        "unknown_id": sent["unknown_id"], "bad_crc": sent["command_bad_crc"],
        "wrong_length": sent["command_wrong_length"], "stale_counter": sent["command_stale_counter"],
        "foreign_on_own_id": on_feedback}
    assert read_json(folder / "results.json")["frames"]["errors"] == {  # the job's own frames
        "unknown_id": sent["unknown_id"], "bad_crc": sent["feedback_bad_crc"],
        "wrong_length": sent["feedback_wrong_length"], "stale_counter": sent["feedback_stale_counter"],
        "foreign_on_own_id": on_commands}
    assert job_args == []


def _inject_bad_frames(listener: can.BusABC, db, rounds: int) -> Counter:
    """Once the run is under way, `rounds` of every kind of bad frame, each after a genuine
    frame of its ID (so never three rejects in a row on one ID: that would rightly resync)."""
    latest: dict[int, can.Message] = {}
    sent: Counter = Counter()
    while 0x080 not in latest or 0x201 not in latest or 0x181 not in latest:
        frame = listener.recv(timeout=HANG_S)
        assert frame is not None, "the run never started"
        latest[frame.arbitration_id] = frame
    for _ in range(rounds):
        cansend("123#00112233")
        sent["unknown_id"] += 1
        for side, can_id in (("command", 0x201), ("feedback", 0x181)):
            while (frame := listener.recv(timeout=0)) is not None:
                latest[frame.arbitration_id] = frame
            genuine = latest[can_id]
            data, fd = bytes(genuine.data), genuine.is_fd
            cansend(cansend_text(can_id, data[:-1] + bytes([data[-1] ^ 0x5A]), fd))  # CRC is the last byte
            sent[f"{side}_bad_crc"] += 1
            cansend(cansend_text(can_id, data[:3], fd))
            sent[f"{side}_wrong_length"] += 1
            cansend(cansend_text(can_id, _with_counter_back(db, can_id, data, 2), fd))
            sent[f"{side}_stale_counter"] += 1
    return sent


def _with_counter_back(db, can_id: int, data: bytes, steps: int) -> bytes:
    """The frame with its alive counter `steps` behind and a CRC that matches it."""
    message = db.get_message_by_frame_id(can_id)
    signals = message.decode(data, decode_choices=False, scaling=False)
    counter = message.get_signal_by_name("AliveCounter")
    signals["AliveCounter"] = (signals["AliveCounter"] - steps) % (1 << counter.length)
    signals["CRC"] = 0
    signals["CRC"] = crc8_sae_j1850(message.encode(signals, scaling=False))
    return message.encode(signals, scaling=False)


# ---- realtime on vcan ---------------------------------------------------------------------------


MAX_INCOMPLETE_FRACTION = 0.05
TRANSIENT_S = 0.5  # the 50 Hz design's 4 Hz x loop: its rise and overshoot


def _realtime_period_s() -> float:
    return _rig_toml(REALTIME_RIG, "controller")["timing"]["period_s"]


@pytest.fixture(scope="module")
def realtime(tmp_path_factory) -> CapturedRun:
    """A realtime run at 50 Hz with its capture.

    Whether the machine holds the rate is a precondition, not a result: if it does not (this
    project's QEMU VM does not, see README "Running on vcan"), the tests that need it skip and
    say what the run measured. They are not counted as passing anywhere.
    """
    captured = _captured_pair(tmp_path_factory.mktemp("realtime"), "--pacing", "realtime", "--L-fx", "0.0",
                              rig=REALTIME_RIG, emulator_args=("--pacing", "realtime"))
    held, how = realtime_held(captured.run, MAX_INCOMPLETE_FRACTION)
    if not held:
        timing = captured.run.controller.get("cycle_time", {"cycles": 0})  # none if the job failed
        lateness = timing.get("sync_lateness_s") or {"p50": float("nan")}  # none if no closed-loop cycle ran
        pytest.skip(f"this machine does not hold {1 / _realtime_period_s():.0f} Hz realtime on {CHANNEL}: {how}; "
                    f"SYNC lateness p50 {1e3 * lateness['p50']:.1f} ms, "
                    f"{timing.get('deadline_misses')} deadline misses in {timing['cycles']} cycles")
    return captured


def test_realtime_on_vcan_agrees_with_lockstep_at_the_delay_it_showed(realtime, tmp_path):
    """The realtime run against lockstep with its median SYNC-to-command delay. Tolerances and
    preconditions as in the host suite's test: x within 2 % of the step (RMS), theta_y within
    25 % of its peak; 99 % of the job's cycles with their commands out before the next SYNC, no
    missed cycle in the step's transient (else a skip with what was measured)."""
    period = _realtime_period_s()
    step_at = _rig_toml(REALTIME_RIG, "controller")["scenario"]["step_at_s"]
    fits, timing = one_delay_stands_for(realtime.run.controller["cycle_time"], period,
                                        cycles_missed_in(read_trace(realtime.trace_path), step_at, TRANSIENT_S))
    if not fits:
        pytest.skip(f"the realtime run's timing is not one lockstep delay: {timing}")
    delay = realtime.run.emulator["command_delay_after_sync_s"]["p50"]
    lockstep_run = run_pair(tmp_path, "--L-fx", "0.0", "--trace", str(tmp_path / "trace.csv"), rig=REALTIME_RIG,
                            emulator_args=("--command-delay", str(delay)), bus=BUS, timeout_s=HANG_S)
    assert lockstep_run.returncode == 0, lockstep_run.stderr
    rt, ls = read_trace(realtime.trace_path), read_trace(tmp_path / "trace.csv")
    peak = lockstep_run.controller["metrics"]["true"]["theta_y"]["peak_rad"]
    assert rms_difference(rt["true_x_m"], ls["true_x_m"]) < 0.02 * 100e-6
    assert rms_difference(rt["true_theta_y"], ls["true_theta_y"]) < 0.25 * peak
    assert realtime.run.controller["metrics"]["true"]["x"]["settling_time_s"] is not None


def test_realtime_capture_shows_the_sync_period_and_counts_the_controller_reports(realtime, db):
    controller, daemon = realtime.run.controller, realtime.run.daemon
    syncs = [f.t for f in realtime.capture if f.can_id == db.get_message_by_name("SYNC").frame_id]
    assert len(syncs) == daemon["frames"]["tx"]["SYNC"] == realtime.run.emulator["sync_count"]
    assert _names(realtime.capture, db) == (Counter(daemon["frames"]["tx"]) + Counter(realtime.run.emulator["frames"]["tx"])
                                            + Counter({"CTRL_JobRequest": 1}))
    # Consecutive SYNCs are a period apart, give or take the lateness the controller measured.
    intervals = sorted(b - a for a, b in zip(syncs, syncs[1:]))
    median = intervals[len(intervals) // 2]
    lateness = controller["cycle_time"]["sync_lateness_s"]["p99"]
    assert abs(median - controller["period_s"]) <= 2 * lateness + 1e-3, (median, lateness)


# ---- faults: a daemon killed mid-run ------------------------------------------------------------


def _start_pair(tmp: Path, emulator_pacing: str) -> tuple[subprocess.Popen, subprocess.Popen]:
    """Both daemons on the 50 Hz rig, the controller in lockstep running a long step job (the
    longest the request carries), returned once the job runs. In lockstep the controller sends
    SYNC only during a job, each as soon as the last one is answered, so its commands come as
    often as a slow machine allows: a controller that cannot hold its period must not be what
    trips a watchdog here."""
    emulator = start_emulator(BUS, tmp, REALTIME_RIG, "--pacing", emulator_pacing)
    wait_for_line(tmp / "emulator.log", EMULATOR_READY, HANG_S, emulator)
    controller = start_controller(BUS, tmp, REALTIME_RIG)
    listener = BUS.open()
    try:
        host = Host(RIGS / REALTIME_RIG / "controller.toml", listener, log=lambda line: None)
        host.wait_ready(HANG_S)
        counter = host.send("step", L_fx=0.0, duration=25.0)
        host.wait(lambda s: s.job_counter == counter and s.state == "running", HANG_S, "the long step")
    finally:
        listener.shutdown()
    return emulator, controller


def test_killed_emulator_is_detected_by_its_heartbeats_before_the_stale_feedback_hold(db, tmp_path):
    """Lockstep: an unanswered SYNC would wait the feedback timeout, 20 times; the drives'
    heartbeats stop with the emulator, and the first silent cycle ends at the consumer time: the
    job ends in feedback_lost, voltage is removed, and the controller stays up, reconnecting."""
    stale_hold = _rig_toml(REALTIME_RIG, "controller")["timing"]["stale_feedback_cycles"]
    with Candump(tmp_path / "capture.log") as dump:
        emulator, controller = _start_pair(tmp_path, "lockstep")
        try:
            emulator.kill()
            wait_for_line(tmp_path / "controller.log", "waiting for nodes", HANG_S, controller)
            assert controller.poll() is None  # a daemon: it does not exit on a lost emulator
        finally:
            assert stop(controller) == 0
            stop(emulator)
    log = (tmp_path / "controller.log").read_text()
    # The drive(s) whose heartbeat expired first: the three are noticed one frame read apart
    # (hundreds of microseconds in the VM), so the first expiry may name one, two or all three.
    named = re.search(r"ended in feedback_lost: no heartbeat from ([\w, ]+) within the consumer time", log)
    assert named is not None, log
    assert set(named.group(1).split(", ")) <= {"f_x1", "f_x2", "tau_y"}
    (job,) = read_json(tmp_path / "jobs" / "daemon.json")["jobs"]
    assert job["outcome"] == "feedback_lost"
    # On the bus: the SYNCs the controller sent after the emulator's last frame, until it
    # removed voltage (controlword 0x00, "disable voltage") from the drives it could not see.
    frames = dump.frames()
    emulator_ids = {db.get_message_by_name(n).frame_id
                    for n in read_json(tmp_path / "jobs" / "daemon.json")["frames"]["rx"] if not n.startswith("CTRL_")}
    last_emulator_frame = max(i for i, f in enumerate(frames) if f.can_id in emulator_ids)
    command = db.get_message_by_name("VCM1_Command")
    disabled_at = next(i for i, f in enumerate(frames) if i > last_emulator_frame and f.can_id == command.frame_id
                       and db.decode_message(f.can_id, f.data)["Controlword"] == 0)
    unanswered = sum(f.can_id == 0x080 for f in frames[last_emulator_frame:disabled_at])
    assert 1 <= unanswered <= 2 < stale_hold, unanswered  # the silent cycle, then the one that removes voltage


def test_killed_controller_makes_every_drive_fault_on_its_watchdog(db, tmp_path):
    emulator_config = _rig_toml(REALTIME_RIG, "emulator")
    period, drives = emulator_config["timing"]["period_s"], emulator_config["drives"]
    with Candump(tmp_path / "capture.log") as dump:
        emulator, controller = _start_pair(tmp_path, "realtime")  # the drives' watchdog runs on the wall clock
        try:
            controller.kill()  # mid-job: its commands stop
            emcy_ids = {db.get_message_by_name(d["emcy"]).frame_id for d in drives.values()}
            _wait_for(lambda: emcy_ids <= {f.can_id for f in dump.frames()}, "the drives' EMCY frames")
        finally:
            stop(controller)
            assert stop(emulator) == 0
    assert set(read_json(tmp_path / "emulator.json")["drive_states"].values()) == {"FAULT"}
    frames = dump.frames()
    for name, drive in drives.items():
        command_id = db.get_message_by_name(drive["command"]["message"]).frame_id
        last_command = max(i for i, f in enumerate(frames) if f.can_id == command_id)
        emcy = db.get_message_by_name(drive["emcy"])
        after = frames[last_command:]
        emcy_at = next(i for i, f in enumerate(after) if f.can_id == emcy.frame_id)
        assert db.decode_message(emcy.frame_id, after[emcy_at].data)["ErrorCode"] == 0x8250, name  # RPDO timeout
        # Not before the watchdog's time (the drive never trips early; that it trips at the
        # first check after it is measured in the emulator's own clock: test_emulator_service).
        assert after[emcy_at].t - after[0].t >= drive["watchdog_cycles"] * period, name
        feedback = db.get_message_by_name(drive["feedback"]["message"])
        status = next(db.decode_message(f.can_id, f.data, decode_choices=False) for f in after[emcy_at:]
                      if f.can_id == feedback.frame_id)
        assert int(status[drive["feedback"]["statusword"]]) & 0x08, name  # the fault bit
        assert status[drive["feedback"]["actual"]] == 0.0, name  # output off


# ---- the README ---------------------------------------------------------------------------------


def test_the_readme_commands_for_vcan_work_as_written(tmp_path):
    """The README's vcan block, run by bash from the clone; the `sudo` lines (creating vcan0)
    are what got us here, so they are left out."""
    block = _readme_block("## Running on real SocketCAN (vcan)")
    script = "\n".join(line for line in block.splitlines() if not line.startswith("sudo "))
    results = ROOT / "results" / "vcan" / "001_step" / "results.json"  # job 1, a step, requested with cansend
    results.unlink(missing_ok=True)
    with open(tmp_path / "stdout", "w") as out, open(tmp_path / "stderr", "w") as err:
        shell = subprocess.Popen(["bash", "-c", script], stdout=out, stderr=err, cwd=ROOT, env=env(),
                                 start_new_session=True)
        try:
            assert shell.wait(timeout=HANG_S) == 0, (tmp_path / "stderr").read_text()
        finally:
            _kill_session(shell)
    assert read_json(results)["outcome"] == "completed" and read_json(results)["L_fx"] == pytest.approx(0.051)
    assert (results.parent / "plot.png").stat().st_size > 10_000
    decoded = (tmp_path / "stdout").read_text()
    for name in ("SYNC(", "VCM1_Command(", "XSENS_Position(", "THY_Feedback(", "TRUTH_Xm(", "CTRL_JobRequest(",
                 "CTRL_JobStatus("):
        assert name in decoded, name


def _readme_block(heading: str) -> str:
    section = (ROOT / "README.md").read_text().split(heading, 1)[1]
    return section.split("```sh\n", 1)[1].split("```", 1)[0].replace("\\\n", "")


def _kill_session(process: subprocess.Popen) -> None:
    """What the script left running in the background (its jobs share its session)."""
    try:
        os.killpg(process.pid, signal.SIGTERM)
    except ProcessLookupError:
        pass
    if process.poll() is None:
        process.wait(timeout=60)


# ---- the critical path's links, as measured on vcan (issue 11) -------------------------------------


def test_the_links_of_the_critical_path_are_reported_on_vcan(lockstep):
    """Both daemons report their links per cycle on socketcan too; the figures go to
    results/vcan-links.json beside the JUnit file. In this TCG VM Python runs 25-30x slower than
    on the host, so they show where a cycle's time goes there, not what realtime would be."""
    controller_links = lockstep.run.controller["cycle_time"]["links"]
    emulator_links = lockstep.run.emulator["links"]
    cycles = lockstep.run.controller["cycle_time"]["cycles"]
    for name, figures in controller_links.items():
        assert figures is not None and figures["count"] == cycles and figures["p50"] > 0, name
    for name in ("sync_to_first_answer_s", "burst_s"):
        assert emulator_links[name]["count"] == lockstep.run.emulator["sync_count"] and emulator_links[name]["p50"] > 0
    # Answer first: after the first SYNC each one finds its period already integrated.
    substeps = 10  # rigs/fine_stage/emulator.toml substeps_per_period
    assert emulator_links["ticks_integrated_at_sync"] == substeps
    out = ROOT / "results" / "vcan-links.json"
    out.parent.mkdir(exist_ok=True)
    out.write_text(json.dumps({"transport": "socketcan vcan0 (QEMU TCG VM)", "lockstep_cycles": cycles,
                               "controller": controller_links, "emulator": emulator_links}, indent=2) + "\n")
