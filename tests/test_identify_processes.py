"""Identification through the bus, emulator and controller as OS processes (lockstep, 1 kHz).

The issue's tolerance, asserted as stated: each of g11, g12, g21, g22 identified through the
bus within 1 dB and 5 degrees of eqs (15)-(19) (ZOH, one-period loop delay) at 1, 10 and
100 Hz, for L_fx = 0 and 0.051 m; and the command's own check over all lines in 1-100 Hz.
"""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from daemons import BUSY_POLL_1KHZ, MAX_LATE_COMMAND_FRACTION, ROOT, LeanChannel, env, start_emulator, stop, wait_for_line, EMULATOR_READY

pytestmark = pytest.mark.processes
IDENTIFY_TOML = ROOT / "rigs" / "fine_stage" / "identify.toml"
CHECKED_HZ = (1.0, 10.0, 100.0)
PAIRS = ("x_m/f_x", "x_m/tau_y", "theta_y/f_x", "theta_y/tau_y")


def wrap_deg(angle: np.ndarray) -> np.ndarray:
    return (np.asarray(angle) + 180.0) % 360.0 - 180.0


@pytest.fixture(scope="module")
def identified(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("identify")
    bus = LeanChannel.fresh()
    emulator = start_emulator(bus, tmp)
    try:
        wait_for_line(tmp / "emulator.log", EMULATOR_READY, 120.0, emulator)
        # One settling and two analysed periods: the shortest run that still averages.
        command = [sys.executable, "-m", "controller.identify_cli", "--config", str(IDENTIFY_TOML), *bus.args(),
                   "--L-fx", "0", "0.051", "--settle-periods", "1", "--periods", "2", "--out", str(tmp / "out"),
                   "--check", "--json"]
        done = subprocess.run(command, capture_output=True, text=True, env=env(), cwd=ROOT, timeout=300)
    finally:
        stop(emulator)
    return done, tmp / "out"


def test_identification_runs_and_passes_its_own_check(identified):
    done, out = identified
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout)
    assert report["passed"] and report["pacing"] == "lockstep" and report["incomplete_feedback_cycles"] == 0
    assert report["frames"]["errors_total"] == 0
    for L_fx in ("0", "0.051"):
        assert set(report["fidelity"][L_fx]["pairs"]) == set(PAIRS)
    for name in ("identification.json", "frf_L_fx_0.000.csv", "frf_L_fx_0.051.csv", "bode_L_fx_0.000.png", "fig13_g21.png"):
        assert (out / name).stat().st_size > 1000, name


@pytest.mark.parametrize("L_fx", [0.0, 0.051])
def test_each_pair_within_1_db_and_5_deg_of_the_paper_at_1_10_100_hz(identified, L_fx):
    done, out = identified
    assert done.returncode == 0, done.stderr
    runs = {run["L_fx"]: run for run in json.loads((out / "identification.json").read_text())["runs"]}
    table = runs[L_fx]["frequency_response"]
    at = [table["freqs_hz"].index(f) for f in CHECKED_HZ]
    for pair in PAIRS:
        data = table["pairs"][pair]
        db = np.array(data["mag_db"])[at] - np.array(data["model_mag_db"])[at]
        deg = wrap_deg(np.array(data["phase_deg"])[at] - np.array(data["model_phase_deg"])[at])
        assert np.all(np.abs(db) <= 1.0), (pair, db)
        assert np.all(np.abs(deg) <= 5.0), (pair, deg)
        assert np.all(np.array(data["coherence"])[at] > 0.99), pair


def test_closed_loop_identification_through_the_bus_meets_the_tolerance(tmp_path):
    """Around the step scenario's PIDs the indirect estimate still recovers the plant (L_fx = 0.051)."""
    bus = LeanChannel.fresh()
    emulator = start_emulator(bus, tmp_path)
    try:
        wait_for_line(tmp_path / "emulator.log", EMULATOR_READY, 120.0, emulator)
        command = [sys.executable, "-m", "controller.identify_cli", "--config", str(IDENTIFY_TOML), *bus.args(),
                   "--closed-loop", "--L-fx", "0.051", "--settle-periods", "1", "--periods", "2",
                   "--out", str(tmp_path / "out"), "--no-plots", "--check", "--json"]
        done = subprocess.run(command, capture_output=True, text=True, env=env(), cwd=ROOT, timeout=300)
    finally:
        stop(emulator)
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout)
    assert report["closed_loop"] and report["passed"]
    assert set(report["fidelity"]["0.051"]["pairs"]) == set(PAIRS)


def test_stepped_sine_identification_through_the_bus_meets_the_tolerance(tmp_path):
    """The stepped sine on 1, 10 and 100 Hz (L_fx = 0.051): each pair within 1 dB and 5 deg there."""
    config = tmp_path / "stepped.toml"
    config.write_text(f'extends = "{IDENTIFY_TOML}"\n[identification]\nexcitation = "stepped_sine"\n'
                      "f_min_hz = 1.0\nf_max_hz = 100.0\nlines_per_decade = 1\n")
    out = tmp_path / "out"
    command = [sys.executable, "-m", "launcher.identify", "--config", str(config), "--L-fx", "0.051",
               "--periods", "2", "--out", str(out), "--no-plots", "--check", "--json"]
    done = subprocess.run(command, capture_output=True, text=True, env=env(), cwd=ROOT, timeout=300)
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout)
    assert report["passed"] and report["excitation"] == "stepped_sine"
    assert set(report["fidelity"]["0.051"]["pairs"]) == set(PAIRS)
    table = json.loads((out / "identification.json").read_text())["runs"][0]["frequency_response"]
    assert table["freqs_hz"] == list(CHECKED_HZ)
    for pair in PAIRS:
        assert np.all(np.array(table["pairs"][pair]["coherence"]) > 0.99), pair


# The realtime rates: 250 Hz as the machine's daemons run by default, and the papers' 1 kHz with
# both busy-polling and the drives in cyclic synchronous mode (a setpoint takes effect at the
# next SYNC: the loop delay is the model's one period whatever a command's arrival jitter).
# Checked up to: at 250 Hz, where a +-1 ms jitter of the realtime loop delay costs < 4 deg; at
# 1 kHz, 50 Hz: there the lost answers' interpolated samples (about 1 % of the cycles) and the
# sampling jitter leave the small cross term theta_y/f_x within 0.17 dB / 2.2 deg in six runs
# (README "Identification"); above it they cost up to 2.4 dB / 12 deg at single lines.
REALTIME_RATES = {
    "250Hz": {"period_s": 0.004, "config": "identify_250hz.toml", "emulator": "emulator.toml", "flags": (),
              "checked_max_hz": 10.0},
    "1kHz": {"period_s": 0.001, "config": "identify_1khz.toml", "emulator": "emulator_synchronous.toml",
             "flags": BUSY_POLL_1KHZ, "checked_max_hz": 50.0},
}
REALTIME_ATTEMPTS = 2
REALTIME_PERIODS = 6  # analysed: the configs' (see identify_250hz.toml), named here for the cycle count
REALTIME_MAX_INCOMPLETE = 0.02  # more than this and the machine did not hold the rate: skip, saying so


@pytest.mark.parametrize("rate", REALTIME_RATES)
def test_realtime_identification_agrees_with_the_model_at_low_frequency(tmp_path, rate):
    """The whole command (canrig run identify) in realtime: the delay is then the machine's, not
    one period, so only the lines up to the rate's checked_max_hz are held to the issue's 1 dB /
    5 deg.

    The precondition on the machine (retried once, then a skip that says what it measured): few
    incomplete cycles, and 99 % of the cycles with their commands out before the next SYNC (a
    command in the next period is a delay the model's does not stand for)."""
    setup = REALTIME_RATES[rate]
    for attempt in range(REALTIME_ATTEMPTS):
        out = tmp_path / f"attempt{attempt}"
        held, how = _realtime_identification(out, setup)
        if held:
            break
    else:
        pytest.skip(f"{1 / setup['period_s']:.0f} Hz realtime not held here in {REALTIME_ATTEMPTS} attempts; last: {how}")
    table = json.loads((out / "identification.json").read_text())["runs"][0]["frequency_response"]
    low = np.array(table["freqs_hz"]) <= setup["checked_max_hz"]
    for pair in PAIRS:
        data = table["pairs"][pair]
        db = (np.array(data["mag_db"]) - np.array(data["model_mag_db"]))[low]
        deg = wrap_deg(np.array(data["phase_deg"]) - np.array(data["model_phase_deg"]))[low]
        assert np.all(np.abs(db) <= 1.0), (pair, db, how)
        assert np.all(np.abs(deg) <= 5.0), (pair, deg, how)


def _realtime_identification(out, setup: dict) -> tuple[bool, str]:
    """One realtime identification run: did the machine hold it, and what it measured."""
    period = setup["period_s"]
    command = [sys.executable, "-m", "launcher.identify", "--config", str(ROOT / "rigs" / "fine_stage" / setup["config"]),
               "--emulator-config", str(ROOT / "rigs" / "fine_stage" / setup["emulator"]), "--period", str(period),
               "--pacing", "realtime", *setup["flags"], "--out", str(out), "--settle-periods", "1",
               "--periods", str(REALTIME_PERIODS), "--no-plots", "--json"]
    done = subprocess.run(command, capture_output=True, text=True, env=env(), cwd=ROOT, timeout=300)
    assert done.returncode in (0, 1), done.stderr  # 1: the 1-100 Hz check failed, which realtime may
    if done.returncode == 1 and "feedback_lost" in done.stderr:  # a loaded machine dropped the loop
        return False, done.stderr.strip().splitlines()[-1]
    report = json.loads(done.stdout)
    assert report["pacing"] == "realtime" and report["period_s"] == period
    cycles = 2 * (1 + REALTIME_PERIODS) * round(1.0 / period)  # two experiments, 1 s multisine periods
    incomplete, late = report["incomplete_feedback_cycles"] / cycles, report["deadline_misses"] / cycles
    held = incomplete <= REALTIME_MAX_INCOMPLETE and late <= MAX_LATE_COMMAND_FRACTION
    return held, f"{incomplete:.1%} of cycles without complete feedback, {late:.1%} with their commands after the next SYNC"
