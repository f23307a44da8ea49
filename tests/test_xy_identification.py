"""Identification of the XY table's axes (issue 4's second fidelity case, paper 003).

In process: the increment estimate on a simulated sliding axis recovers the sampled
K/(s(tau s + 1)) where estimating on the positions does not; the check fails a wrong model;
bad configs fail at start. As processes: the whole canrig-identify against the XY emulator in
lockstep, each axis within 1 dB and 5 degrees of the model at 1, 5 and 20 Hz.
"""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from canwire.config import ConfigError
from controller import identify_cli
from controller.analysis.margins import discretize_with_delay
from controller.rigs.xy_table.config import load_xy_controller_config
from controller.identification.sliding import excite_name, experiment_from_trace, positions_from_increments
from controller.rigs.xy_table.identification import load_axis_identification_config, sliding_experiment
from controller.fidelity import compare, fidelity_case
from controller.rigs.xy_table.fidelity import axis_state_space, INPUTS, OUTPUTS
from controller.identification.estimate import FrequencyResponse, estimate_frequency_response
from controller.loop import Trace
from daemons import ROOT, env

IDENTIFY_TOML = ROOT / "rigs" / "xy_table" / "identify.toml"
CHECKED_HZ = (1.0, 5.0, 20.0)
ENCODER_COUNT_M = 1e-6


@pytest.fixture(scope="module")
def xy_config():
    return load_xy_controller_config(IDENTIFY_TOML)


@pytest.fixture(scope="module")
def ident(xy_config):
    return load_axis_identification_config(IDENTIFY_TOML, xy_config)


def simulated_trace(xy_config, ident, excited_drive: str, count_m: float | None) -> Trace:
    """The loop's trace of one experiment on the sampled model (ZOH, one-period delay), with the
    Coulomb level as a constant force (the axis slides one way), positions in counts of count_m."""
    period = xy_config.timing.period_s
    multisine = ident.excitation(excited_drive)
    trace = Trace()
    states = {drive: np.zeros(2) for drive in INPUTS}
    sent = {drive: [0.0] for drive in INPUTS}  # what each drive was told, oldest first
    n = round(ident.experiment_s / period)
    for k in range(n):
        t = k * period
        refs = {excite_name(drive): (multisine(t) if drive == excited_drive else 0.0) for drive in INPUTS}
        measured = {position: states[drive][0] if count_m is None else round(states[drive][0] / count_m) * count_m
                    for position, drive in zip(OUTPUTS, INPUTS)}
        commands = {drive: (round(ident.bias[drive] + refs[excite_name(drive)]) if drive == excited_drive else 0.0)
                    for drive in INPUTS}
        trace.append(t, refs, measured, {}, commands, True)
        for (axis, model), drive in zip(xy_config.axes.items(), INPUTS):
            sent[drive].append(commands[drive])
            if drive != excited_drive:
                continue  # held at zero: stuck
            A, B, _ = axis_state_space(model.gain, model.time_constant_s)
            Ad, B_late, _, _ = discretize_with_delay(A, B, period, period)
            force = sent[drive][-2] - model.friction.coulomb_positive  # one period late
            # Zero command: at rest (the first period only; the bias keeps it above the stiction after).
            states[drive] = Ad @ states[drive] + B_late[:, 0] * (force if sent[drive][-2] else 0.0)
    return trace


@pytest.mark.parametrize(("count_m", "max_db", "max_deg"), [(None, 1e-6, 1e-4), (ENCODER_COUNT_M, 0.1, 1.5)])
def test_increments_recover_the_sliding_axis_where_positions_do_not(xy_config, ident, count_m, max_db, max_deg):
    """Exact on exact positions. With the encoder's 1 um counts the sampled count sequence adds
    a deterministic error (0.05 dB / 1.1 deg at 18 Hz on x, the same as through the bus)."""
    period = xy_config.timing.period_s
    segment = round(ident.multisine_period_s / period)
    traces = {drive: simulated_trace(xy_config, ident, drive, count_m) for drive in INPUTS}
    ((freqs, window),) = ident.windows(period)
    experiments = [experiment_from_trace(traces[drive], sliding_experiment(xy_config, ident), drive, window)[0] for drive in INPUTS]
    increments = estimate_frequency_response(experiments, freqs, period, segment)
    report = compare(positions_from_increments(increments, period), fidelity_case("xy_table", xy_config, 0.0))
    for pair in report["pairs"].values():
        assert pair["max_abs_db"] < max_db and pair["max_abs_deg"] < max_deg, report

    # The same samples taken as positions: the ramp leaks into every line.
    on_positions = [replace(x, outputs={p: np.asarray(traces[x.excited].measured[p])[window] for p in OUTPUTS})
                    for x in experiments]
    naive = compare(estimate_frequency_response(on_positions, ident.freqs_hz, period, segment),
                    fidelity_case("xy_table", xy_config, 0.0))
    assert all(pair["max_abs_db"] > 3.0 for pair in naive["pairs"].values()), naive


def test_the_check_fails_a_wrong_time_constant_or_a_missing_delay(xy_config):
    freqs = np.array([1.0, 5.0, 10.0, 20.0])
    case = fidelity_case("xy_table", xy_config, 0.0)
    assert set(case.outputs) == set(OUTPUTS) and len(case.checked_pairs()) == 2
    def response_of(config) -> FrequencyResponse:
        G = fidelity_case("xy_table", config, 0.0).response(freqs)
        return FrequencyResponse(freqs, case.inputs, case.outputs, G, np.ones(G.shape))

    assert compare(response_of(xy_config), case)["passed"]
    slower = {axis: replace(model, time_constant_s=1.2 * model.time_constant_s) for axis, model in xy_config.axes.items()}
    assert not compare(response_of(replace(xy_config, axes=slower)), case)["passed"]
    no_delay = replace(xy_config, timing=replace(xy_config.timing, analysis_loop_delay_s=0.0))
    report = compare(response_of(no_delay), case)
    assert not report["passed"]  # one period at 20 Hz is 7.2 degrees
    assert all(6.5 < pair["max_abs_deg"] < 8.0 for pair in report["pairs"].values()), report


def test_the_rig_config_reads_and_keeps_the_axes_sliding(xy_config, ident):
    period = xy_config.timing.period_s
    assert ident.fidelity == "xy_table" and ident.freqs_hz[0] == 1.0 and ident.freqs_hz[-1] == 20.0
    for axis, drive in zip(xy_config.axes, INPUTS):
        peak = ident.excitation(drive).peak(period)
        assert ident.bias[drive] - peak > xy_config.axes[axis].friction.stiction_positive
        assert ident.bias[drive] + peak <= xy_config.command_limit
    assert all(0.01 < metres < 0.1 for metres in ident.travel_m(xy_config).values())


def write_config(tmp_path: Path, body: str) -> Path:
    path = tmp_path / "identify.toml"
    path.write_text(f'extends = "{IDENTIFY_TOML}"\n{body}')
    return path


@pytest.mark.parametrize(
    ("body", "message"),
    [
        ("[identification.bias]\nu_x = 45.0\n", "identification.bias.u_x: 45 minus the excitation's peak"),
        ("[identification.bias]\nu_y = 240.0\n", "identification.bias.u_y: 240 plus the excitation's peak"),
        ("[identification.amplitude]\nu_y = 0.0\n", "identification.amplitude.u_y: must be positive"),
        ("[identification]\nperiods = 1\n", "identification.periods: must be at least 2"),
        ('[identification]\nexcitation = "stepped_sine"\n', "identification.max_travel_m: axis x would slide 571 mm"),
    ],
)
def test_bad_config_fails_with_one_line_naming_the_key(tmp_path, body, message):
    path = write_config(tmp_path, body)
    with pytest.raises(ConfigError) as err:
        load_axis_identification_config(path, load_xy_controller_config(path))
    assert message in str(err.value) and "\n" not in str(err.value)


@pytest.mark.parametrize(
    ("body", "args", "message"),
    [
        ("", ["--L-fx", "0.0"], "--L-fx for the fine stage (paper 000), this is the XY table"),
        ('rig = "gantry"\n', [], "rig: must be one of fine_stage, xy_table"),
        ('[identification]\nfidelity = "fine_stage"\n', [], "fidelity model 'fine_stage' is of another rig"),
    ],
)
def test_cli_refuses_a_bad_config_at_start(tmp_path, capsys, body, args, message):
    path = write_config(tmp_path, body)
    status = identify_cli.main(["--config", str(path), "--interface", "virtual", "--channel", "x", *args])
    err = capsys.readouterr().err.strip().splitlines()
    assert status == 2 and len(err) == 1 and message in err[0], err


@pytest.mark.processes
def test_identification_of_both_axes_through_the_bus(tmp_path):
    """canrig-identify as a user runs it (emulator and controller processes), lockstep 1 kHz."""
    out = tmp_path / "out"
    done = subprocess.run(
        [sys.executable, "-m", "launcher.identify", "--emulator-config", str(ROOT / "rigs" / "xy_table" / "emulator.toml"),
         "--config", str(IDENTIFY_TOML), "--out", str(out), "--periods", "2", "--check", "--json"],
        capture_output=True, text=True, env=env(), cwd=ROOT, timeout=300,
    )
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout)
    assert report["passed"] and report["incomplete_feedback_cycles"] == 0 and report["frames"]["errors_total"] == 0
    assert set(report["fidelity"]["pairs"]) == {"x_m/u_x", "y_m/u_y"}
    table = json.loads((out / "identification.json").read_text())["runs"][0]["frequency_response"]
    at = [table["freqs_hz"].index(f) for f in CHECKED_HZ]
    for pair, data in table["pairs"].items():
        db = np.array(data["mag_db"])[at] - np.array(data["model_mag_db"])[at]
        deg = (np.array(data["phase_deg"])[at] - np.array(data["model_phase_deg"])[at] + 180.0) % 360.0 - 180.0
        assert np.all(np.abs(db) <= 1.0) and np.all(np.abs(deg) <= 5.0), (pair, db, deg)
        assert np.all(np.array(data["coherence"])[at] > 0.99), pair
    for name in ("frf_axes.csv", "bode_axes.png"):
        assert (out / name).stat().st_size > 1000, name
