"""The daemons as services: sd_notify readiness and watchdog, and unit files systemd accepts."""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from canwire.systemd import SystemdNotifier
from daemons import EMULATOR_READY, ROOT, RIGS, AnyBus, LeanChannel, env, read_json, stop, wait_for_line
from launcher.host import Host

UNITS = ROOT / "systemd"


@pytest.fixture
def notify_socket(tmp_path):
    path = tmp_path / "notify.sock"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(str(path))
    sock.settimeout(30)
    yield path, sock
    sock.close()


def messages(sock: socket.socket, until: str) -> list[str]:
    """Datagrams received until one contains `until`."""
    received = []
    while not received or until not in received[-1]:
        received.append(sock.recv(4096).decode())
    return received


def test_without_notify_socket_every_call_is_a_no_op():
    notifier = SystemdNotifier(environ={})
    assert not notifier.active
    notifier.ready("x"), notifier.keep_alive(), notifier.stopping()  # nothing to send to, no error


def test_ready_status_and_watchdog_at_half_the_interval(notify_socket):
    path, sock = notify_socket
    now = [100.0]
    notifier = SystemdNotifier(environ={"NOTIFY_SOCKET": str(path), "WATCHDOG_USEC": "2000000"}, clock=lambda: now[0])
    notifier.ready("emulating fine_stage")
    assert sock.recv(4096).decode() == "READY=1\nSTATUS=emulating fine_stage"
    notifier.keep_alive()
    assert sock.recv(4096).decode() == "WATCHDOG=1"
    sock.settimeout(0.05)
    now[0] += 0.99  # under half of 2 s: no ping
    notifier.keep_alive()
    with pytest.raises(socket.timeout):
        sock.recv(4096)
    now[0] += 0.02
    notifier.keep_alive()
    assert sock.recv(4096).decode() == "WATCHDOG=1"


def test_watchdog_meant_for_another_process_is_ignored(notify_socket):
    path, sock = notify_socket
    environ = {"NOTIFY_SOCKET": str(path), "WATCHDOG_USEC": "1000000", "WATCHDOG_PID": str(os.getpid() + 1)}
    SystemdNotifier(environ=environ).keep_alive()
    sock.settimeout(0.05)
    with pytest.raises(socket.timeout):
        sock.recv(4096)


@pytest.mark.processes
def test_emulator_daemon_notifies_ready_feeds_the_watchdog_and_says_stopping(tmp_path, notify_socket):
    path, sock = notify_socket
    environment = {**env(), "NOTIFY_SOCKET": str(path), "WATCHDOG_USEC": "400000"}
    command = [sys.executable, "-m", "emulator", "--config", str(RIGS / "fine_stage" / "emulator.toml"),
               *LeanChannel.fresh().args(), "--pacing", "realtime"]
    emulator = subprocess.Popen(command, stderr=open(tmp_path / "emulator.log", "w"), env=environment, cwd=ROOT)
    try:
        first = messages(sock, "READY=1")
        assert first[-1].startswith("READY=1\nSTATUS=emulating fine_stage")
        assert "WATCHDOG=1" in messages(sock, "WATCHDOG=1")[-1]
        assert "WATCHDOG=1" in messages(sock, "WATCHDOG=1")[-1]  # and again: it keeps feeding it
        emulator.send_signal(signal.SIGTERM)
        assert "STOPPING=1" in messages(sock, "STOPPING=1")[-1]
    finally:
        assert stop(emulator) == 0


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="systemd-analyze is not installed here")
def test_unit_files_pass_systemd_analyze_verify(tmp_path):
    """The units as installed in /opt/canrig, pointed at this checkout and its interpreter."""
    bin_dir = str(Path(sys.executable).parent)
    for unit in UNITS.glob("*.service"):
        text = unit.read_text().replace("/opt/canrig/.venv/bin", bin_dir).replace("/opt/canrig", str(ROOT))
        name = unit.name.replace("@.service", "@fine_stage.service")
        (tmp_path / name).write_text(text)
    units = sorted(str(p) for p in tmp_path.glob("*.service"))
    assert len(units) == 3
    done = subprocess.run(["systemd-analyze", "verify", "--man=no", *units], capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stderr.strip() == ""  # systemd only warns of unknown keys and bad values; none allowed
    # What the daemons read: the rig's configs under the instance name.
    emulator_unit = (tmp_path / "canrig-emulator@fine_stage.service").read_text()
    assert f"{ROOT}/rigs/%i/emulator.toml" in emulator_unit and (RIGS / "fine_stage" / "emulator.toml").exists()


def unit_command(unit: str, rig: str, state_dir: Path, bus: AnyBus) -> list[str]:
    """A unit's ExecStart for instance `rig`, as installed in /opt/canrig but pointed at this
    checkout, its interpreter and `state_dir`, on `bus` instead of vcan0, in lockstep."""
    line = next(l for l in (UNITS / unit).read_text().splitlines() if l.startswith("ExecStart="))
    text = (line.removeprefix("ExecStart=").replace("%i", rig).replace("/opt/canrig/.venv/bin", str(Path(sys.executable).parent))
            .replace("/opt/canrig", str(ROOT)).replace("/var/lib/canrig", str(state_dir)))
    assert "--interface socketcan --channel vcan0" in text and "--pacing realtime" in text
    # Realtime at 1 kHz does not hold on this machine (README, Timing): lockstep, same frames.
    text = text.replace("--interface socketcan --channel vcan0", " ".join(bus.args())).replace("--pacing realtime", "--pacing lockstep")
    return text.split()


JOBS = {  # two jobs in a row per rig, as a host would request them
    "fine_stage": (("step", {"L_fx": 0.051, "duration": 0.4}), ("move", {"target": 0.0, "duration": 0.4})),
    "xy_table": (("circle", {"feedrate": 1.94, "alpha": 0.5, "cross_coupling": 1.0}), ("move", {"x": 0.0, "y": 0.0})),
}


@pytest.mark.processes
@pytest.mark.parametrize("rig", ["fine_stage", "xy_table"])
def test_both_units_run_two_jobs_requested_over_the_bus_and_stop_on_sigterm(tmp_path, notify_socket, rig):
    """Both units' ExecStart (on a lean-bus channel, lockstep): the controller says READY once it holds
    the rig, feeds the watchdog while it waits for requests (no SYNC in lockstep), runs two jobs
    requested with cantools-encoded frames (what cansend would send), and SIGTERM stops both with 0."""
    path, sock = notify_socket
    bus = LeanChannel.fresh()
    state_dir = tmp_path / "state"
    environment = {**env(), "NOTIFY_SOCKET": str(path), "WATCHDOG_USEC": "400000"}
    emulator = subprocess.Popen(unit_command("canrig-emulator@.service", rig, state_dir, bus),
                                stderr=open(tmp_path / "emulator.log", "w"), env=env(), cwd=ROOT)
    controller = None
    host_bus = bus.open()
    try:
        wait_for_line(tmp_path / "emulator.log", EMULATOR_READY, 120.0, emulator)
        controller = subprocess.Popen(unit_command("canrig-controller@.service", rig, state_dir, bus),
                                      stderr=open(tmp_path / "controller.log", "w"), env=environment, cwd=ROOT)
        assert "READY=1" in messages(sock, "READY=1")[-1]
        host = Host(RIGS / rig / "controller.toml", host_bus, log=lambda line: None)
        assert host.wait_ready().state == "idle"
        assert "WATCHDOG=1" in messages(sock, "WATCHDOG=1")[-1]  # fed while idle without SYNC
        statuses = []
        for job, parameters in JOBS[rig]:
            counter = (host.last.request_counter + 1) % host.modulus
            host_bus.send(host.encode(job, counter, **parameters))
            statuses.append(host.wait(lambda s, c=counter: s.job_counter == c and s.state in ("done", "fault"), 300.0, job))
        assert "WATCHDOG=1" in messages(sock, "WATCHDOG=1")[-1]  # and still fed after them
        controller.send_signal(signal.SIGTERM)
        assert "STOPPING=1" in messages(sock, "STOPPING=1")[-1]
        assert controller.wait(timeout=30) == 0
    finally:
        host_bus.shutdown()
        if controller is not None:
            stop(controller)
        assert stop(emulator) == 0
    assert [s.state for s in statuses] == ["done", "done"] and [s.error for s in statuses] == ["none", "none"]
    assert statuses[1].job_counter == statuses[0].job_counter + 1
    for status, (job, _) in zip(statuses, JOBS[rig]):
        folder = state_dir / rig / f"{status.job_counter:03d}_{job}"
        results = read_json(folder / "results.json")
        assert results["passed"] and results["job"] == job and results["outcome"] == "completed", results["verdict"]
        assert (folder / "trace.csv").stat().st_size > 10_000
    first = read_json(state_dir / rig / f"{statuses[0].job_counter:03d}_{JOBS[rig][0][0]}" / "results.json")
    assert (state_dir / rig / f"{statuses[0].job_counter:03d}_{JOBS[rig][0][0]}" / "plot.png").stat().st_size > 10_000
    assert "metrics" in first
    daemon = read_json(state_dir / rig / "daemon.json")
    assert [j["job"] for j in daemon["jobs"]] == [job for job, _ in JOBS[rig]]
    assert "canrig controller" in (tmp_path / "controller.log").read_text()


def test_vcan_netdev_files_name_vcan0():
    assert "Kind=vcan" in (UNITS / "vcan0.netdev").read_text()
    assert "Name=vcan0" in (UNITS / "vcan0.network").read_text()
