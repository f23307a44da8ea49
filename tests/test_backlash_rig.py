"""The backlash pair (paper 001) through the bus: its configs, its emulated plant, and the four
cases of `canrig run backlash` (free motion and contact, conventional and proposed) as two
processes each in lockstep, against the claims the paper makes of twist control."""

from __future__ import annotations

import json
import math
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from canwire.config import ConfigError
from controller.rigs.backlash_pair.config import load_backlash_controller_config
from emulator.config import load_emulator_config
from controller.rigs import RIGS as RIGS_OF_CONTROLLER
from emulator.rigs import RIGS

ROOT = Path(__file__).resolve().parent.parent
RIG = ROOT / "rigs" / "backlash_pair"
PLAY_AT_THE_MOTOR = 43.0 * math.radians(0.5)  # rad: plant.toml's backlash seen at the motor scale
CASE_DURATION_S = 2.5  # two and a half operator cycles: the last whole one is the steady window


def copy_rig(tmp_path: Path) -> Path:
    folder = tmp_path / "backlash_pair"
    shutil.copytree(RIG, folder)
    for name in ("emulator_conventional.toml", "controller_conventional.toml"):
        path = folder / name
        path.write_text(path.read_text().replace('"../../dbc/', f'"{ROOT}/dbc/'))
    return folder


# ---- configs -------------------------------------------------------------------------------


def test_the_conventional_rig_mounts_one_slave_motor_and_the_proposed_two():
    conventional = load_emulator_config(RIG / "emulator_conventional.toml")
    proposed = load_emulator_config(RIG / "emulator_contact.toml")
    assert [d.plant_input for d in conventional.drives] == ["tau_master", "tau_slave_1"]
    assert [d.plant_input for d in proposed.drives] == ["tau_master", "tau_slave_1", "tau_slave_2"]
    assert conventional.plant.wall is None and proposed.plant.wall is not None
    assert RIGS["backlash_pair"].rig_class(conventional).joint.n == 1
    assert RIGS["backlash_pair"].rig_class(proposed).joint.n == 2


def test_the_controller_configuration_follows_the_drives_it_maps():
    assert load_backlash_controller_config(RIG / "controller_conventional.toml").configuration == "conventional"
    proposed = load_backlash_controller_config(RIG / "controller.toml")
    assert proposed.configuration == "proposed" and proposed.slave_roles == ("slave_1", "slave_2")


@pytest.mark.parametrize("file, edit, named", [
    ("plant.toml", ("[gear]         #", "[gear]\nbacklash_degree = 0.5\n#"), "gear.backlash_degree: unknown key"),
    ("plant.toml", ("ratio = 43.0", "ratio = -43.0"), "gear.ratio: must be positive"),
    ("plant.toml", ("direction = 1 ", "direction = 2 "), "wall.direction: must be 1 or -1"),
    ("emulator_conventional.toml", ('environment = "free"', 'environment = "vacuum"'), "environment: must be one of free, wall"),
    # an encoder of the second slave motor on a rig that does not mount it
    ("emulator_conventional.toml", ('quantity = "slave_1_rad"', 'quantity = "slave_2_rad"'),
     "sensors.slave_1_encoder: slave_2_rad exists only with a drive for tau_slave_2"),
])
def test_a_bad_emulator_config_fails_naming_the_file_and_the_key(tmp_path, file, edit, named):
    folder = copy_rig(tmp_path)
    path = folder / file
    assert edit[0] in path.read_text()
    path.write_text(path.read_text().replace(*edit, 1))
    with pytest.raises(ConfigError) as error:
        load_emulator_config(folder / "emulator_conventional.toml")
    assert named in str(error.value) and file in str(error.value)


@pytest.mark.parametrize("file, edit, named", [
    ("controller_conventional.toml", ("[limits]", "[twist]\nforce_gain = 1.0\nload_share = 1.0\ncommand_nm = 0.002\n\n[limits]"),
     "twist: twist control needs the second slave motor"),
    ("controller.toml", ("[twist]", "[twisted]"), "twisted: unknown key; did you mean 'twist'?"),
    ("controller_conventional.toml", ("[evaluation.wall_torque]", "[evaluation.wal_torque]"), "evaluation.wal_torque: unknown key"),
    ("controller_conventional.toml", ("input_delay_periods = 1", "input_delay_periods = -1"), "observers.input_delay_periods"),
    ("controller_conventional.toml", ("force_gain = 1.0", "force_gain = 1.0\nforce = 2.0"), "bilateral.force: unknown key"),
])
def test_a_bad_controller_config_fails_naming_the_key(tmp_path, file, edit, named):
    folder = copy_rig(tmp_path)
    path = folder / file
    assert edit[0] in path.read_text()
    path.write_text(path.read_text().replace(*edit, 1))
    with pytest.raises(ConfigError) as error:
        load_backlash_controller_config(folder / file)
    assert named in str(error.value)


# ---- the plant -----------------------------------------------------------------------------


def test_the_operator_moves_the_master_and_nothing_moves_the_slaves_without_torque():
    rig = RIGS["backlash_pair"].rig_class(load_emulator_config(RIG / "emulator.toml"))
    rig.advance_to(0.25)  # drives disabled: no torque anywhere; the hand pulls towards 3 sin(2 pi t)
    values = rig.sample().values
    assert values["master_rad"] > 0.1
    assert values["slave_1_rad"] == values["slave_2_rad"] == values["output_rad"] == 0.0
    assert values["gear_1_torque"] == values["gear_2_torque"] == values["wall_torque"] == 0.0


# ---- the four cases through the bus ----------------------------------------------------------


@pytest.fixture(scope="module")
def four_cases(tmp_path_factory) -> dict[str, dict]:
    out = tmp_path_factory.mktemp("backlash")
    done = subprocess.run([sys.executable, "-m", "launcher.cli", "run", "backlash", "--out", str(out),
                           "--duration", str(CASE_DURATION_S)], capture_output=True, text=True, timeout=900, cwd=ROOT)
    assert done.returncode == 0, done.stderr[-3000:]
    rows = json.loads((out / "backlash_table.json").read_text())
    assert (out / "backlash_table.md").read_text() in done.stdout  # the table the README quotes
    assert all((out / f"{row['case']}.png").is_file() for row in rows)
    return {row["case"]: row for row in rows}



@pytest.mark.processes
def test_every_case_completes_over_the_bus_without_a_bad_frame(four_cases):
    assert sorted(four_cases) == ["contact_conventional", "contact_proposed", "free_conventional", "free_proposed"]
    for row in four_cases.values():
        assert row["outcome"] == "completed" and row["passed"]


@pytest.mark.processes
@pytest.mark.parametrize("environment", ["free", "contact"])
def test_twist_keeps_both_trains_engaged_and_one_motor_alone_does_not(four_cases, environment):
    proposed, conventional = four_cases[f"{environment}_proposed"], four_cases[f"{environment}_conventional"]
    assert proposed["trains_engaged"] == [True, True]
    assert conventional["trains_engaged"] == [False] and conventional["trains_free_fraction"][0] > 0.05


@pytest.mark.processes
@pytest.mark.parametrize("environment", ["free", "contact"])
def test_twist_cuts_the_backlash_error_three_times_or_more(four_cases, environment):
    """Paper 001: about three times, in free motion and in contact."""
    proposed, conventional = four_cases[f"{environment}_proposed"], four_cases[f"{environment}_conventional"]
    assert conventional["backlash_error_peak_rad"] > 0.3 * PLAY_AT_THE_MOTOR  # the play does open
    assert proposed["backlash_error_peak_rad"] < conventional["backlash_error_peak_rad"] / 3


@pytest.mark.processes
def test_bilateral_control_tracks_the_master_and_balances_action_and_reaction(four_cases):
    for row in four_cases.values():
        assert row["tracking_error_peak_rad"] < 0.1  # of the operator's 3 rad
        # action and reaction: in the operator's band, the residual is below the operator's torque
        assert row["residual_in_band_rms_nm"] < 0.7 * row["operator_torque_rms_nm"]


@pytest.mark.processes
def test_only_the_contact_cases_press_the_wall(four_cases):
    for name, row in four_cases.items():
        assert (row["wall_torque_peak_nm"] > 0.05) == name.startswith("contact"), name


@pytest.mark.processes
def test_the_sweep_finds_where_command_delay_costs_the_proposed_configuration_its_hold(tmp_path):
    """At 1 kHz the controller is designed for one period of delay: it holds there, not at four."""
    out = tmp_path / "sweep"
    done = subprocess.run([sys.executable, "-m", "launcher.cli", "run", "backlash-sweep", "--out", str(out),
                           "--configurations", "proposed", "--periods", "0.001", "--delays", "1", "4",
                           "--duration", "2"], capture_output=True, text=True, timeout=900, cwd=ROOT)
    assert done.returncode == 0, done.stderr[-3000:]
    rows = {row["delay_periods"]: row for row in json.loads((out / "backlash_sweep.json").read_text())}
    assert rows[1]["held"] and rows[1]["trains_engaged"] == [True, True]
    assert not rows[4]["held"] and rows[4]["tracking_error_peak_rad"] > 10 * rows[1]["tracking_error_peak_rad"]
    assert "| proposed | 1 ms |" in done.stdout and "**lost**" in done.stdout


@pytest.mark.processes
def test_the_rig_runs_unchanged_against_a_dbc_that_renames_reorders_and_rescales_its_signals(tmp_path):
    from launcher.host import bus_arguments, run_one_job

    variant = ROOT / "rigs" / "backlash_pair_variant"
    results, _ = run_one_job(tmp_path, "variant", ["--config", str(variant / "emulator.toml")], variant / "controller.toml",
                             [], bus_arguments(), "teleoperate", 600.0, duration=CASE_DURATION_S)
    assert results["outcome"] == "completed" and results["frames"]["errors_total"] == 0
    m = results["metrics"]
    assert [g["engaged_throughout"] for g in m["gears"].values()] == [True, True]
    assert m["backlash_error_rad"]["peak"] < 0.1 * PLAY_AT_THE_MOTOR


def test_one_frame_per_node_carries_the_same_machine_with_half_the_answers(tmp_path):
    """The proposed rig on dbc/backlash_pair_fd_per_node.dbc (each drive's statusword, torque and
    encoder in one FD frame) against the same rig on backlash_pair_fd.dbc: the same teleoperation to
    the last digit (lockstep; the commands take effect at the next SYNC on both buses), from three
    answer frames a cycle instead of six, and none of the encoders' own frames on the bus."""
    from launcher.host import bus_arguments, run_one_job

    rig, runs = ROOT / "rigs" / "backlash_pair", {}
    for tag, suffix in (("frame_per_message", ""), ("frame_per_node", "_per_node")):
        runs[tag], _ = run_one_job(tmp_path, tag, ["--config", str(rig / f"emulator{suffix}.toml")],
                                   rig / f"controller{suffix}.toml", [], bus_arguments(), "teleoperate", 600.0,
                                   duration=CASE_DURATION_S)
    per_message, per_node = runs["frame_per_message"], runs["frame_per_node"]
    assert per_node["outcome"] == "completed" and per_node["frames"]["errors_total"] == 0
    assert per_node["metrics"] == per_message["metrics"]
    received = per_node["frames"]["rx"]
    assert not any(name.endswith("_Position") for name in received)
    assert received["S2_Feedback"] == per_message["frames"]["rx"]["S2_Feedback"] == per_message["frames"]["rx"]["S2_Position"]


# ---- identification: a slave motor with its gear locked -------------------------------------


def test_a_bias_that_would_let_the_gear_unlock_is_refused_at_start(tmp_path):
    from controller.rigs.backlash_pair.identification import load_gear_identification_config

    folder = copy_rig(tmp_path)
    path = folder / "identify_conventional.toml"
    path.write_text(path.read_text().replace("slave_1 = 1.0e-3", "slave_1 = 7.0e-4"))
    controller = load_backlash_controller_config(path)
    with pytest.raises(ConfigError, match="bias.slave_1: 0.0007 minus the excitation's peak .* or the gear unlocks"):
        load_gear_identification_config(path, controller)


def test_the_daemon_offers_no_identify_job_for_another_configuration_than_its_own():
    from controller import daemon

    parser, rig_flags = daemon.build_parser()
    conventional = str(RIG / "controller_conventional.toml")
    args = parser.parse_args(["--config", conventional])  # the folder's identify.toml is the proposed rig's
    _, identification = daemon._load(RIGS_OF_CONTROLLER["backlash_pair"], args, rig_flags)
    assert identification is None
    args = parser.parse_args(["--config", conventional, "--identification", str(RIG / "identify.toml")])
    with pytest.raises(ConfigError, match="maps the drives master, slave_1, slave_2, the controller config master, slave_1"):
        daemon._load(RIGS_OF_CONTROLLER["backlash_pair"], args, rig_flags)
    args = parser.parse_args(["--config", conventional, "--identification", str(RIG / "identify_conventional.toml")])
    assert daemon._load(RIGS_OF_CONTROLLER["backlash_pair"], args, rig_flags)[1] is not None


@pytest.mark.processes
@pytest.mark.parametrize("configuration", ["conventional", "proposed"])
def test_the_locked_gear_identified_through_the_bus_matches_its_model_and_not_the_motor_alone(tmp_path, configuration):
    suffix = "_conventional" if configuration == "conventional" else ""
    done = subprocess.run([sys.executable, "-m", "launcher.cli", "run", "identify", "--out", str(tmp_path),
                           "--emulator-config", str(RIG / f"emulator{suffix}.toml"),
                           "--config", str(RIG / f"identify{suffix}.toml"), "--check", "--no-plots"],
                          capture_output=True, text=True, timeout=900, cwd=ROOT)
    assert done.returncode == 0, done.stderr[-3000:]
    report = json.loads((tmp_path / "identification.json").read_text())
    assert report["passed"] and report["frames"]["errors_total"] == 0 and report["configuration"] == configuration
    motors = 1 if configuration == "conventional" else 2
    assert len(report["fidelity"]["pairs"]) == motors**2  # every slave angle from every slave torque
    # The gear is locked: at 1 Hz the response is the inertia of the motors and the output, 6 dB
    # (conventional) or more below that of one rotor alone with its gear open.
    table = report["runs"][0]["frequency_response"]
    one_hertz = table["freqs_hz"].index(1.0)
    rotor_alone_db = -20 * math.log10(1.1e-6 * (2 * math.pi) ** 2)
    for pair in table["pairs"].values():
        assert pair["mag_db"][one_hertz] < rotor_alone_db - 5.0


def test_each_node_sends_one_heartbeat_though_its_encoder_shares_it():
    """A drive and its motor encoder are one node (one heartbeat), as on a real drive."""
    from collections import Counter

    from test_emulator_service import Node

    node = Node(load_emulator_config(RIG / "emulator.toml"))
    try:
        node.service._send_heartbeats(0.0, node.service.nodes.all)
        ids = Counter(frame.arbitration_id for frame in node.drain().frames)
    finally:
        node.close()
    assert ids == {0x701: 1, 0x702: 1, 0x703: 1}
