"""Fault injection (emulator/faults.py): each fault of the catalogue, scheduled by rig time, and
the reaction the README's table promises, in lockstep against the real ControlLoop (the harness
of tests/test_control_loop.py: an EmulatorService thread and the controller on a virtual bus).

The step scenario runs 0.3 s; a fault acts from 0.1 s on. Times in the traces are the closed
loop's: its row i is the answer to SYNC i + 6 (connect and enable before it), rig time
(i + 6) periods. A cycle whose answer is lost waits out the lockstep feedback timeout, so the
tests that lose frames shorten it.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from canwire.config import ConfigError
from controller.loop import Outcome
from emulator.faults import babble_frame, load_faults
from test_control_loop import (  # noqa: F401  (fixtures)
    SYNCS_BEFORE_CLOSED_LOOP, _with_timing, controller_config, emulator_config, law_template, make_rig, role_to_drive,
)

PERIOD = 0.001
START_S = 0.1


def _faults(tmp_path: Path, emulator_config, body: str, seed: int = 7):
    path = tmp_path / "faults.toml"
    path.write_text(f"seed = {seed}\n{body}")
    return load_faults(path, emulator_config)


def load_faults_from(tmp_path: Path, emulator_config):
    return load_faults(tmp_path / "faults.toml", emulator_config)


def _run(make_rig, tmp_path, emulator_config, body: str, controller_config=None):
    rig = make_rig(faults=_faults(tmp_path, emulator_config, body),
                   **({} if controller_config is None else {"controller_config": controller_config}))
    run = rig.run()
    rig.stop_emulator()
    trace = {kind: {k: np.array(v) for k, v in getattr(run.trace, kind).items()} for kind in ("measured", "true")}
    rig_t = np.array(run.trace.t) + (SYNCS_BEFORE_CLOSED_LOOP + 1) * PERIOD  # the fault's clock
    return run, trace, rig_t, rig.service.report()["faults"], rig


def test_a_sensor_bias_moves_the_plant_by_it_under_closed_loop(make_rig, tmp_path, emulator_config) -> None:
    """The loop follows the biased reading: at rest the true x sits the bias away (the controller
    cannot tell; the truth frames show it)."""
    run, trace, t, faults, rig = _run(make_rig, tmp_path, emulator_config,
                                      '[[fault]]\nkind = "sensor_bias"\ntarget = "x_sensor"\nat_s = 0.1\nvalue = 2e-6\n')
    assert run.outcome is Outcome.COMPLETED
    offset = trace["measured"]["x_m"] - trace["true"]["x_m"]
    assert np.all(np.abs(offset[t < START_S]) < 1e-9)  # the sensor's 1 nm counts
    assert np.all(np.abs(offset[t >= START_S + PERIOD] - 2e-6) < 1e-9)
    assert faults[0]["hits"] == rig.service.sync_count - 99  # a sample at each SYNC from the 100th (0.1 s) on


@pytest.mark.parametrize("kind, extra", [("sensor_stuck", ""), ("lost_counts", "counts = 500\n")])
def test_a_stuck_sensor_holds_and_lost_counts_offset_for_good(make_rig, tmp_path, emulator_config, kind, extra) -> None:
    run, trace, t, _, _ = _run(make_rig, tmp_path, emulator_config,
                               f'[[fault]]\nkind = "{kind}"\ntarget = "x_sensor"\nat_s = 0.1\n{extra}')
    assert run.outcome is Outcome.COMPLETED
    after = t >= START_S + PERIOD
    measured, true = trace["measured"]["x_m"][after], trace["true"]["x_m"][after]
    if kind == "sensor_stuck":
        assert np.all(measured == measured[0]) and np.ptp(true) > 1e-6  # the stage moves on unseen
    else:
        assert np.all(np.abs(measured - true - 500e-9) < 1e-9)


def test_sensor_noise_has_its_deviation_and_repeats_with_its_seed(make_rig, tmp_path, emulator_config) -> None:
    body = '[[fault]]\nkind = "sensor_noise"\ntarget = "theta_sensor"\nat_s = 0.1\nstd = 2e-7\n'
    first = _run(make_rig, tmp_path, emulator_config, body)
    second = _run(make_rig, tmp_path, emulator_config, body)
    for (run, trace, t, _, _) in (first, second):
        assert run.outcome is Outcome.COMPLETED
    noise = (first[1]["measured"]["theta_y"] - first[1]["true"]["theta_y"])[first[2] >= START_S + PERIOD]
    assert 0.8 * 2e-7 < np.std(noise) < 1.2 * 2e-7  # 199 samples, quantised to 10 nrad
    assert np.array_equal(first[1]["measured"]["theta_y"], second[1]["measured"]["theta_y"])  # lockstep: repeatable


def test_dropped_frames_are_skipped_counters_and_incomplete_cycles(make_rig, tmp_path, emulator_config,
                                                                   controller_config) -> None:
    run, _trace, _t, faults, rig = _run(make_rig, tmp_path, emulator_config,
                                        '[[fault]]\nkind = "drop"\ntarget = "XSENS_Position"\nat_s = 0.1\n'
                                        'duration_s = 0.1\nfraction = 0.3\n',
                                        _with_timing(controller_config, lockstep_feedback_timeout_s=0.2))
    dropped = faults[0]["hits"]
    skipped = rig.controller_bus.codec.stats.errors["skipped_counter"]
    assert run.outcome is Outcome.COMPLETED and 15 <= dropped <= 45
    # A lost reading is a cycle without it; the next reading's counter has skipped (a run of
    # losses, one skip), and E2E rejects that frame too: its cycle goes without as well.
    assert 0 < skipped <= dropped
    assert run.timing.incomplete_feedback == dropped + skipped


def test_corrupted_frames_are_caught_by_the_crc_one_each(make_rig, tmp_path, emulator_config, controller_config) -> None:
    run, _trace, _t, faults, rig = _run(make_rig, tmp_path, emulator_config,
                                        '[[fault]]\nkind = "corrupt"\ntarget = "THSENS_Angle"\nat_s = 0.1\n'
                                        'duration_s = 0.1\nfraction = 0.2\n',
                                        _with_timing(controller_config, lockstep_feedback_timeout_s=0.2))
    assert run.outcome is Outcome.COMPLETED and faults[0]["hits"] > 5
    assert rig.controller_bus.codec.stats.errors["bad_crc"] == faults[0]["hits"]


def test_an_injected_drive_fault_stops_the_run_with_its_emcy(make_rig, tmp_path, emulator_config, role_to_drive) -> None:
    run, _trace, _t, faults, _ = _run(make_rig, tmp_path, emulator_config,
                                      '[[fault]]\nkind = "drive_fault"\ntarget = "vcm_x2"\nat_s = 0.1\nerror_code = 0x4210\n')
    role = next(r for r, d in role_to_drive.items() if d == "vcm_x2")
    assert run.outcome is Outcome.DRIVE_FAULT and role in run.reason
    assert (role, 0x4210, 0x03) in run.emergencies  # CiA 301: over-temperature
    assert faults[0]["hits"] == 1


def test_a_silent_node_is_lost_feedback(make_rig, tmp_path, emulator_config) -> None:
    run, trace, t, _, _ = _run(make_rig, tmp_path, emulator_config,
                               '[[fault]]\nkind = "node_silent"\ntarget = "theta_sensor"\nat_s = 0.1\n')
    assert run.outcome is Outcome.FEEDBACK_LOST and "theta_y" in run.reason  # the controller's role of that sensor
    assert np.all(np.isnan(trace["measured"]["theta_y"][t >= START_S + PERIOD]))


def test_a_load_disturbance_pushes_the_stage_and_the_loop_takes_it_back(make_rig, tmp_path, emulator_config) -> None:
    run, trace, t, _, _ = _run(make_rig, tmp_path, emulator_config,
                               '[[fault]]\nkind = "load_disturbance"\ntarget = "f_x1"\nat_s = 0.1\n'
                               'duration_s = 0.05\nvalue = 2.0\n')
    assert run.outcome is Outcome.COMPLETED
    without = _run(make_rig, tmp_path, emulator_config, "")[1]
    push = trace["true"]["x_m"] - without["true"]["x_m"]
    assert np.all(push[t <= START_S] == 0.0)  # bit for bit the undisturbed run until it starts
    assert np.max(np.abs(push[(t > START_S) & (t < START_S + 0.05)])) > 1e-7  # 2 N on a 2e4 N/m flexure
    assert abs(push[-1]) < 0.2 * np.max(np.abs(push))  # the PID's integral takes the stage back


def test_a_delayed_message_reaches_the_loop_periods_late(make_rig, tmp_path, emulator_config, controller_config) -> None:
    """1.5 ms on x's frames: in lockstep each goes out at the first SYNC at or after its time,
    two periods on. The first two cycles of the fault go without x; then each cycle's reading
    is two periods old (its counter in sequence: nothing on the bus tells). At the end the
    first fresh frame overtakes the last held one: E2E sees a skip (the fresh one, rejected)
    and then a stale counter (the held one, rejected), and the loop is current again."""
    run, trace, t, faults, rig = _run(make_rig, tmp_path, emulator_config,
                                      '[[fault]]\nkind = "delay"\ntarget = "XSENS_Position"\nat_s = 0.1\n'
                                      'duration_s = 0.05\ndelay_s = 0.0015\n',
                                      _with_timing(controller_config, lockstep_feedback_timeout_s=0.2))
    assert run.outcome is Outcome.COMPLETED and faults[0]["hits"] == 50
    assert run.timing.incomplete_feedback == 2
    assert rig.controller_bus.codec.stats.errors == {"skipped_counter": 1, "stale_counter": 1}
    measured, true = trace["measured"]["x_m"], trace["true"]["x_m"]
    late = np.flatnonzero((t >= START_S + 2 * PERIOD - 1e-9) & (t < START_S + 0.05 - 1e-9))
    assert len(late) == 48 and np.all(np.abs(measured[late] - true[late - 2]) < 1e-9)
    current = np.flatnonzero(t >= START_S + 0.05 + PERIOD - 1e-9)
    assert np.all(np.abs(measured[current] - true[current]) < 1e-9)


def test_a_drive_off_the_bus_neither_answers_nor_takes_commands(make_rig, tmp_path, emulator_config,
                                                              controller_config) -> None:
    """Bus-off for 10 ms: the drive's answers are lost (10 cycles without them, then one
    more: its next counter has skipped), so are the commands sent to it meanwhile; it comes
    back on its own and the run completes. (Its heartbeats are lost too, while those cycles wait
    on the wall clock: the consumer time is longer here.)"""
    run, _trace, _t, faults, rig = _run(make_rig, tmp_path, emulator_config,
                                        '[[fault]]\nkind = "bus_off"\ntarget = "vcm_x1"\nat_s = 0.1\nduration_s = 0.01\n',
                                        _with_timing(controller_config, lockstep_feedback_timeout_s=0.2,
                                                     heartbeat_consumer_s=10.0))
    assert run.outcome is Outcome.COMPLETED
    # One skip on its answers; one on its heartbeats if one fell due while it was off (they go
    # by the wall clock, and how long those cycles take on it varies).
    stats = rig.controller_bus.codec.stats
    assert run.timing.incomplete_feedback == 11 and set(stats.errors) == {"skipped_counter"}
    assert stats.errors_by_id["0x181"] == 1 and stats.errors_by_id["0x701"] <= 1
    assert faults[0]["hits"] >= 10 + 10  # 10 answers lost and 10 commands not taken, and heartbeats


def test_error_frames_are_counted_and_are_no_bus_fault(make_rig, tmp_path, emulator_config) -> None:
    run, _trace, _t, faults, rig = _run(make_rig, tmp_path, emulator_config,
                                        '[[fault]]\nkind = "error_frames"\ntarget = "bus"\nat_s = 0.1\n'
                                        'duration_s = 0.05\nevery_n_syncs = 5\n')
    assert run.outcome is Outcome.COMPLETED and faults[0]["hits"] == 10
    assert rig.controller_bus.codec.stats.errors == {"wrong_frame_type": 10}
    assert rig.controller_bus.codec.bus_fault is None


def test_a_plant_parameter_change_mid_run_changes_the_motion_from_its_tick(make_rig, tmp_path, emulator_config) -> None:
    """The fine stage's x spring K_x1 ten times softer from 0.1 s to 0.2 s: the run is the
    undisturbed one, bit for bit, until then, and another one after (the loop holds x, the
    softer spring changes what its forces do); Table 1 comes back at 0.2 s."""
    body = '[[fault]]\nkind = "parameter_change"\ntarget = "K_x1"\nat_s = 0.1\nduration_s = 0.1\nvalue = 1100.0\n'
    run, trace, t, faults, rig = _run(make_rig, tmp_path, emulator_config, body)
    assert run.outcome is Outcome.COMPLETED
    without = _run(make_rig, tmp_path, emulator_config, "")[1]
    change = trace["true"]["x_m"] - without["true"]["x_m"]
    assert np.all(change[t <= START_S] == 0.0) and np.max(np.abs(change[t > START_S])) > 1e-9
    assert rig.service.rig.parameter("K_x1") == emulator_config.plant.params.K_x1  # back after the window


def _babbler(identifier: int, at_s: float, duration_s: float) -> str:
    return f'[[fault]]\nkind = "babbling"\ntarget = "bus"\nat_s = {at_s}\nduration_s = {duration_s}\nid = {identifier}\n'


def test_a_babbler_above_sync_keeps_every_sync_off_the_wire_and_the_loop_loses_its_feedback(
        make_rig, tmp_path, emulator_config, controller_config) -> None:
    """A babbling node on identifier 0x001 for 50 ms: it wins every arbitration, so no SYNC of
    those 50 periods reaches the nodes (lost on the modelled wire), none is answered, and the
    controller stops after its stale hold (20 cycles) with feedback_lost. Its frames are on the
    transport too, at the wire rate (one per frame time, as the model carried them)."""
    fast = _with_timing(controller_config, lockstep_feedback_timeout_s=0.05)
    run, _trace, _t, faults, rig = _run(make_rig, tmp_path, emulator_config, _babbler(0x001, 0.1, 0.05), fast)
    assert run.outcome is Outcome.FEEDBACK_LOST and "for 20 cycles" in run.reason
    model = rig.service.report()["bus_model"]
    lost_syncs = model["frames_lost"]["SYNC"]
    assert lost_syncs == rig.service.sync_count - 99  # every SYNC from the 100th (0.1 s) on: the run ended inside the window
    frame_s = emulator_config.bus.wire_s(babble_frame(load_faults_from(tmp_path, emulator_config)[0], True))
    babbled = sum(1 for f in rig.frames() if f.arbitration_id == 0x001)
    assert babbled == faults[0]["hits"] > 0
    assert abs(babbled * frame_s - lost_syncs * PERIOD) <= 2 * PERIOD  # back to back on the wire


def test_a_babbler_below_sync_starves_the_answers_and_commands_and_the_loop_loses_its_feedback(
        make_rig, tmp_path, emulator_config, controller_config) -> None:
    """On 0x100, below SYNC (0x080) and the EMCYs (0x081-) but above the answers and commands:
    SYNC still goes, but no answer gets the wire before the next SYNC, so none reaches the
    controller (each waits on the wire, replaced by its node's next: lost), and no command
    either: the loop holds, and stops after its stale hold with feedback_lost, before the
    drives' 50-period watchdogs run out."""
    fast = _with_timing(controller_config, lockstep_feedback_timeout_s=0.05)
    run, _trace, _t, _faults, rig = _run(make_rig, tmp_path, emulator_config, _babbler(0x100, 0.1, 0.2), fast)
    assert run.outcome is Outcome.FEEDBACK_LOST and "for 20 cycles" in run.reason and run.emergencies == []
    model = rig.service.report()["bus_model"]
    assert "SYNC" not in model["frames_lost"]
    lost = model["frames_lost"]
    assert all(lost.get(m, 0) >= 19 for m in ("VCM1_Feedback", "XSENS_Position", "VCM1_Command", "THY_Command")), lost


def test_a_babbler_of_the_lowest_priority_takes_the_idle_wire_and_costs_each_frame_one_frame_time(
        make_rig, tmp_path, emulator_config) -> None:
    """On 0x7ff it only fills the idle time (the wire 100 % busy), and a frame waits at most for
    the babbler's frame on the wire when it comes: the loop runs on, every command in time."""
    run, trace, _t, faults, rig = _run(make_rig, tmp_path, emulator_config, _babbler(0x7FF, 0.0, 1.0))
    assert run.outcome is Outcome.COMPLETED
    model = rig.service.report()["bus_model"]
    frame_s = emulator_config.bus.wire_s(babble_frame(load_faults_from(tmp_path, emulator_config)[0], True))
    assert model["load_percent_per_cycle"]["p50"] >= 99.0
    assert 0 < model["sync_start_after_nominal_us"]["max"] <= frame_s * 1e6 + 1
    assert model["commands_late"] == 0 and model["frames_lost"] == {}
    without = _run(make_rig, tmp_path, emulator_config, "")[1]
    assert np.allclose(trace["true"]["x_m"], without["true"]["x_m"], rtol=0, atol=1e-12)  # the same motion


@pytest.mark.parametrize("body, complaint", [
    ('[[fault]]\nkind = "sensor_bais"\ntarget = "x_sensor"\nat_s = 0\n', r"fault\[0\]\.kind: must be one of"),
    ('[[fault]]\nkind = "sensor_bias"\ntarget = "x_sensor"\nat_s = 0\nvalue = 1e-6\nvalu = 2\n', r"fault\[0\]\.valu: unknown key"),
    ('[[fault]]\nkind = "drop"\ntarget = "SYNC"\nat_s = 0\n', r"fault\[0\]\.target: must be one of"),
    ('[[fault]]\nkind = "drive_fault"\ntarget = "vcm_x1"\nat_s = 0\nduration_s = 1\n', r"fault\[0\]\.duration_s: a drive_fault lasts"),
    ('[[fault]]\nkind = "drop"\ntarget = "XSENS_Position"\nat_s = -1\n', r"fault\[0\]\.at_s: must be a finite number >= 0"),
    ('[[fault]]\nkind = "drop"\ntarget = "XSENS_Position"\nat_s = 0\nfraction = 1.5\n', r"fault\[0\]\.fraction: must be in"),
    ('[[fault]]\nkind = "bus_off"\ntarget = "vcm_x1"\nat_s = 0\n', r"fault\[0\]\.duration_s: a bus_off needs one"),
    ('[[fault]]\nkind = "parameter_change"\ntarget = "M_x2"\nat_s = 0\nvalue = -1.0\n', r"fault\[0\]\.value: M_x2 must be positive"),
    ('[[fault]]\nkind = "parameter_change"\ntarget = "mass"\nat_s = 0\nvalue = 1.0\n', r"fault\[0\]\.target: must be one of M_x1"),
    ('[[fault]]\nkind = "delay"\ntarget = "XSENS_Position"\nat_s = 0\ndelay_s = 0.0\n', r"fault\[0\]\.delay_s: a delay needs"),
    ('[[fault]]\nkind = "babbling"\ntarget = "bus"\nat_s = 0\nduration_s = 1\nid = 0x800\n', r"fault\[0\]\.id: must be an 11-bit"),
    ('[[fault]]\nkind = "babbling"\ntarget = "bus"\nat_s = 0\nduration_s = 1\nid = 1\nlength = 13\n',
     r"fault\[0\]\.length: a CAN FD 1 Mbit/s / 5 Mbit/s frame has 0, 1, .* 64 bytes, got 13"),
    ('[[fault]]\nkind = "babbling"\ntarget = "bus"\nat_s = 0\nid = 1\n', r"fault\[0\]\.duration_s: a babbling needs one"),
])
def test_a_bad_schedule_is_one_line_naming_the_fault_and_key(tmp_path, emulator_config, body, complaint) -> None:
    with pytest.raises(ConfigError, match=complaint) as error:
        _faults(tmp_path, emulator_config, body)
    assert str(tmp_path / "faults.toml") in str(error.value) and "\n" not in str(error.value)


# ---- from pytest: the canrig_rig fixture (launcher/pytest_plugin.py, loaded by its entry point) ----


def test_the_pytest_plugin_runs_a_job_against_a_faulted_rig(canrig_rig) -> None:
    """What a user's own suite does: the daemons with a fault schedule, a job, the reactions."""
    rig = canrig_rig("fine_stage", faults=[
        {"kind": "sensor_bias", "target": "x_sensor", "at_s": 0.0, "value": 3e-6},
        {"kind": "drive_fault", "target": "vcm_x1", "at_s": 0.6, "error_code": 0x2310}])
    status, results = rig.job("move", target=10e-6, duration=0.4)
    assert status.state == "done" and status.error == "none"
    # The loop holds the biased reading at the target; the stage itself sits the bias short of it.
    offset = results["initial_state"]["measured"]["x_m"] - results["initial_state"]["true"]["x_m"]
    assert offset == pytest.approx(3e-6, abs=1e-9)
    status, results = rig.job("move", target=0.0, duration=0.4)  # the drive fault comes at 0.6 s of rig time
    assert status.error == "drive_fault"
    assert {"drive": "f_x1", "error_code": "0x2310", "error_register": "0x03"} in results["emergencies"]
    # The daemon's drive-fault path: in fault until a reset request, which clears it; then jobs again.
    status, _ = rig.job("reset")
    assert status.state == "done" and status.error == "none"
    status, results = rig.job("move", target=5e-6, duration=0.3)
    assert status.state == "done" and results["outcome"] == "completed"
    report = rig.stop()
    assert [(f["kind"], f["hits"] > 0) for f in report["faults"]] == [("sensor_bias", True), ("drive_fault", True)]


def test_the_plugin_writes_the_schedule_the_emulator_reads(tmp_path, emulator_config) -> None:
    from launcher.pytest_plugin import schedule_toml

    faults = [{"kind": "corrupt", "target": "THSENS_Angle", "at_s": 0.25, "duration_s": 0.5, "fraction": 0.5}]
    (tmp_path / "faults.toml").write_text(schedule_toml(faults, seed=3))
    (fault,) = load_faults(tmp_path / "faults.toml", emulator_config)
    assert (fault.kind, fault.target, fault.at_s, fault.end_s, fault.parameters) == ("corrupt", "THSENS_Angle", 0.25, 0.75,
                                                                                     {"fraction": 0.5})


@pytest.mark.processes
def test_a_realtime_babbler_floods_the_transport_at_the_wire_rate_and_fills_the_realtime_model(tmp_path, emulator_config) -> None:
    """Realtime (250 Hz, both daemons as processes): a babbler on 0x7ff for 0.3 s of each life of
    the machine sends one frame per frame time of the rig's CAN FD bus, by the wall clock; the realtime model places it
    beside the loop's frames (the wire full in its cycles); the controller counts its frames as
    an identifier outside its map, and never as a second producer of its own frames."""
    import json
    import subprocess
    import sys

    from emulator.faults import babble_frame
    from test_control_loop import ROOT

    faults = tmp_path / "faults.toml"
    faults.write_text("seed = 1\n" + _babbler(0x7FF, 0.2, 0.3))
    out = tmp_path / "out"
    done = subprocess.run([sys.executable, "-m", "launcher.cli", "run", "step", "--pacing", "realtime", "--period", "0.004",
                           "--L-fx", "0", "--duration", "1.0", "--faults", str(faults), "--out", str(out)],
                          capture_output=True, text=True, timeout=300, cwd=ROOT)
    emulator = json.loads((out / "emulator_L_fx_0.000.json").read_text())
    step = json.loads((out / "step_L_fx_0.000.json").read_text())
    if step["outcome"] == "feedback_lost":
        pytest.skip(f"the machine did not hold 250 Hz realtime through the step: {step['reason']}")
    assert done.returncode == 0 and step["outcome"] == "completed", done.stderr[-2000:]
    frame_s = emulator_config.bus.wire_s(babble_frame(load_faults_from(tmp_path, emulator_config)[0], True))
    # Each life of the machine (its start, the controller's NMT reset) plays the schedule from
    # rig time 0: the babbler's window in every life that lasted into it (the last one outlives it).
    starts = [p["at_s"] for p in emulator["power_ups"]]
    lives = [b - a for a, b in zip(starts, starts[1:])] + [float("inf")]
    expected = sum(max(0.0, min(0.5, life) - 0.2) / frame_s for life in lives)  # about 40 000 frames a second
    assert abs(emulator["faults"][0]["hits"] - expected) <= len(lives)
    assert emulator["bus_model"]["load_percent_per_cycle"]["max"] >= 99.0
    assert 0 < step["frames"]["errors_by_id"]["0x7ff"] <= emulator["faults"][0]["hits"]
    assert set(step["frames"]["errors"]) == {"unknown_id"}


# ---- a plant parameter change on the other rigs (driven frame by frame, emulator alone) ---------

RIGS_DIR = Path(__file__).resolve().parent.parent / "rigs"
ENABLE_SYNCS = 30
# rig -> (its drives' setpoints during the run, the parameter, its value in the fault)
OTHER_RIGS = {
    "xy_table": ({"x_drive": 40.0, "y_drive": 40.0}, "x.coulomb_positive", 26.0),  # friction up 30 %
    "backlash_pair": ({"master": 0.02, "slave_1": 0.05, "slave_2": 0.05}, "output.inertia", None),  # doubled
    "dual_stage": ({"piezo_1": 20.0, "piezo_2": -10.0, "piezo_3": 5.0}, "piezo.stiffness", None),  # halved
}


def _frames_of(config, body: str | None, tmp_path: Path, setpoints: dict[str, float], cycles: int) -> list[dict]:
    from test_emulator_service import Node

    node = Node(config, faults=None if body is None else _faults(tmp_path, config, body))
    try:
        for controlword in (0x06, 0x07, 0x0F):  # ENABLE_SYNCS: ten each (the dual stage's drives take every 8th)
            for _ in range(ENABLE_SYNCS // 3):
                node.command_all(controlword)
                node.sync()
        answers = []
        for _ in range(cycles):
            node.command_all(0x0F, setpoints)
            answers.append(node.sync().signals)
        return answers
    finally:
        node.close()


@pytest.mark.parametrize("rig", OTHER_RIGS)
def test_a_plant_parameter_change_on_every_other_rig_changes_the_motion_from_its_tick(tmp_path, rig) -> None:
    """The XY table's friction, the backlash pair's output inertia, the dual stage's stack
    stiffness changed at 50 ms: every frame the same as without the fault until then (bit for
    bit), different after; a value no plant has is refused at start naming it."""
    from emulator.config import load_emulator_config
    from emulator.rigs import RIGS

    config = load_emulator_config(RIGS_DIR / rig / "emulator.toml")
    setpoints, name, value = OTHER_RIGS[rig]
    rig_class = RIGS[config.rig].rig_class
    if value is None:
        own = rig_class(config).parameter(name)
        value = own * (2.0 if rig == "backlash_pair" else 0.5)
    body = f'[[fault]]\nkind = "parameter_change"\ntarget = "{name}"\nat_s = 0.05\nvalue = {value!r}\n'
    at_sync = round(0.05 / config.period_s) - ENABLE_SYNCS  # rows before it: SYNCs up to 0.05 s, sampled before the change
    changed = _frames_of(config, body, tmp_path, setpoints, 100)
    unchanged = _frames_of(config, None, tmp_path, setpoints, 100)
    assert changed[:at_sync] == unchanged[:at_sync]
    assert changed[at_sync + 5:] != unchanged[at_sync + 5:]
    with pytest.raises(ConfigError, match=rf"fault\[0\]\.value: {re.escape(name)} must be|fault\[0\]\.value: .*must be"):
        _faults(tmp_path, config, body.replace(f"value = {value!r}", "value = -1.0"))
