"""Bad rig configs fail with one line that names the problem; the shipped configs agree.

Each case copies the shipped fine-stage configs, plant and DBC into tmp_path, breaks one
thing, and expects canwire.config.ConfigError whose text is one line naming the key or name.
"""

from __future__ import annotations

import re
import shutil
import tomllib
from pathlib import Path

import pytest

from canwire.config import ConfigError, load_toml
from controller.rigs.fine_stage.config import load_controller_config
from emulator.config import load_emulator_config

ROOT = Path(__file__).resolve().parent.parent
RIG = ROOT / "rigs" / "fine_stage"
DBC = ROOT / "dbc" / "fine_stage_fd.dbc"  # the rig's DBC (copied as fine_stage.dbc)

LOADERS = {"emulator": load_emulator_config, "controller": load_controller_config}


@pytest.fixture
def rig(tmp_path: Path) -> Path:
    """A copy of the rig in tmp_path: emulator.toml, controller.toml, plant.toml, fine_stage.dbc."""
    for toml in RIG.glob("*.toml"):
        shutil.copy(toml, tmp_path / toml.name)
    shutil.copy(DBC, tmp_path / "fine_stage.dbc")
    for side in LOADERS:
        path = tmp_path / f"{side}.toml"
        replace(path, r'^dbc = "[^"]*"', 'dbc = "fine_stage.dbc"')
        replace(path, r'^plant = "[^"]*"', 'plant = "plant.toml"')
    return tmp_path


def replace(path: Path, pattern: str, new: str, count: int = 1) -> None:
    """Replace the first `count` matches of a line pattern; the pattern must be there."""
    text = path.read_text(encoding="utf-8")
    changed, n = re.subn(pattern, new, text, count=count, flags=re.MULTILINE)
    assert n == count, f"{pattern!r} not found in {path.name}"
    path.write_text(changed, encoding="utf-8")


def expect_error(side: str, rig: Path, *mentions: str) -> str:
    with pytest.raises(ConfigError) as info:
        LOADERS[side](rig / f"{side}.toml")
    message = str(info.value)
    assert message.strip(), "empty error"
    assert "\n" not in message and "\r" not in message, f"not one line: {message!r}"
    for word in mentions:
        assert word in message, f"{word!r} not in {message!r}"
    return message


@pytest.mark.parametrize("side", LOADERS)
def test_the_copied_rig_loads(rig: Path, side: str) -> None:
    # The baseline of every mutation below: unbroken, the copy loads.
    config = LOADERS[side](rig / f"{side}.toml")
    assert config.path == (rig / f"{side}.toml").resolve()
    assert config.db.get_message_by_name("VCM1_Command").frame_id == 0x201


# (side, file to break, line pattern, replacement, words the error must contain)
CASES = [
    # missing keys
    ("emulator", "emulator.toml", r"^substeps_per_period = .*$", "", ["timing.substeps_per_period", "missing"]),
    ("emulator", "emulator.toml", r"^heartbeat_period_s = .*$", "", ["timing.heartbeat_period_s", "missing"]),
    ("emulator", "emulator.toml", r"^watchdog_cycles = .*$", "", ["drives.vcm_x1.watchdog_cycles", "missing"]),
    ("emulator", "emulator.toml", r"^L_fx2 = .*$", "", ["geometry.L_fx2", "missing"]),
    ("emulator", "emulator.toml", r"^crc_signal = .*$", "", ["e2e.crc_signal", "missing"]),
    ("controller", "controller.toml", r"^bitrate = .*$", "", ["bus.bitrate", "missing"]),
    ("controller", "controller.toml", r"^L_fx1 = .*$", "", ["actuation.L_fx1", "missing"]),
    ("controller", "controller.toml", r"^stale_feedback_cycles = .*$", "", ["timing.stale_feedback_cycles", "missing"]),
    ("controller", "controller.toml", r"^counter_signal = .*$", "", ["e2e.counter_signal", "missing"]),
    # wrong types
    ("emulator", "emulator.toml", r"^substeps_per_period = .*$", 'substeps_per_period = "10"', ["timing.substeps_per_period", "expected int"]),
    ("emulator", "emulator.toml", r"^L_fx1 = .*$", 'L_fx1 = "0.078"', ["geometry.L_fx1", "expected float"]),
    ("emulator", "emulator.toml", r"^limit = .*$", "limit = true", ["drives.vcm_x1.limit", "expected float"]),
    ("emulator", "emulator.toml", r"^period_s = .*$", "period_s = [0.001]", ["timing.period_s", "expected float"]),
    ("controller", "controller.toml", r"^stale_feedback_cycles = .*$", "stale_feedback_cycles = 5.0", ["timing.stale_feedback_cycles", "expected int"]),
    ("controller", "controller.toml", r"^decoupling = .*$", "decoupling = 1", ["actuation.decoupling", "expected str"]),
    ("controller", "controller.toml", r"^step_m = .*$", 'step_m = "100e-6"', ["scenario.step_m", "expected float"]),
    # unknown keys in the emulator config (issue 15: a misspelt key fails, never ignored)
    ("emulator", "emulator.toml", r"^rig = .*$", 'rig = "fine_stage"\nsubsteps = 20', ["substeps", "unknown key"]),
    ("emulator", "emulator.toml", r"^substeps_per_period = .*$", "substeps_per_period = 10\nsubstep_per_period = 20",
     ["timing.substep_per_period", "unknown key"]),
    ("emulator", "emulator.toml", r"^watchdog_cycles = .*$", "watchdog_cycles = 50\nwatchdog_cycle = 5",
     ["drives.vcm_x1.watchdog_cycle", "unknown key"]),
    ("emulator", "emulator.toml", r'setpoint = "ForceSetpoint"', 'setpoint = "ForceSetpoint", setpoint_scale = 2',
     ["drives.vcm_x1.command.setpoint_scale", "unknown key"]),
    ("emulator", "emulator.toml", r"^L_fx2 = (.*)$", r"L_fx2 = \1\nL_fx3 = 0.0", ["geometry.L_fx3", "unknown key"]),
    ("emulator", "emulator.toml", r'^message = "SYNC"$', 'message = "SYNC"\nperiod_s = 0.002', ["sync.period_s", "unknown key"]),
    ("controller", "controller.toml", r"^stale_feedback_cycles = .*$", "stale_feedback_cycles = 20\nstale_cycles = 5",
     ["timing.stale_cycles", "unknown key"]),
    ("controller", "controller.toml", r'statusword = "Statusword"', 'statusword = "Statusword", unit = "N"',
     ["feedback.unit", "unknown key"]),
    ("controller", "controller.toml", r"^\[sensors\.x_m\]$", "[sensors.z_m]\nmessage = \"XSENS_Position\"\nsignal = \"Position\"\n\n[sensors.x_m]",
     ["sensors.z_m", "unknown key"]),
    ("controller", "controller.toml", r"^step_m = (.*)$", r"step_m = \1\nstep_mm = 0.1", ["scenario.step_mm", "unknown key"]),
    ("controller", "controller.toml", r"^L_fx1 = (.*)$", r"L_fx1 = \1\nLfx = 0.0", ["actuation.Lfx", "unknown key"]),
    ("controller", "controller.toml", r"^bandwidth_hz = (.*)$", r"bandwidth_hz = \1\nbandwidth = 20.0", ["loops.x.bandwidth", "unknown key"]),
    ("controller", "controller.toml", r"^status_period_s = (.*)$", r"status_period_s = \1\nstatus_period = 0.5",
     ["supervision.status_period", "unknown key"]),
    # unknown top-level keys and tables of the controller config, with the closest valid one
    ("controller", "controller.toml", r'^rig = (.*)$', r'rig = \1\nbogus = 1', ["bogus", "unknown key"]),
    ("controller", "controller.toml", r"^\[timing\]$", "[timming]\nx = 1\n\n[timing]", ["timming", "unknown key", "did you mean 'timing'"]),
    # unknown plant parameter (the plant file is shared, so both sides see it)
    ("emulator", "plant.toml", r"\Z", "M_x3 = 1.0\n", ["M_x3", "unknown"]),
    ("controller", "plant.toml", r"\Z", "M_x3 = 1.0\n", ["M_x3", "unknown"]),
    # impossible plant values (issue 15): no mass, a negative spring, an infinite viscosity
    ("emulator", "plant.toml", r"^M_x2 = .*$", "M_x2 = 0.0", ["plant.toml", "M_x2", "positive"]),
    ("emulator", "plant.toml", r"^J_thy = .*$", "J_thy = -0.1", ["plant.toml", "J_thy", "positive"]),
    ("emulator", "plant.toml", r"^K_thy = .*$", "K_thy = -1200.0", ["plant.toml", "K_thy", ">= 0"]),
    ("controller", "plant.toml", r"^C_x1 = .*$", "C_x1 = inf", ["plant.toml", "C_x1", ">= 0"]),
    # a message that is not in the DBC
    ("emulator", "emulator.toml", r'^emcy = "VCM1_EMCY"$', 'emcy = "VCM1_EMCX"', ["VCM1_EMCX"]),
    ("emulator", "emulator.toml", r'^message = "XSENS_Position"$', 'message = "XSENS_Pos"', ["XSENS_Pos"]),
    ("emulator", "emulator.toml", r'message = "VCM2_Command"', 'message = "VCM9_Command"', ["VCM9_Command"]),
    ("emulator", "emulator.toml", r'^message = "SYNC"$', 'message = "SYNCH"', ["SYNCH"]),
    ("controller", "controller.toml", r'^emcy = "VCM1_EMCY"$', 'emcy = "VCM1_EMCX"', ["VCM1_EMCX"]),
    ("controller", "controller.toml", r'^message = "TRUTH_Xm"$', 'message = "TRUTH_X"', ["TRUTH_X"]),
    ("controller", "controller.toml", r'message = "THY_Feedback"', 'message = "THY_Feedbak"', ["THY_Feedbak"]),
    # a signal that is not in the message
    ("emulator", "emulator.toml", r'setpoint = "ForceSetpoint"', 'setpoint = "ForceSetPoint"', ["ForceSetPoint"]),
    ("emulator", "emulator.toml", r'actual = "ActualTorque"', 'actual = "ActualForce"', ["ActualForce", "THY_Feedback"]),
    ("emulator", "emulator.toml", r'^signal = "Position"$', 'signal = "Angle"', ["Angle", "XSENS_Position"]),
    ("controller", "controller.toml", r'statusword = "Statusword"', 'statusword = "StatusWord"', ["StatusWord"]),
    ("controller", "controller.toml", r'^signal = "ThetaYTrue"$', 'signal = "ThetaY"', ["ThetaY"]),
    ("controller", "controller.toml", r'^nmt_state_signal = .*$', 'nmt_state_signal = "NMT"', ["NMT"]),
    # a drive limit beyond the DBC range
    ("emulator", "emulator.toml", r"^limit = 20\.0", "limit = 31.0", ["ActualForce", "31.0", "limit"]),
    ("emulator", "emulator.toml", r"^limit = 2\.0", "limit = 3.5", ["ActualTorque", "3.5", "limit"]),
    ("controller", "controller.toml", r"^limit = 20\.0", "limit = 31.0", ["ForceSetpoint", "31.0", "limit"]),
    ("controller", "controller.toml", r"^limit = 2\.0", "limit = 3.5", ["TorqueSetpoint", "3.5", "limit"]),
    # substeps below the floor
    ("emulator", "emulator.toml", r"^substeps_per_period = .*$", "substeps_per_period = 9", ["timing.substeps_per_period", "10", "9"]),
    ("emulator", "emulator.toml", r"^substeps_per_period = .*$", "substeps_per_period = 0", ["timing.substeps_per_period"]),
    # impossible times (issue 15): negative delays, NaN and infinite periods
    ("emulator", "emulator.toml", r"^controller_compute_s = .*$", "controller_compute_s = -0.001",
     ["timing.controller_compute_s", ">= 0", "-0.001"]),
    ("emulator", "emulator.toml", r"^controller_compute_s = .*$", "controller_compute_s = inf",
     ["timing.controller_compute_s", "inf"]),
    # the constant lockstep delay is gone (issue 14): an old config says so, not silently
    ("emulator", "emulator.toml", r"^controller_compute_s = .*$", "lockstep_command_delay_s = 0.001",
     ["timing", "lockstep_command_delay_s"]),
    # the bus (issue 14): an FD DBC needs an FD bus; a frame set that does not fit is refused
    ("emulator", "emulator.toml", r"^data_bitrate = .*$", "", ["bus.bitrate", "CAN FD", "data_bitrate"]),
    ("controller", "controller.toml", r"^data_bitrate = .*$", "", ["bus.bitrate", "CAN FD", "data_bitrate"]),
    ("emulator", "emulator.toml", r"^data_bitrate = .*$", "data_bitrate = 500000", ["bus.data_bitrate", "at least"]),
    ("emulator", "emulator.toml", r"^bitrate = .*$", "bitrate = 125000",
     ["bus.bitrate", "does not fit", "CAN FD 0.125 Mbit/s / 5 Mbit/s", "fastest period it fits is"]),
    ("emulator", "emulator.toml", r"^period_s = .*$", "period_s = 0.0005", ["bus.bitrate", "does not fit", "0.5 ms period"]),
    ("emulator", "emulator.toml", r"^(data_bitrate = .*)$", '\\1\nstuffing = "guessed"', ["bus.stuffing", "exact, worst_case"]),
    ("emulator", "emulator.toml", r"^(data_bitrate = .*)$", '\\1\noverload = "ignore"', ["bus.overload", "refuse, run"]),
    ("emulator", "emulator.toml", r"^period_s = .*$", "period_s = nan", ["timing.period_s", "positive", "nan"]),
    # the bus-fault limits (issue 15): counts, never negative
    ("emulator", "emulator.toml", r"^(data_bitrate = .*)$", '\\1\nforeign_frames_limit = -1', ["bus.foreign_frames_limit", ">= 0"]),
    ("controller", "controller.toml", r"^(data_bitrate = .*)$", '\\1\ncounter_rejects_per_s = 2.5',
     ["bus.counter_rejects_per_s", "expected int"]),
    ("controller", "controller.toml", r"^(data_bitrate = .*)$", '\\1\nforeign_frame_limit = 3', ["bus", "foreign_frame_limit"]),
    ("controller", "controller.toml", r"^period_s = .*$", "period_s = inf", ["timing.period_s", "positive", "inf"]),
    # a cyclic message without its E2E signals (issue 15: E2E must never be silently off)
    ("emulator", "fine_stage.dbc", r"^(BO_ 385 VCM1_Feedback: 6 VCM1\n(?: SG_ .*\n){3}) SG_ CRC :", r"\1 SG_ Checksum :",
     ["VCM1_Feedback", "'CRC'", "E2E"]),
    ("controller", "fine_stage.dbc", r"^(BO_ 385 VCM1_Feedback: 6 VCM1\n(?: SG_ .*\n){3}) SG_ CRC :", r"\1 SG_ Checksum :",
     ["VCM1_Feedback", "'CRC'", "E2E"]),
    ("emulator", "fine_stage.dbc", r"^(BO_ 128 SYNC: 2 CTRL\n) SG_ AliveCounter :", r"\1 SG_ Alive :", ["SYNC", "'AliveCounter'", "E2E"]),
    ("controller", "fine_stage.dbc", r"^(BO_ 513 VCM1_Command: 6 CTRL\n(?: SG_ .*\n){2}) SG_ AliveCounter :", r"\1 SG_ Alive :",
     ["VCM1_Command", "'AliveCounter'", "E2E"]),
    # the NMT table (issue 15): its signals in the DBC, CiA 301's frame, node IDs, the master's heartbeat
    ("emulator", "emulator.toml", r'^command_signal = "NmtCommand"$', 'command_signal = "NmtCmd"', ["nmt.message", "NmtCmd"]),
    ("emulator", "emulator.toml", r'^message = "NMT"$', 'message = "VCM1_EMCY"', ["nmt.message", "NmtCommand"]),
    ("emulator", "emulator.toml", r'^node_signal = "NmtNodeId"$', 'node_signal = "NmtNodeId"\nnode_id = 3', ["nmt.node_id", "unknown key"]),
    ("emulator", "emulator.toml", r'^master_consumer_s = .*$', 'master_consumer_s = 0', ["nmt.master_consumer_s", "positive"]),
    ("emulator", "emulator.toml", r'^master_heartbeat = .*$', '', ["nmt.master_consumer_s", "needs master_heartbeat"]),
    ("emulator", "emulator.toml", r'^master_heartbeat = .*$', 'master_heartbeat = "CTRL_Heartbeat"\nnode_ids = { VCM1_Heartbeat = 1, '
     'VCM2_Heartbeat = 1, THY_Heartbeat = 3, XSENS_Heartbeat = 4, THSENS_Heartbeat = 5 }', ["nmt.node_ids", "share an ID"]),
    ("controller", "controller.toml", r'^reset_on_connect = .*$', 'reset_on_connect = "yes"', ["nmt.reset_on_connect", "expected bool"]),
    ("controller", "controller.toml", r'^command_signal = "NmtCommand"$', 'command_signal = "NmtCommand"\nreset = true',
     ["nmt.reset", "unknown key", "reset_on_connect"]),
    # a DBC that does not parse
    ("emulator", "fine_stage.dbc", r"^BO_ 513 VCM1_Command: 6 CTRL$", "BO_ 513 VCM1_Command 6 CTRL", ["dbc", "does not parse"]),
    ("controller", "fine_stage.dbc", r"^BO_ 513 VCM1_Command: 6 CTRL$", "BO_ 513 VCM1_Command 6 CTRL", ["dbc", "does not parse"]),
    # overlapping signals: the DBC parses only when not strict
    ("emulator", "fine_stage.dbc", r"^ SG_ ForceSetpoint : 16\|", " SG_ ForceSetpoint : 12|", ["dbc", "overlapping"]),
    ("controller", "fine_stage.dbc", r"^ SG_ ForceSetpoint : 16\|", " SG_ ForceSetpoint : 12|", ["dbc", "overlapping"]),
    # a DBC path that points nowhere (and a plant file likewise)
    ("emulator", "emulator.toml", r'^dbc = .*$', 'dbc = "no_such.dbc"', ["dbc", "not found", "no_such.dbc"]),
    ("controller", "controller.toml", r'^dbc = .*$', 'dbc = "no_such.dbc"', ["dbc", "not found", "no_such.dbc"]),
    ("emulator", "emulator.toml", r'^plant = .*$', 'plant = "no_plant.toml"', ["plant", "not found", "no_plant.toml"]),
    ("controller", "controller.toml", r'^plant = .*$', 'plant = "no_plant.toml"', ["plant", "not found", "no_plant.toml"]),
]


@pytest.mark.parametrize(
    "side, file, pattern, new, mentions",
    CASES,
    ids=[f"{c[0]}-{c[1]}-{c[3].strip() or 'removed ' + c[2]}" for c in CASES],
)
def test_bad_config_fails_with_one_line(rig: Path, side: str, file: str, pattern: str, new: str, mentions: list[str]) -> None:
    replace(rig / file, pattern, new)
    expect_error(side, rig, *mentions)


@pytest.mark.parametrize("side", LOADERS)
def test_missing_dbc_file(rig: Path, side: str) -> None:
    (rig / "fine_stage.dbc").unlink()
    expect_error(side, rig, "dbc", "not found", "fine_stage.dbc")


@pytest.mark.parametrize("side", LOADERS)
def test_missing_dbc_file_names_the_config_once(rig: Path, side: str) -> None:
    (rig / "fine_stage.dbc").unlink()
    message = expect_error(side, rig, "dbc", "not found")
    assert message.count(f"{side}.toml") == 1, message


@pytest.mark.parametrize("side", LOADERS)
def test_dbc_that_is_not_a_dbc(rig: Path, side: str) -> None:
    (rig / "fine_stage.dbc").write_text("this is not a DBC file ;;;\n", encoding="utf-8")
    expect_error(side, rig, "dbc", "does not parse")


@pytest.mark.parametrize("side", LOADERS)
def test_config_that_is_not_toml(rig: Path, side: str) -> None:
    replace(rig / f"{side}.toml", r"^\[timing\]$", "[timing")
    expect_error(side, rig, f"{side}.toml", "TOML")


@pytest.mark.parametrize("side", LOADERS)
@pytest.mark.parametrize("period", [0.0, -0.001, float("nan")])
def test_a_period_given_on_the_command_line_is_never_quietly_replaced(rig: Path, side: str, period: float) -> None:
    """`--period 0` once fell back to the config's period without a word."""
    with pytest.raises(ConfigError) as info:
        LOADERS[side](rig / f"{side}.toml", period_s=period)
    assert "timing.period_s" in str(info.value) and "command line" in str(info.value)


@pytest.mark.parametrize("side", LOADERS)
def test_missing_config_file(tmp_path: Path, side: str) -> None:
    with pytest.raises(ConfigError) as info:
        LOADERS[side](tmp_path / "nowhere.toml")
    assert "\n" not in str(info.value) and "nowhere.toml" in str(info.value)


# ---- the shipped configs agree with each other ---------------------------------------------


def test_shipped_configs_agree_on_actuation_heights() -> None:
    emulator = load_emulator_config(RIG / "emulator.toml")
    controller = load_controller_config(RIG / "controller.toml")
    assert tuple(emulator.plant.actuator_heights) == (controller.actuation.L_fx1, controller.actuation.L_fx2)
    assert emulator.plant.actuator_heights[0] != emulator.plant.actuator_heights[1]


def test_shipped_configs_point_at_the_same_plant_and_dbc() -> None:
    paths = {}
    for side in LOADERS:
        path = RIG / f"{side}.toml"
        with open(path, "rb") as f:
            values = tomllib.load(f)
        paths[side] = {key: (path.parent / values[key]).resolve() for key in ("plant", "dbc")}
    assert paths["emulator"]["plant"] == paths["controller"]["plant"] == (RIG / "plant.toml").resolve()
    assert paths["emulator"]["dbc"] == paths["controller"]["dbc"] == DBC.resolve()
    assert (RIG / "plant.toml").is_file() and DBC.is_file()


def test_shipped_plant_and_model_carry_the_same_numbers() -> None:
    emulator = load_emulator_config(RIG / "emulator.toml")
    controller = load_controller_config(RIG / "controller.toml")
    with open(RIG / "plant.toml", "rb") as f:
        plant = tomllib.load(f)
    for key, value in plant.items():
        assert getattr(emulator.plant.params, key) == value, key
        assert getattr(controller.model, key) == value, key


# ---- extends: a DBC variant restates only its mapping -------------------------------


def test_variant_configs_inherit_everything_but_the_mapping():
    rigs = ROOT / "rigs"
    base_e = load_emulator_config(rigs / "fine_stage" / "emulator.toml")
    variant_e = load_emulator_config(rigs / "fine_stage_variant" / "emulator.toml")
    assert variant_e.plant == base_e.plant
    assert [d.limit for d in variant_e.drives] == [d.limit for d in base_e.drives]
    assert variant_e.drives[0].command_message == "AxisX1_Cmd" != base_e.drives[0].command_message
    base_c = load_controller_config(rigs / "fine_stage" / "controller.toml")
    variant_c = load_controller_config(rigs / "fine_stage_variant" / "controller.toml")
    assert variant_c.timing == base_c.timing and variant_c.scenario == base_c.scenario
    assert variant_c.sync_message == "StageSync" and base_c.sync_message == "SYNC"


def test_extends_merges_tables_and_resolves_paths_where_they_are_written(tmp_path):
    (tmp_path / "base").mkdir()
    (tmp_path / "base" / "a.toml").write_text('dbc = "x.dbc"\n[timing]\nperiod_s = 0.001\nsubsteps = 10\n')
    (tmp_path / "b.toml").write_text('extends = "base/a.toml"\n[timing]\nperiod_s = 0.002\n')
    merged = load_toml(tmp_path / "b.toml").values
    assert merged["timing"] == {"period_s": 0.002, "substeps": 10}
    assert merged["dbc"] == str(tmp_path / "base" / "x.dbc")
    assert "extends" not in merged


def test_extends_cycle_is_one_line_error(tmp_path):
    (tmp_path / "a.toml").write_text('extends = "b.toml"\n')
    (tmp_path / "b.toml").write_text('extends = "a.toml"\n')
    with pytest.raises(ConfigError) as error:
        load_toml(tmp_path / "a.toml")
    assert "extends itself" in str(error.value) and "\n" not in str(error.value)


def test_the_daemon_refuses_a_job_parameter_its_job_does_not_take(rig: Path) -> None:
    from controller import daemon
    from controller.rigs import RIGS

    replace(rig / "controller.toml", r'^duration = "StepDuration".*$', 'duration = "StepDuration"\nspeed = "StepDuration"')
    parser, rig_flags = daemon.build_parser()
    args = parser.parse_args(["--config", str(rig / "controller.toml")])
    with pytest.raises(ConfigError, match=r"\[supervision.jobs.step\] maps speed, which the job does not take"):
        daemon._load(RIGS["fine_stage"], args, rig_flags)
