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
from daemons import EMULATOR_READY, ROOT, RIGS, AnyBus, LeanChannel, env, read_json, start_emulator, stop, wait_for_line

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


@pytest.mark.processes
@pytest.mark.parametrize(("rig", "controller"), [("fine_stage", "canrig controller"), ("xy_table", "canrig controller")])
def test_the_controller_unit_runs_each_rigs_controller(tmp_path, rig, controller):
    bus = LeanChannel.fresh()
    emulator = start_emulator(bus, tmp_path, rig)
    try:
        wait_for_line(tmp_path / "emulator.log", EMULATOR_READY, 120.0, emulator)
        done = subprocess.run(unit_command("canrig-controller@.service", rig, tmp_path, bus), capture_output=True,
                              text=True, env=env(), cwd=ROOT, timeout=300)
    finally:
        stop(emulator)
    assert done.returncode == 0, done.stderr
    assert controller in done.stderr  # its log lines name the program
    results = read_json(tmp_path / rig / "controller.json")
    assert results["outcome"] == "completed" and "metrics" in results
    for name in ("plot.png", "trace.csv"):
        assert (tmp_path / rig / name).stat().st_size > 10_000, name


def test_vcan_netdev_files_name_vcan0():
    assert "Kind=vcan" in (UNITS / "vcan0.netdev").read_text()
    assert "Name=vcan0" in (UNITS / "vcan0.network").read_text()
