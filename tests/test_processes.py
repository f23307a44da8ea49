"""Both daemons as separate OS processes on a bus of their own (a lean-bus channel; one test on udp_multicast).

These are the integration tests: real processes, a real python-can bus crossing them,
the README's entry points. Assertions are on results, never on wall-clock durations.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import time

import can
import cantools
import pytest

from canwire.codec import BusCodec, load_dbc
from canwire.crc8 import crc8_sae_j1850
from daemons import (
    REALTIME_RATES,
    ROOT,
    DaemonPair,
    LeanChannel,
    UdpBus,
    env,
    read_json,
    cycles_missed_in,
    read_trace,
    one_delay_stands_for,
    realtime_held,
    rms_difference,
    run_pair,
    start_controller,
    tolerant_configs,
    start_emulator,
    stop,
    wait_for_line,
)

pytestmark = pytest.mark.processes
SHORT = ("--duration", "0.4")
JUNK_SPACING_S = 0.004


def metrics(results: dict, source: str = "true") -> dict:
    return results["metrics"][source]


def test_step_scenario_runs_over_two_processes(tmp_path):
    run = run_pair(tmp_path, "--L-fx", "0.0", "--plot", str(tmp_path / "step.png"), "--json")
    assert run.returncode == 0, run.stderr
    results = run.controller
    assert results["outcome"] == "completed"
    x, theta = metrics(results)["x"], metrics(results)["theta_y"]
    assert x["settling_time_s"] is not None and abs(x["final_error"]) < x["settle_band_m"]
    assert 0 < theta["peak_rad"] < 1e-3  # the x step couples into the pitch, and the loop holds it
    assert theta["settling_time_s"] is not None
    assert (tmp_path / "step.png").stat().st_size > 10_000
    # --json prints the same object the results file holds
    assert run.stdout.strip().startswith("{") and '"outcome": "completed"' in run.stdout
    # Every SYNC the controller daemon sent (connect, enable, the job, the disable at SIGTERM)
    # reached the emulator, and nothing was corrupted; the job's results count its own cycles.
    assert run.emulator["frames"]["rx"]["SYNC"] == run.daemon["frames"]["tx"]["SYNC"] == run.daemon["total_cycles"]
    assert results["frames"]["tx"]["SYNC"] == results["cycle_time"]["cycles"] == 1000
    assert results["passed"] and results["verdict"].startswith("step 100 um at L_fx = 0 m")
    assert results["frames"]["errors_total"] == 0 and run.emulator["frames"]["errors_total"] == 0
    assert set(run.emulator["drive_states"].values()) == {"SWITCH_ON_DISABLED"}  # clean disable
    assert run.emulator_returncode == 0  # SIGTERM: a clean stop, its report written
    assert results["bus_load"]["percent"] > results["bus_load"]["percent_without_evaluation_frames"] > 0


def test_lockstep_runs_are_bit_identical(tmp_path):
    traces = []
    for name in ("first", "second"):
        run = run_pair(tmp_path / name, *SHORT, "--L-fx", "0.051", "--trace", str(tmp_path / f"{name}.csv"))
        assert run.returncode == 0, run.stderr
        traces.append((tmp_path / f"{name}.csv").read_bytes())
    assert len(traces[0].splitlines()) == 401  # header + 0.4 s at 1 kHz
    assert traces[0] == traces[1]


def test_lockstep_run_is_bit_identical_over_udp_multicast(tmp_path):
    """python-can's udp_multicast still carries both daemons through the same flags
    (--channel GROUP --port P), and the transport changes nothing in the run."""
    traces = []
    for name, bus in (("lean", LeanChannel.fresh()), ("udp", UdpBus.fresh())):
        run = run_pair(tmp_path / name, *SHORT, "--L-fx", "0.051", "--trace", str(tmp_path / f"{name}.csv"), bus=bus)
        assert run.returncode == 0, run.stderr
        assert run.controller["frames"]["errors_total"] == 0
        traces.append((tmp_path / f"{name}.csv").read_bytes())
    assert traces[0] == traces[1]


def test_second_dbc_variant_needs_no_code_change(tmp_path):
    """Other IDs (extended), byte order (Motorola), factors and names: only the rig config differs."""
    main = run_pair(tmp_path / "main", "--L-fx", "0.033")
    variant = run_pair(tmp_path / "variant", "--L-fx", "0.033", rig="fine_stage_variant")
    assert main.returncode == 0 and variant.returncode == 0, variant.stderr
    variant_db = load_dbc(str(ROOT / "dbc" / "fine_stage_variant_fd.dbc"))
    # Every message on extended IDs but NMT, whose standard ID 0x000 CiA 301 fixes.
    assert all(m.is_extended_frame for m in variant_db.messages if m.name != "NMT")
    assert set(variant.controller["frames"]["tx"]) == {"StageSync", "AxisX1_Cmd", "AxisX2_Cmd", "AxisRy_Cmd", "HostJobSts", "CtrlHb"}
    assert variant.controller["frames"]["errors_total"] == 0
    m, v = metrics(main.controller), metrics(variant.controller)
    # Only the quantisation of the command (2 mN vs 1 mN) and of the sensors differs.
    assert v["x"]["overshoot_percent"] == pytest.approx(m["x"]["overshoot_percent"], abs=0.05)
    assert v["theta_y"]["peak_rad"] == pytest.approx(m["theta_y"]["peak_rad"], rel=0.02)
    assert v["x"]["settling_time_s"] == pytest.approx(m["x"]["settling_time_s"], abs=0.003)


def test_precompensator_matches_thrust_distribution_at_the_same_virtual_point(tmp_path):
    """Eq (25): a fixed split (L_phys = 0) plus k21 = 0.033 acts like a split placed at 0.033 m."""
    split = run_pair(tmp_path / "split", "--L-fx", "0.033")
    precompensated = run_pair(tmp_path / "k21", "--L-fx", "0.033", "--decoupling", "precompensator")
    assert split.returncode == 0 and precompensated.returncode == 0, precompensated.stderr
    design = precompensated.controller["design"]
    assert design["k21"] == pytest.approx(0.033) and design["thrust_ratio_a"] == pytest.approx(0.021 / 0.099)
    s, k = metrics(split.controller), metrics(precompensated.controller)
    # Equal on the linear model; what is left is the nonlinearity and the quantisation.
    assert k["theta_y"]["peak_rad"] == pytest.approx(s["theta_y"]["peak_rad"], rel=0.01)
    assert k["x"]["overshoot_percent"] == pytest.approx(s["x"]["overshoot_percent"], abs=0.02)


def test_sigint_stops_the_emulator_cleanly(tmp_path):
    emulator = start_emulator(LeanChannel.fresh(), tmp_path)
    wait_for_line(tmp_path / "emulator.log", "emulating")
    assert stop(emulator, signal.SIGINT) == 0
    assert read_json(tmp_path / "emulator.json")["sync_count"] == 0
    assert "stopping on SIGINT" in (tmp_path / "emulator.log").read_text()


# A DBC edit on one side only, SIGTERM and a killed emulator: tests/test_daemon.py (the
# controller is a daemon that stays up, reports and reconnects).


def test_bad_frames_from_a_third_node_change_nothing(tmp_path):
    """Junk on the bus during a lockstep job: counted by both daemons, trace bit-identical."""
    clean = run_pair(tmp_path / "clean", *SHORT, "--trace", str(tmp_path / "clean.csv"))
    assert clean.returncode == 0, clean.stderr
    injector = None
    emulator_config, controller_config = tolerant_configs(tmp_path / "configs")
    with DaemonPair(tmp_path / "dirty", emulator_args=("--config", str(emulator_config)),
                    config=controller_config) as pair:
        pair.host.wait_ready()
        counter = pair.host.send("step", L_fx=0.0, duration=float(SHORT[1]))
        injector = pair.bus.open()
        try:
            _inject_junk(injector, lambda: (s := pair.host.last) is not None and s.job_counter == counter
                         and s.state in ("done", "fault"), pair.host)
        finally:
            injector.shutdown()
        status = pair.host.last
    assert status.state == "done" and status.error == "none"
    folder = pair.folder(counter, "step")
    assert (folder / "trace.csv").read_bytes() == (tmp_path / "clean.csv").read_bytes()
    emulator_errors = read_json(tmp_path / "dirty" / "emulator.json")["frames"]["errors"]
    controller_errors = read_json(folder / "results.json")["frames"]["errors"]
    for kind in ("unknown_id", "wrong_length", "bad_crc", "out_of_range"):
        assert emulator_errors.get(kind, 0) > 0, kind
    assert emulator_errors.get("repeated_counter", 0) + emulator_errors.get("stale_counter", 0) > 0
    assert controller_errors.get("bad_crc", 0) > 0 and controller_errors.get("wrong_length", 0) > 0
    # The junk on each one's own IDs (commands for the controller, sensors for the emulator).
    assert emulator_errors.get("foreign_on_own_id", 0) > 0 and controller_errors.get("foreign_on_own_id", 0) > 0
    assert pair.emulator_returncode == 0  # tolerated: no bus fault


def test_a_second_controller_on_the_bus_is_a_bus_fault_for_both_controllers(tmp_path):
    """A second controller joins a bus during a job: the first sees a frame on one of its own
    IDs (the second's status, SYNC or commands) and ends the job in bus_fault; the second sees
    the first's and goes to fault. The emulator counts the interleaved command counters (a
    fault of its own only if they last: tests/test_bus_fault.py) and exits 1 exactly if so."""
    with DaemonPair(tmp_path) as pair:
        pair.host.wait_ready()
        pair.host.send("step", L_fx=0.0, duration=20.0)
        pair.host.wait(lambda s: s.state == "running", 60.0, "running")
        (tmp_path / "second_home").mkdir()
        second = start_controller(pair.bus, tmp_path / "second_home")
        try:
            wait_for_line(tmp_path / "controller.log", "ended in bus_fault", 60.0)
            wait_for_line(tmp_path / "second_home" / "controller.log", "bus fault", 60.0)
        finally:
            second_returncode = stop(second)
    assert "a second producer on the bus" in (tmp_path / "controller.log").read_text()
    assert "state: fault" in (tmp_path / "second_home" / "controller.log").read_text()
    assert second_returncode == 0  # a daemon stops on SIGTERM; its fault is in its log and status
    report = read_json(tmp_path / "emulator.json")
    assert (pair.emulator_returncode == 1) == (report["bus_fault_count"] > 0)


def test_another_node_on_an_emulator_s_own_id_faults_its_drives_and_it_exits_1(tmp_path):
    """A frame on the emulator's sensor ID from another node (a second emulator, a stray tool):
    every drive faults with EMCY 0x8150 (CAN-ID collision), the controller's job ends in
    drive_fault naming it, and the emulator's report and exit status say so."""
    with DaemonPair(tmp_path) as pair:
        pair.host.wait_ready()
        pair.host.send("step", L_fx=0.0, duration=20.0)
        pair.host.wait(lambda s: s.state == "running", 60.0, "running")
        db = load_dbc(str(ROOT / "dbc" / "fine_stage_fd.dbc"))
        stray = BusCodec(db, [], ["XSENS_Position"], "AliveCounter", "CRC")
        injector = pair.bus.open()
        try:
            injector.send(stray.encode("XSENS_Position", {"Position": 0.0}))
            status = pair.host.wait(lambda s: s.state == "fault", 60.0, "fault")
        finally:
            injector.shutdown()
    assert status.error == "drive_fault"
    assert "code 0x8150" in (tmp_path / "controller.log").read_text()
    report = read_json(tmp_path / "emulator.json")
    assert report["bus_fault_count"] == 1 and "XSENS_Position" in report["bus_faults"][0]
    assert report["frames"]["errors"]["foreign_on_own_id"] == 1
    assert pair.emulator_returncode == 1


def _inject_junk(bus: can.BusABC, done, host) -> None:
    """While the controller's job runs (until `done()`, the host's last status says so), one bad
    frame of a rotating kind every few ms.

    Genuine commands come about every millisecond, so no two junk frames land between two
    genuine ones on one ID (three counter rejects in a row would rightly resync the receiver).
    """
    db = load_dbc(str(ROOT / "dbc" / "fine_stage_fd.dbc"))  # the rig's: its PDOs are CAN FD frames
    command = db.get_message_by_name("VCM1_Command")
    sensor = db.get_message_by_name("XSENS_Position")
    forger = BusCodec(db, [], ["VCM1_Command", "XSENS_Position"], "AliveCounter", "CRC")
    last_genuine: can.Message | None = None
    kinds = ["unknown", "short", "bad_crc", "replay", "range", "sensor_crc", "sensor_short"]
    k = 0
    next_junk = time.monotonic()
    while not done():
        host.poll(0.0)  # the status frames the host's own bus received meanwhile
        frame = bus.recv(timeout=0.001)
        if frame is not None and frame.arbitration_id == command.frame_id and not frame.is_extended_id:
            last_genuine = frame
        if time.monotonic() < next_junk:
            continue
        next_junk += JUNK_SPACING_S
        kind = kinds[k % len(kinds)]
        k += 1
        good = forger.encode("VCM1_Command", {"Controlword": 0x0F, "ForceSetpoint": 1.0})
        if kind == "unknown":
            junk = can.Message(arbitration_id=0x123, is_extended_id=False, data=bytes(6))
        elif kind == "short":
            junk = can.Message(arbitration_id=command.frame_id, is_extended_id=False, data=bytes(good.data)[:3],
                               is_fd=True)
        elif kind == "bad_crc":
            junk = can.Message(arbitration_id=command.frame_id, is_extended_id=False, is_fd=True,
                               data=bytes(good.data[:5]) + bytes([good.data[5] ^ 0x5A]))
        elif kind == "replay" and last_genuine is not None:
            junk = last_genuine  # its counter is the current one or behind: repeated or stale
        elif kind == "range":
            data = command.encode({"Controlword": 0x0F, "ForceSetpoint": 31000, "AliveCounter": 0, "CRC": 0},
                                  scaling=False, strict=False)
            junk = _with_crc(command, data)
        elif kind == "sensor_crc":
            good = forger.encode("XSENS_Position", {"Position": 0.0})
            junk = can.Message(arbitration_id=sensor.frame_id, is_extended_id=False, is_fd=True,
                               data=bytes(good.data[:5]) + bytes([good.data[5] ^ 0x01]))
        elif kind == "sensor_short":
            junk = can.Message(arbitration_id=sensor.frame_id, is_extended_id=False, data=bytes(2), is_fd=True)
        else:
            continue
        bus.send(junk)


def _with_crc(message: cantools.database.can.Message, data: bytes) -> can.Message:
    crc_only = message.encode({**{s.name: 0 for s in message.signals}, "CRC": crc8_sae_j1850(data)},
                              scaling=False, strict=False)
    return can.Message(arbitration_id=message.frame_id, is_extended_id=False, is_fd=message.is_fd,
                       data=bytes(a | b for a, b in zip(data, crc_only)))


@pytest.mark.parametrize("daemon", ["emulator", "controller"])
def test_bad_config_fails_at_start_with_one_line(tmp_path, daemon):
    broken = tmp_path / "broken.toml"
    source = (ROOT / "rigs" / "fine_stage" / f"{daemon}.toml").read_text()
    broken.write_text(source.replace('dbc = "../../dbc/fine_stage_fd.dbc"', f'dbc = "{ROOT}/dbc/fine_stage_fd.dbc"')
                      .replace('plant = "plant.toml"', f'plant = "{ROOT}/rigs/fine_stage/plant.toml"')
                      .replace('message = "SYNC"', 'message = "NO_SUCH_SYNC"'))
    done = subprocess.run([*_daemon(daemon), "--config", str(broken)], capture_output=True, text=True,
                          env=env(), cwd=tmp_path, timeout=60)
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"canrig {daemon}: error:") and "NO_SUCH_SYNC" in lines[0]


@pytest.mark.parametrize("daemon", ["emulator", "controller"])
def test_missing_bus_fails_at_start_with_one_line(tmp_path, daemon):
    config = ROOT / "rigs" / "fine_stage" / f"{daemon}.toml"
    done = subprocess.run([*_daemon(daemon), "--config", str(config), "--interface", "socketcan",
                           "--channel", "canrig_none0"], capture_output=True, text=True, env=env(), timeout=60)
    assert done.returncode == 3
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "cannot open CAN bus socketcan:canrig_none0" in lines[0]


def _daemon(name: str) -> list[str]:
    return [sys.executable, "-m", name]


REALTIME_ATTEMPTS = 3
MAX_INCOMPLETE_FRACTION = 0.03  # beyond this the realtime run is no longer the plant under the law
STEP_AT_S = 0.1
TRANSIENT_S = 0.1  # the rise and overshoot of x (it settles within 2 % in about 60 ms)
# The wrong delay that the matched one must beat: 4 ms later at both rates (the 250 Hz period). At
# 1 kHz one period (1 ms) is within the realtime loop's own scatter: measured there, lockstep 1 ms
# later was only 2.4x (x) and 3.0x (theta_y) further away; 4 ms later, 12-106x (five runs).
MISMATCHED_DELAY_S = 0.004


@pytest.mark.parametrize("rate", REALTIME_RATES)
def test_realtime_and_lockstep_agree_when_their_delays_agree(tmp_path, rate):
    """Realtime first; then lockstep with the SYNC-to-command delay the realtime run showed.

    Tolerances: realtime jitters (the delay's p99 is several times its median here), so the
    trajectories are compared, not bit for bit: x within 2 % of the step (RMS), theta_y within
    25 % of its peak (RMS). Measured on this machine under load at 250 Hz: 0.5 % and 7 %. The
    step comes late (0.1 s), after the first cycles in which a cold process may answer late.

    The precondition on the machine (retried, then a skip that says what it measured): few
    incomplete cycles, 99 % of the job's cycles with their commands out before the next SYNC
    (a command in the next period is one that no single lockstep delay stands for), and no
    incomplete cycle in the step's transient. One CI run drifted to 3.1 % in x (its delays were
    not reported); a run here to 2.35 % with its delays within the period and only 2 incomplete
    cycles, one of them the step's own: the law then held its command, the whole rise came a
    period late, and no lockstep run, which never misses a cycle, can be that experiment.

    And the delay is what makes them agree: lockstep with the delay 4 ms longer is at least three
    times further from the realtime run (measured here: 15-30 times at 250 Hz, 12-106 at 1 kHz).
    """
    period, busy_poll = REALTIME_RATES[rate]
    config = tmp_path / "controller.toml"
    config.write_text(f'extends = "{ROOT / "rigs" / "fine_stage" / "controller.toml"}"\n'
                      f"[scenario]\nstep_at_s = {STEP_AT_S}\nduration_s = 1.0\n")
    common = ("--period", str(period), "--L-fx", "0.0")
    for _attempt in range(REALTIME_ATTEMPTS):  # a precondition on the machine, retried; never the assertions
        realtime = run_pair(tmp_path / "rt", *common, "--pacing", "realtime", *busy_poll, "--trace", str(tmp_path / "rt.csv"),
                            emulator_args=("--pacing", "realtime", "--period", str(period), *busy_poll),
                            controller_config=config)
        held, how = realtime_held(realtime, MAX_INCOMPLETE_FRACTION)
        if held:
            missed = cycles_missed_in(read_trace(tmp_path / "rt.csv"), STEP_AT_S, TRANSIENT_S)
            held, timing = one_delay_stands_for(realtime.controller["cycle_time"], period, missed)
            how = f"{how}, {timing}"
        if held:
            break
    else:
        pytest.skip(f"machine too loaded to hold {1 / period:.0f} Hz realtime in "
                    f"{REALTIME_ATTEMPTS} attempts; last: {how}")
    delay = realtime.emulator["command_delay_after_sync_s"]["p50"]
    lockstep = run_pair(tmp_path / "ls", *common, "--trace", str(tmp_path / "ls.csv"),
                        emulator_args=("--period", str(period), "--command-delay", str(delay)),
                        controller_config=config)
    late = run_pair(tmp_path / "late", *common, "--trace", str(tmp_path / "late.csv"),
                    emulator_args=("--period", str(period), "--command-delay", str(delay + MISMATCHED_DELAY_S)),
                    controller_config=config)
    assert lockstep.returncode == 0 and late.returncode == 0, lockstep.stderr + late.stderr
    rt, ls, off = (read_trace(tmp_path / f"{name}.csv") for name in ("rt", "ls", "late"))
    step = lockstep.controller["metrics"]["true"]
    assert rms_difference(rt["true_x_m"], ls["true_x_m"]) < 0.02 * 100e-6, f"realtime run: {how}"
    assert rms_difference(rt["true_theta_y"], ls["true_theta_y"]) < 0.25 * step["theta_y"]["peak_rad"], f"realtime run: {how}"
    for signal_name in ("true_x_m", "true_theta_y"):
        matched, mismatched = rms_difference(rt[signal_name], ls[signal_name]), rms_difference(rt[signal_name], off[signal_name])
        assert 3 * matched < mismatched, signal_name
