"""The controller as a daemon (processes on udp_multicast): several jobs in a row against one
emulator, bad requests refused with their error code while it keeps holding, an emulator
restart survived without restarting the controller, progress while waiting for nodes, SIGTERM.
No test asserts a wall-clock duration: they wait for log lines and statuses, generously."""

from __future__ import annotations

import signal
import time

import numpy as np
import pytest

from daemons import (
    DaemonPair,
    UdpBus,
    read_json,
    read_trace,
    start_controller,
    start_emulator,
    stop,
    wait_for_any_line,
    wait_for_line,
    EMULATOR_READY,
    RIGS,
)
import can

from canwire.crc8 import crc8_sae_j1850
from launcher.host import Host

def raw_request(host: Host, code: int, counter: int) -> can.Message:
    """A request with a job code the DBC has no layout for, as one would type it into cansend:
    the reset frame with another first byte (the job code) and the CRC (last byte) recomputed."""
    data = bytearray(host.encode("reset", counter).data)
    data[0], data[7] = code, 0
    data[7] = crc8_sae_j1850(bytes(data))
    return can.Message(arbitration_id=0x210, is_extended_id=False, data=bytes(data))

pytestmark = pytest.mark.processes
STEP_M = 100e-6


def test_several_jobs_in_a_row_against_one_emulator(tmp_path):
    """step, move back, step again: each from where the last left the stage, each done, each in
    its own folder; the request counter goes up by one per job."""
    with DaemonPair(tmp_path) as pair:
        first, r1 = pair.job("step", L_fx=0.0, duration=0.4)
        back, r2 = pair.job("move", target=0.0, duration=0.4)
        again, r3 = pair.job("step", L_fx=0.051, duration=0.4)
        pid = pair.controller.pid
    assert [s.state for s in (first, back, again)] == ["done"] * 3
    assert [s.job_counter for s in (back, again)] == [first.job_counter + 1, first.job_counter + 2]
    assert all(s.error == "none" and s.progress == 100 for s in (first, back, again))
    assert pair.controller_returncode == 0
    # The move started from the first step's target and came back to 0; the second step from there.
    assert r2["start_x_m"] == pytest.approx(STEP_M) and abs(r2["final_error_m"]) < 2e-9
    assert r3["start_x_m"] == pytest.approx(0.0) and r3["L_fx"] == pytest.approx(0.051)
    for r in (r1, r3):
        x = r["metrics"]["true"]["x"]
        assert x["settling_time_s"] is not None and abs(x["final_error"]) < x["settle_band_m"], r["verdict"]
    trace = read_trace(pair.folder(back.job_counter, "move") / "trace.csv")
    assert trace["measured_x_m"][0] == pytest.approx(STEP_M, abs=5e-9)  # held at the first step's end
    daemon = read_json(tmp_path / "jobs" / "daemon.json")
    assert [j["job"] for j in daemon["jobs"]] == ["step", "move", "step"] and all(j["passed"] for j in daemon["jobs"])
    # The whole daemon's SYNCs all reached the emulator (one process, one E2E sequence throughout).
    assert read_json(tmp_path / "emulator.json")["frames"]["rx"]["SYNC"] == daemon["frames"]["tx"]["SYNC"]
    assert f"{pid}" and daemon["reconnects"] == 0


def test_bad_requests_are_refused_with_their_error_code_and_the_stage_stays_held(tmp_path):
    with DaemonPair(tmp_path) as pair:
        host = pair.host
        done, _ = pair.job("step", L_fx=0.0, duration=0.4)
        refusals = {}
        host.bus.send(raw_request(host, 9, done.request_counter + 1))  # a code without a job in the DBC
        refusals["unknown job"] = host.wait(lambda s: s.error != "none", 10.0, "unknown job")
        for label, job, parameters in (
            ("amplitude out of range", "step", {"amplitude": 2e-3, "L_fx": 0.0}),  # above 1 mm
            ("unreachable L_fx", "step", {"L_fx": 0.15}),  # outside the two VCMs: no thrust split
        ):
            counter = host.send(job, **parameters)
            status = host.wait(lambda s, c=counter: s.request_counter == c, 10.0, label)
            refusals[label] = status
        # The same counter again: a repeated frame must not start anything.
        repeated = host.send("step", counter=status.request_counter, L_fx=0.0)
        after_repeat = host.wait(lambda s: s.error != "parameter_out_of_range", 10.0, "bad_counter")
        # A request while a job runs.
        long_step = host.send("step", L_fx=0.0, duration=5.0)
        host.wait(lambda s: s.job_counter == long_step and s.state == "running", 30.0, "running")
        busy = host.send("move", target=0.0)
        while_running = host.wait(lambda s: s.request_counter == busy, 10.0, "busy")
        finished = host.wait(lambda s: s.job_counter == long_step and s.state == "done", 300.0, "long step done")
        second = read_json(pair.folder(long_step, "step") / "results.json")
        # Still holding where it was: a move to the held target starts there and stays there.
        held, moved = pair.job("move", target=2 * STEP_M, duration=0.2)
    assert {k: s.error for k, s in refusals.items()} == {
        "unknown job": "unknown_job", "amplitude out of range": "parameter_out_of_range",
        "unreachable L_fx": "parameter_out_of_range"}
    # Refused requests change neither the state nor the job the status describes.
    assert all(s.state == "done" and s.job_counter == done.job_counter for s in refusals.values())
    assert after_repeat.error == "bad_counter" and after_repeat.job_counter == done.job_counter and repeated is not None
    assert while_running.error == "busy" and while_running.state == "running" and while_running.job_counter == long_step
    assert finished.error == "none" and held.state == "done" and held.error == "none"
    # The second step, from 100 um with the holding PIDs going on (bumpless), has the first's
    # transient: the same plant, the same law state up to the held offset.
    first_x, second_x = (read_json(pair.folder(c, "step") / "results.json")["metrics"]["true"]["x"]
                         for c in (done.job_counter, long_step))
    assert second["start_x_m"] == pytest.approx(STEP_M)
    assert second_x["overshoot_percent"] == pytest.approx(first_x["overshoot_percent"], abs=0.02)
    assert second_x["settling_time_s"] == pytest.approx(first_x["settling_time_s"], abs=0.003)
    # The long step went from the first step's 100 um to 200 um; the move after it held 200 um.
    assert moved["start_x_m"] == pytest.approx(2 * STEP_M)
    x = read_trace(pair.folder(held.job_counter, "move") / "trace.csv")["measured_x_m"]
    assert np.all(np.abs(x - 2 * STEP_M) < 5e-9), np.abs(x - 2 * STEP_M).max()
    log = (tmp_path / "controller.log").read_text()
    for text in ("refused (unknown_job)", "refused (parameter_out_of_range)", "refused (busy)", "refused (bad_counter)"):
        assert text in log, text


def test_an_emulator_restart_is_survived_without_restarting_the_controller(tmp_path):
    """Lockstep: the killed emulator's heartbeats stop, and the idle controller's heartbeat
    consumer (0.5 s) notices before the new one's boot-up (which would tell it too); it
    reconnects (status connecting), re-enables, and the same process runs the next job."""
    with DaemonPair(tmp_path) as pair:
        before, _ = pair.job("step", L_fx=0.0, duration=0.4)
        pid = pair.controller.pid
        pair.restart_emulator()
        states = []
        pair.host.wait(lambda s: states.append(s.state) or s.state == "connecting", 60.0, "connecting")
        ready = pair.host.wait_ready()
        after, results = pair.job("step", L_fx=0.0, duration=0.4)
        assert pair.controller.pid == pid and pair.controller.poll() is None
    assert before.state == ready.state == after.state == "done" and after.job_counter == before.job_counter + 1
    # A fresh plant: the same step gives the same result as the first.
    first = read_json(pair.folder(before.job_counter, "step") / "results.json")
    assert results["metrics"]["true"] == first["metrics"]["true"]
    log = (tmp_path / "controller.log").read_text()
    assert "no heartbeat from f_x1, f_x2, tau_y within the consumer time" in log or "announced a boot-up" in log
    assert read_json(tmp_path / "jobs" / "daemon.json")["reconnects"] == 1
    assert pair.controller_returncode == 0


def test_a_hold_lost_while_the_report_is_written_leaves_the_job_done_then_reconnects(tmp_path):
    """Realtime (250 Hz): the emulator dies after the step's last cycle, while the job's report is
    computed beside the hold. The job's cycles and results are complete, so the job ends done
    with its verdict; the hold's loss follows as the daemon's own fault (feedback_lost, then
    connecting), and the drives were shut down at once."""
    realtime = ("--pacing", "realtime", "--period", "0.004")
    with DaemonPair(tmp_path, controller_args=realtime, emulator_args=realtime) as pair:
        pair.host.wait_ready()
        counter = pair.host.send("step", L_fx=0.0, duration=0.4)
        ending = wait_for_any_line(tmp_path / "controller.log", ("job completed: ",
                                                                  "job feedback_lost:"), 60.0)
        if ending != 0:  # the loop was lost inside the job: not this case
            pytest.skip("the machine did not hold 250 Hz realtime through the step")
        pair.emulator.kill()
        seen = []
        done = pair.host.wait(lambda s: s.job_counter == counter and s.state in ("done", "fault"), 60.0,
                              "ending the job", seen.append)
        lost = pair.host.wait(lambda s: s.state == "connecting", 60.0, "connecting")
    results = read_json(pair.folder(counter, "step") / "results.json")
    assert done.state == "done" and done.error == "none", seen
    assert results["state"] == "done" and results["metrics"]["true"]["x"]["settling_time_s"] is not None
    assert lost.error == "feedback_lost"
    log = (tmp_path / "controller.log").read_text()
    assert "feedback_lost while job 1's report was written" in log


def test_a_killed_emulator_in_realtime_is_reported_and_a_new_one_taken_up(tmp_path):
    """Realtime (250 Hz): feedback stops, the controller removes voltage, reports feedback_lost
    with the status connecting, and takes up the new emulator on its own."""
    realtime = ("--pacing", "realtime", "--period", "0.004")
    with DaemonPair(tmp_path, controller_args=realtime, emulator_args=realtime) as pair:
        pair.host.wait_ready()
        pair.emulator.kill()
        lost = pair.host.wait(lambda s: s.state == "connecting", 60.0, "connecting")
        wait_for_line(tmp_path / "controller.log", "waiting for nodes", 60.0)
        pair.restart_emulator(*realtime)
        ready = pair.host.wait_ready()
        status, results = pair.job("move", target=10e-6, duration=0.4)
    assert lost.error == "feedback_lost" and ready.state in ("idle", "done")
    if status.error == "feedback_lost":  # the controller then reconnects again, which is what it should
        pytest.skip(f"the machine did not hold 250 Hz realtime through the move: {status.error}")
    assert status.state == "done" and status.error == "none"
    assert abs(results["final_error_m"]) < 2e-7
    log = (tmp_path / "controller.log").read_text()
    assert "feedback_lost: no valid feedback from" in log and "missing" in log


def test_progress_while_waiting_for_nodes_then_ready(tmp_path):
    """The controller first: it says which nodes answer and which are missing, until they come."""
    bus = UdpBus.fresh()
    controller = start_controller(bus, tmp_path, "fine_stage")
    emulator = None
    host_bus = bus.open()
    try:
        wait_for_line(tmp_path / "controller.log", "waiting for nodes: answering none; missing f_x1, f_x2, tau_y, x_m, theta_y", 120.0, controller)
        host = Host(RIGS / "fine_stage" / "controller.toml", host_bus, log=lambda line: None)
        assert host.wait(lambda s: True, 10.0, "at all").state == "connecting"
        emulator = start_emulator(bus, tmp_path)
        wait_for_line(tmp_path / "emulator.log", EMULATOR_READY, 120.0, emulator)
        assert host.wait_ready().state == "idle"
        host.bus.send(raw_request(host, 5, 1))  # code 5: not a fine-stage job
        assert host.wait(lambda s: s.error != "none", 10.0, "a refusal").error == "unknown_job"
    finally:
        host_bus.shutdown()
        assert stop(controller) == 0
        if emulator is not None:
            stop(emulator)


def test_sigterm_disables_the_drives_and_exits_0(tmp_path):
    with DaemonPair(tmp_path) as pair:
        pair.host.wait_ready()
        assert stop(pair.controller, signal.SIGTERM) == 0
    log = (tmp_path / "controller.log").read_text()
    assert "all drives disabled" in log and "stopped after 0 job(s)" in log
    assert read_json(tmp_path / "emulator.json")["drive_states"] == {
        "vcm_x1": "SWITCH_ON_DISABLED", "vcm_x2": "SWITCH_ON_DISABLED", "theta_y": "SWITCH_ON_DISABLED"}
    assert read_json(tmp_path / "jobs" / "daemon.json")["jobs"] == []


def test_a_dbc_edit_on_one_side_only_keeps_the_controller_connecting(tmp_path):
    """The emulator on the variant DBC, the controller on the main one: nothing valid arrives;
    the controller stays up saying so (no_answer, trying again) until SIGTERM."""
    bus = UdpBus.fresh()
    emulator = start_emulator(bus, tmp_path, "fine_stage_variant")
    try:
        wait_for_line(tmp_path / "emulator.log", EMULATOR_READY, 120.0, emulator)
        controller = start_controller(bus, tmp_path, "fine_stage")
        wait_for_line(tmp_path / "controller.log", "still connecting: no answer to SYNC from", 120.0, controller)
        assert stop(controller) == 0
    finally:
        stop(emulator)
    emulator_frames = read_json(tmp_path / "emulator.json")["frames"]
    # Only the NMT frame, whose identifier and layout CiA 301 fixes, is the same on both DBCs.
    assert emulator_frames["errors"]["unknown_id"] > 0 and set(emulator_frames["rx"]) == {"NMT"}


def test_a_second_controller_resets_the_used_emulator_and_repeats_the_first_run(tmp_path):
    """NMT reset node to every node at connect (issue 15): a controller started against an
    emulator that already ran starts from the plant's initial state and, in lockstep, repeats the
    first controller's move bit for bit. One with `reset_on_connect = false` starts where the
    last one left the rig."""
    as_found = tmp_path / "controller_as_found.toml"
    as_found.write_text(f'extends = "{RIGS / "fine_stage" / "controller.toml"}"\n\n[nmt]\nreset_on_connect = false\n')
    runs = []  # (results, trace) of each controller's move: a new controller's job counter starts anew
    with DaemonPair(tmp_path) as pair:
        for config in (None, None, as_found):
            if runs:
                assert pair.restart_controller(config) == 0
            pair.host.wait_ready()
            status, results = pair.job("move", target=10e-6, duration=0.4)
            assert status.error == "none"
            runs.append((results, read_trace(pair.folder(status.job_counter, "move") / "trace.csv")))
    (first, first_trace), (second, second_trace), (third, third_trace) = runs
    assert first["rig_reset"] == second["rig_reset"] == {"nmt_reset_at_connect": True, "drives_without_boot_up": [],
                                                          "jobs_since": 0}
    assert third["rig_reset"]["nmt_reset_at_connect"] is False
    assert first["initial_state"] == second["initial_state"]
    for column in first_trace:
        assert np.array_equal(first_trace[column], second_trace[column], equal_nan=True), column
    # The third starts where the second controller's shutdown left the stage (its flexures pull
    # it back towards 0 meanwhile, but not to the power-up state), and so runs another move.
    assert third["initial_state"] != first["initial_state"]
    assert not np.array_equal(first_trace["true_x_m"], third_trace["true_x_m"])
    emulator = read_json(tmp_path / "emulator.json")
    # the emulator's start, then one power cycle per resetting controller, each from the same state
    assert [p["cause"] for p in emulator["power_ups"]] == ["start", "nmt reset_node", "nmt reset_node"]
    assert all(p["plant_state"] == emulator["power_ups"][0]["plant_state"] for p in emulator["power_ups"])
    # A reset makes the emulator forget the last controller's counters: only the third, which
    # does not reset, costs a skipped counter on its first SYNC and on each drive's first command.
    # Each new controller's boot-up heartbeat (its counter from 0) is one stale counter: the
    # emulator consumes the controller's heartbeat, and follows its new counter from there.
    assert emulator["frames"]["errors"] == {"skipped_counter": 4, "stale_counter": 2}
    assert emulator["frames"]["errors_by_id"]["0x710"] == 2


def test_the_drives_fault_when_the_controller_dies_and_not_when_it_stops(tmp_path):
    """The emulated drives consume the controller's heartbeat: a controller stopped with SIGTERM
    signs off (its last heartbeat says NMT stopped) and is not missed; a killed one is, within
    the consumer time, in lockstep too (no SYNC comes, so no watchdog would ever trip): every
    drive faults with EMCY 0x8130 and the emulator says so."""
    with DaemonPair(tmp_path) as pair:
        pair.host.wait_ready()
        assert pair.restart_controller() == 0
        pair.host.wait_ready()
        stopped_at = time.monotonic()
        pair.controller.kill()
        pair.controller.wait()
        wait_for_line(tmp_path / "emulator.log", "no heartbeat from the NMT master (CTRL_Heartbeat)", 60.0, pair.emulator)
        noticed_after_s = time.monotonic() - stopped_at
        pair.controller = None  # killed: nothing to stop
    report = read_json(tmp_path / "emulator.json")
    assert report["nmt"]["master_heartbeat_losses"] == 1  # the SIGTERM'd controller was not missed
    assert set(report["drive_states"].values()) == {"FAULT"}
    assert noticed_after_s >= 2.0  # the consumer time, not less
