"""The XY table's controller (paper 003): friction compensation, velocity estimate, servo
design, the circle reference, the contour metrics, its config, and the four configurations run
as processes over the bus by canrig-contour."""

from __future__ import annotations

import json
import math
from dataclasses import replace
import re
import shutil
import subprocess
import sys

import numpy as np
import pytest

from canwire.config import ConfigError
from controller.rigs.xy_table.config import load_xy_controller_config
from controller.rigs.xy_table.law import ContouringLaw, servo_gain
from controller.rigs.xy_table.metrics import contour_error, contour_metrics
from controller.rigs.xy_table.reference import ANGLE, circle_centre, circle_reference, RADIUS
from controller.laws.friction_compensation import FrictionModel, friction_feedforward
from controller.laws.velocity import BackwardDifference
from daemons import REALTIME_RATES, ROOT, env, one_delay_stands_for, realtime_held, run_pair

RIG = ROOT / "rigs" / "xy_table"
CONFIG = RIG / "controller.toml"
LEVELS = FrictionModel(stiction_positive=28.0, stiction_negative=26.0, coulomb_positive=20.0, coulomb_negative=18.0)


@pytest.fixture(scope="module")
def config():
    return load_xy_controller_config(CONFIG)


@pytest.mark.parametrize(
    "velocity, command, expected",
    [
        (1e-3, 0.0, 20.0),     # moving forward: Coulomb against the motion, whatever the command
        (-1e-3, 50.0, -18.0),  # moving backward: that direction's level
        (0.0, 10.0, 10.0),     # at rest below stiction: stiction meets the command
        (0.0, -25.0, -25.0),
        (0.0, 40.0, 28.0),     # at rest above stiction: the stiction level
        (0.0, -40.0, -26.0),
        (5e-5, 10.0, 10.0),    # inside the band counts as rest
    ],
)
def test_friction_feedforward_is_eq_3_on_the_estimate(velocity, command, expected):
    assert friction_feedforward(LEVELS, velocity, command, band=1e-4) == expected


def test_alpha_scales_every_level():
    half = LEVELS.scaled(0.5)
    assert (half.stiction_positive, half.stiction_negative, half.coulomb_positive, half.coulomb_negative) == (14, 13, 10, 9)


def test_backward_difference_over_a_window():
    estimator = BackwardDifference(window=5, period_s=1e-3)
    speeds = [estimator.update(2e-3 * k) for k in range(10)]  # 2 mm/s sampled at 1 kHz
    assert speeds[0] == 0.0
    assert speeds[1:] == pytest.approx([2.0] * 9)  # exact once the window has one sample
    with pytest.raises(ValueError, match="window"):
        BackwardDifference(0, 1e-3)


def test_servo_gain_places_the_damping(config):
    for model in config.axes.values():
        kp = servo_gain(model.gain, model.time_constant_s, 0.7)
        poles = np.roots([model.time_constant_s, 1.0, model.gain * kp])
        assert -poles[0].real / abs(poles[0]) == pytest.approx(0.7)


def test_circle_reference_runs_once_round_at_the_feedrate(config):
    scenario = config.scenario
    reference = circle_reference(scenario)
    xc, yc = circle_centre(scenario)
    start, quarter, end = reference(0.0), reference(scenario.duration_s / 4), reference(scenario.duration_s)
    assert (start["x_m"], start["y_m"]) == (0.0, 0.0)  # starts where the table rests
    assert math.hypot(quarter["x_m"] - xc, quarter["y_m"] - yc) == pytest.approx(scenario.radius_m)
    assert quarter["x_m"] == pytest.approx(xc) and quarter["y_m"] == pytest.approx(scenario.radius_m)
    assert end["x_m"] == pytest.approx(0.0, abs=1e-12) and end["y_m"] == pytest.approx(0.0, abs=1e-12)
    assert start[ANGLE] == pytest.approx(math.pi / 2) and start[RADIUS] == pytest.approx(scenario.radius_m)
    assert scenario.duration_s == pytest.approx(2 * math.pi * scenario.radius_m / (0.88 / 60))


def test_contour_metrics_of_a_known_offset(config):
    scenario = config.scenario
    xc, yc = circle_centre(scenario)
    t = np.arange(1000) * 1e-3
    phi = t * 2.0
    x, y = xc + (scenario.radius_m + 5e-6) * np.cos(phi), yc + (scenario.radius_m + 5e-6) * np.sin(phi)
    x[10] = np.nan  # a missing evaluation frame is left out
    assert contour_error(x[:5], y[:5], scenario) == pytest.approx([5e-6] * 5)
    metrics = contour_metrics(t, x, y, scenario, 1e-3)
    assert metrics["samples"] == 999
    assert metrics["iae_m_s"] == pytest.approx(5e-6 * 999e-3)
    assert metrics["itae_m_s2"] == pytest.approx(5e-6 * 1e-3 * (t.sum() - t[10]))
    assert metrics["max_m"] == pytest.approx(5e-6)


def test_the_law_clamps_to_the_drive_limit_and_each_module_switches(config):
    law = ContouringLaw(config)
    refs = circle_reference(config.scenario)(0.0)
    out = law.update(0.0, refs, {"x_m": 1.0, "y_m": -1.0})  # a metre off: saturates
    assert out == {"u_x": -config.command_limit, "u_y": config.command_limit}
    plain = ContouringLaw(config).update(0.0, refs, {"x_m": 1e-5, "y_m": 0.0})
    with_fc = ContouringLaw(replace(config, friction_alpha=0.5)).update(0.0, refs, {"x_m": 1e-5, "y_m": 0.0})
    assert with_fc["u_x"] == pytest.approx(2 * plain["u_x"])  # at rest below stiction: eq. (3) adds u itself


@pytest.mark.parametrize(
    "pattern, replacement, expected",
    [
        (r"^alpha = 0.0", "alpha = 1.5", "friction_compensation.alpha"),
        (r"^damping = 0.7", "damping = -1.0", "servo.damping"),
        (r"^radius_m = 0.01", "radius_m = 0", "scenario.radius_m"),
        (r"^command_limit = 255.0", "command_limit = 400.0", "cannot carry the command limit 400"),
        (r'^message = "XENC_Position"', 'message = "XENC_Posn"', "XENC_Posn"),
        (r"^W_D = 0.0", "W_D = 0.0\nW_F = 1.0", "cross_coupling.W_F: unknown key"),  # a misspelt key fails
        (r"^velocity_window = 5", "velocity_window = 5\nvelocity_windows = 3", "servo.velocity_windows: unknown key"),
    ],
)
def test_a_bad_xy_controller_config_fails_with_one_line(tmp_path, pattern, replacement, expected):
    rig = tmp_path / "xy_table"
    shutil.copytree(RIG, rig)
    text = (rig / "controller.toml").read_text().replace("../../dbc", str(ROOT / "dbc"))
    changed = re.sub(pattern, replacement, text, count=1, flags=re.M)
    assert changed != text
    (rig / "controller.toml").write_text(changed)
    with pytest.raises(ConfigError) as error:
        load_xy_controller_config(rig / "controller.toml")
    assert expected in str(error.value) and "\n" not in str(error.value)


@pytest.mark.processes
def test_the_four_configurations_over_the_bus_and_their_performance_factors(tmp_path):
    """canrig-contour at the high feedrate: every configuration runs in lockstep as two
    processes; each module cuts the contour error, and both together cut it most."""
    done = subprocess.run(
        [sys.executable, "-m", "launcher.contour", "--out", str(tmp_path), "--feedrates", "1.94", "--no-plots"],
        capture_output=True, text=True, env=env(), cwd=ROOT, timeout=600,
    )
    assert done.returncode == 0, done.stderr
    table = json.loads((tmp_path / "contour_table.json").read_text())["1.94"]
    assert set(table["metrics"]) == {"servo", "fc0.5", "fc0.8", "cc1", "cc1.5", "cc1+fc0.5", "cc1.5+fc0.5",
                                     "cc1+fc0.8", "cc1.5+fc0.8"}
    for name in table["metrics"]:
        run = json.loads((tmp_path / f"run_1.94_{name}.json").read_text())
        assert run["outcome"] == "completed" and run["frames"]["errors_total"] == 0, name
        assert run["cycle_time"]["incomplete_feedback_cycles"] == 0, name
    for row in table["performance"]:
        for metric in ("iae_m_s", "itae_m_s2"):
            p = row[metric]
            assert p["P_cc"] < 1 and p["P_fc"] < 1, (row["alpha"], row["cross_coupling_factor"], p)
            assert p["P_cc,fc"] < min(p["P_cc"], p["P_fc"]), p
    assert (tmp_path / "contour_table.md").read_text().count("| 1.94 |") == 8


@pytest.mark.processes
def test_friction_identification_through_the_bus_recovers_the_emulated_levels(tmp_path):
    """canrig-friction-id: break-away ramps and steady-state steps per axis and direction, from
    encoder motion alone, against the emulator's levels (rigs/xy_table/plant.toml)."""
    import tomllib

    done = subprocess.run([sys.executable, "-m", "launcher.friction_id", "--out", str(tmp_path)],
                          capture_output=True, text=True, env=env(), cwd=ROOT, timeout=600)
    assert done.returncode == 0, done.stderr
    assert (tmp_path / "friction_id.png").stat().st_size > 20_000  # the fit's plot beside the JSON
    identified = json.loads(done.stdout)["identified"]
    with (RIG / "plant.toml").open("rb") as f:
        emulated = tomllib.load(f)
    assert {(i["axis"], i["direction"]) for i in identified} == {("x", 1), ("x", -1), ("y", 1), ("y", -1)}
    for i in identified:
        p = emulated[i["axis"]]
        side = "positive" if i["direction"] > 0 else "negative"
        gain = p["drive_gain"] * p["pulley_ratio"] * p["leadscrew_pitch_m"]
        assert abs(i["stiction"] - p[f"stiction_{side}"]) <= 1.0, i  # one step of the PWM# command
        assert abs(i["coulomb"] - p[f"coulomb_{side}"]) <= 0.5, i
        assert i["gain"] == pytest.approx(gain, rel=0.01), i


XY_REALTIME_ATTEMPTS = 3


@pytest.mark.processes
@pytest.mark.parametrize("rate", REALTIME_RATES)
def test_contouring_in_realtime_reaches_the_lockstep_contour_error(tmp_path, rate):
    """The servo-only circle in realtime against lockstep at the SYNC-to-command delay the
    realtime run showed: IAE and maximum of the contour error within 5 %.

    Measured here at 250 Hz (four runs): maximum within 0.2 %, IAE 1.3-2.3 % lower in realtime,
    because the cycles without complete feedback (3-5 of 1071) have no true position and drop out
    of its sum. The delay itself hardly matters at this table's speed (one period more changes the
    IAE by 0.3 %), so unlike the fine stage's test this does not tell the delays apart; it shows
    that the contouring loop holds its lockstep result when the wall clock paces it. Precondition
    on the machine as there (retried, then a skip with what was measured)."""
    period, busy_poll = REALTIME_RATES[rate]
    common = ("--period", str(period))
    for _attempt in range(XY_REALTIME_ATTEMPTS):
        realtime = run_pair(tmp_path / "rt", *common, "--pacing", "realtime", *busy_poll, rig="xy_table",
                            emulator_args=("--pacing", "realtime", *common, *busy_poll))
        held, how = realtime_held(realtime, 0.03)
        if held:
            held, timing = one_delay_stands_for(realtime.controller["cycle_time"], period)
            how = f"{how}, {timing}"
        if held:
            break
    else:
        pytest.skip(f"machine too loaded to hold {1 / period:.0f} Hz realtime in {XY_REALTIME_ATTEMPTS} attempts; last: {how}")
    delay = realtime.emulator["command_delay_after_sync_s"]["p50"]
    lockstep = run_pair(tmp_path / "ls", *common, rig="xy_table", emulator_args=(*common, "--command-delay", str(delay)))
    assert lockstep.returncode == 0, lockstep.stderr
    rt, ls = realtime.controller["metrics"], lockstep.controller["metrics"]
    for metric in ("iae_m_s", "max_m"):
        assert rt[metric] == pytest.approx(ls[metric], rel=0.05), (metric, how)
