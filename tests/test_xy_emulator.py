"""The XY table (paper 003) as emulated CAN nodes: the same service, drives and E2E as the fine
stage, with the friction axes behind them. Driven in lockstep frame by frame (see
test_emulator_service.py, whose harness this reuses), so positions are compared exactly."""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import can
import pytest

from canwire.config import ConfigError
from emulator.config import load_emulator_config
from emulator.rigs.xy_table.physics import AxisState, advance
from test_emulator_service import SW_FAULT, SW_OPERATION_ENABLED, Node, enable_all

RIG = Path(__file__).resolve().parent.parent / "rigs" / "xy_table"
EMCY_RPDO_TIMEOUT = 0x8250


@pytest.fixture(scope="module")
def xy_config():
    return load_emulator_config(RIG / "emulator.toml")


@pytest.fixture
def node(xy_config):
    node = Node(xy_config)
    yield node
    node.close()


def counts(answer, config, quantity: str) -> int:
    sensor = next(s for s in config.sensors if s.quantity == quantity)
    return round(answer.signals[sensor.message][sensor.signal] / 1e-6)


def test_encoders_report_the_friction_axes_exactly_in_counts(node, xy_config):
    """X gets 40 PWM# (above stiction), Y 20 (below it): X moves as the closed form says, Y not at all."""
    period = xy_config.period_s
    enable_all(node)
    first = node.service.sync_count
    commands = {"x_drive": 40.0, "y_drive": 20.0}
    for _ in range(300):
        node.command_all(0x0F, commands)
        node.sync()
    # A command sent after SYNC k applies one period later (lockstep delay), i.e. at SYNC k + 1.
    x = AxisState()
    for k, answer in enumerate(node.answers[first:], start=1):
        x = advance(xy_config.plant.axes["x"], x, 40.0, period) if k > 1 else x
        assert counts(answer, xy_config, "x_m") == round(x.position_m / 1e-6), k
        assert counts(answer, xy_config, "y_m") == 0, k  # held by stiction, not one count of creep
        truth = next(t for t in xy_config.truth if t.quantity == "x_m")
        assert answer.signals[truth.message][truth.signal] == pytest.approx(x.position_m, abs=1e-10)
    assert counts(node.answers[-1], xy_config, "x_m") > 500  # it really travelled (0.5 mm)


def test_y_breaks_away_at_its_stiction_level_and_stops_below_coulomb(node, xy_config):
    enable_all(node)
    y_levels = xy_config.plant.axes["y"].friction
    positions = []
    for setpoint, cycles in ((y_levels.stiction_positive - 1, 50), (y_levels.stiction_positive, 200),
                             (y_levels.coulomb_positive - 1, 300)):
        for _ in range(cycles):
            node.command_all(0x0F, {"x_drive": 0.0, "y_drive": setpoint})
            positions.append(counts(node.sync(), xy_config, "y_m"))
    assert set(positions[:51]) == {0}  # one below stiction: no motion
    assert positions[250] > 100  # at stiction: breaks away and slides
    assert positions[-1] == positions[-100] > positions[250]  # below Coulomb: comes to rest and stays


def test_the_command_watchdog_faults_both_drives_and_the_table_stops(node, xy_config):
    enable_all(node)
    for _ in range(100):
        node.command_all(0x0F, {"x_drive": 60.0, "y_drive": -60.0})
        node.sync()
    emergencies, cycles = [], 0
    while len(emergencies) < 2 and cycles < 100:  # commands stop here
        answer = node.sync()
        emergencies += answer.emcy
        cycles += 1
    watchdog = max(d.watchdog_cycles for d in xy_config.drives)
    assert sorted(e[0] for e in emergencies) == ["x_drive", "y_drive"]
    assert all(code == EMCY_RPDO_TIMEOUT for _, code, _ in emergencies)
    assert watchdog - 1 <= cycles <= watchdog + 2
    for _ in range(200):  # zero output: friction brings both axes to rest
        answer = node.sync()
    for d in xy_config.drives:
        assert answer.statusword(d) == SW_FAULT and answer.actual(d) == 0.0
    rest = (counts(answer, xy_config, "x_m"), counts(answer, xy_config, "y_m"))
    assert (counts(node.sync(), xy_config, "x_m"), counts(node.answers[-1], xy_config, "y_m")) == rest


def test_a_command_with_a_bad_crc_is_counted_and_never_moves_the_table(node, xy_config):
    answer = enable_all(node)
    assert all(answer.statusword(d) == SW_OPERATION_ENABLED for d in xy_config.drives)
    for _ in range(20):
        node.command_all(0x0F, {"x_drive": 0.0, "y_drive": 0.0})
        node.sync()
    good = node.command_frame("x_drive", 0x0F, 200.0)
    bad = can.Message(arbitration_id=good.arbitration_id, data=bytes([*good.data[:-1], good.data[-1] ^ 0xFF]),
                      is_extended_id=False)
    for _ in range(20):
        node.hand(bad)
        node.hand(node.command_frame("y_drive", 0x0F, 0.0))
        answer = node.sync()
    assert node.service.codec.stats.errors["bad_crc"] == 20
    assert counts(answer, xy_config, "x_m") == 0


@pytest.mark.parametrize(
    "pattern, replacement, expected",
    [
        (r'^rig = "xy_table"', 'rig = "lathe"', "rig"),
        (r'plant_input = "u_x"', 'plant_input = "f_x1"', "drives.x_drive.plant_input"),
        (r'quantity = "y_m"', 'quantity = "theta_y"', "sensors.y_encoder.quantity"),
        (r"^limit = 255.0  ", "limit = 300.0  ", "cannot carry the limit 300"),
    ],
)
def test_a_bad_xy_config_fails_with_one_line_naming_the_problem(tmp_path, pattern, replacement, expected):
    rig = tmp_path / "rigs" / "xy_table"
    shutil.copytree(RIG, rig)
    (tmp_path / "dbc").mkdir()
    shutil.copy(RIG.parent.parent / "dbc" / "xy_table.dbc", tmp_path / "dbc")
    text = (rig / "emulator.toml").read_text()
    changed = re.sub(pattern, replacement, text, count=1, flags=re.M)
    assert changed != text
    (rig / "emulator.toml").write_text(changed)
    with pytest.raises(ConfigError) as error:
        load_emulator_config(rig / "emulator.toml")
    assert expected in str(error.value) and "\n" not in str(error.value)


def test_a_bad_xy_plant_file_names_the_file(tmp_path):
    rig = tmp_path / "xy_table"
    shutil.copytree(RIG, rig)
    (rig / "emulator.toml").write_text((rig / "emulator.toml").read_text().replace("../../dbc", str(RIG.parent.parent / "dbc")))
    (rig / "plant.toml").write_text((rig / "plant.toml").read_text().replace("coulomb_positive = 20.0", "coulomb_positive = 40.0"))
    with pytest.raises(ConfigError, match=r"plant\.toml: .*stiction level is below its Coulomb level"):
        load_emulator_config(rig / "emulator.toml")
