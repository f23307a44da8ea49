"""The modelled CAN bus (canwire/bustiming.py, emulator/bus_model.py): arbitration, frame
durations on the wire, the start-time budget, and lockstep commands that take effect when the
modelled bus has carried them, later on a slower bus."""

from __future__ import annotations

import subprocess
import time
import sys
from pathlib import Path

import can
import pytest

from canwire.bustiming import BusSpec, BusTimeline, arbitration_key
from canwire.config import ConfigError
from canwire.wiretime import FrameBits, classic_frame_bits, fd_frame_bits
from emulator.bus_model import Budget, CycleFrame, LockstepBus, RealtimeBus, cycle_budget
from emulator.config import load_emulator_config
from emulator.service import EmulatorService, Pacing
from test_emulator_service import Node

ROOT = Path(__file__).resolve().parent.parent
ONE_MBIT = BusSpec(1_000_000)


def frame(arbitration_id: int, data: bytes = bytes(6), extended: bool = False, fd: bool = False) -> can.Message:
    return can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=extended, is_fd=fd, bitrate_switch=fd)


def classic_s(f: can.Message) -> float:
    return classic_frame_bits(f.arbitration_id, bytes(f.data), f.is_extended_id) / 1e6


# ---- arbitration and time on the wire --------------------------------------------------------


def test_frames_waiting_together_go_lowest_identifier_first_back_to_back():
    timeline = BusTimeline(ONE_MBIT)
    frames = {name: frame(arbitration_id) for name, arbitration_id in (("c", 0x203), ("a", 0x181), ("b", 0x182))}
    for name, f in frames.items():
        timeline.queue(name, f, 0.0)
    sent = timeline.commit_until(1.0)
    assert [t.key for t in sent] == ["a", "b", "c"]
    assert sent[0].start_s == 0.0
    for before, after in zip(sent, sent[1:]):
        assert after.start_s == before.end_s  # the intermission is in a frame's bits
    assert [t.end_s - t.start_s for t in sent] == pytest.approx([classic_s(frames[k]) for k in "abc"])


def test_a_frame_on_the_wire_is_never_interrupted_and_a_later_one_of_higher_priority_goes_next():
    timeline = BusTimeline(ONE_MBIT)
    timeline.queue("long, low priority", frame(0x700, bytes(8)), 0.0)
    timeline.queue("waiting", frame(0x300), 10e-6)  # both released while the first is on the wire
    timeline.queue("late, urgent", frame(0x080), 50e-6)
    sent = timeline.commit_until(1.0)
    assert [t.key for t in sent] == ["long, low priority", "late, urgent", "waiting"]
    assert sent[1].start_s == sent[0].end_s > 50e-6
    assert sent[1].latency_s == pytest.approx(sent[1].end_s - 50e-6)


def test_commit_until_stops_where_a_frame_not_yet_known_could_still_win():
    timeline = BusTimeline(ONE_MBIT)
    timeline.queue("early", frame(0x300), 0.0)
    timeline.queue("later", frame(0x301), 500e-6)
    assert [t.key for t in timeline.commit_until(400e-6)] == ["early"]
    assert timeline.pending == 1
    timeline.queue("urgent", frame(0x080), 450e-6)
    assert [t.key for t in timeline.commit_until(1.0)] == ["urgent", "later"]


def test_a_standard_frame_wins_over_an_extended_one_of_the_same_base_identifier():
    assert arbitration_key(0x123, False) < arbitration_key(0x123 << 18, True) < arbitration_key(0x124, False)
    assert arbitration_key(0x123 << 18, True) < arbitration_key((0x123 << 18) | 1, True)


def test_a_node_s_newer_frame_replaces_its_waiting_one_which_is_lost():
    timeline = BusTimeline(ONE_MBIT)
    timeline.queue("on the wire", frame(0x100, bytes(8)), 0.0)
    timeline.commit_next()
    assert timeline.queue("old", frame(0x201), 10e-6) is None
    assert timeline.queue("new", frame(0x201), 20e-6) == "old"
    assert [t.key for t in timeline.commit_until(1.0)] == ["new"]


def test_an_fd_frame_s_data_phase_goes_at_the_data_bitrate():
    fd = BusSpec(1_000_000, 5_000_000)
    f = frame(0x181, bytes(range(6)), fd=True)
    bits = fd_frame_bits(0x181, bytes(range(6)))
    assert fd.duration_s(fd.frame_bits(f)) == pytest.approx(bits.nominal / 1e6 + bits.data / 5e6)
    with pytest.raises(ValueError, match="CAN FD frame on a classic CAN bus"):
        ONE_MBIT.frame_bits(f)


def test_worst_case_stuffing_is_the_bound_for_the_frame_s_shape():
    worst = BusSpec(1_000_000, exact_stuffing=False)
    assert worst.frame_bits(frame(0x181, bytes.fromhex("55aa55aa55aa"))) == FrameBits(55 + 60)


# ---- the start-time budget -------------------------------------------------------------------


def fine_stage_frames(fd: bool) -> list[CycleFrame]:
    """SYNC, three commands, three drive answers and two sensor answers, every SYNC."""
    shapes = [("SYNC", 2, False, "controller")] + [(f"cmd{i}", 6, fd, "controller") for i in range(3)]
    shapes += [(f"answer{i}", 6, fd, "emulator") for i in range(5)]
    return [CycleFrame(name, length, False, is_fd, is_fd, 1, sender) for name, length, is_fd, sender in shapes]


def test_the_fine_stage_s_frame_set_fits_1_khz_on_can_fd_but_not_on_classic_can():
    """Worst case: SYNC 75 bits, each 6-byte frame 115, so 995 us of frames plus 200 us of compute
    need 1.195 ms: classic CAN at 1 Mbit/s carries the loop at 836 Hz at most."""
    classic = cycle_budget(ONE_MBIT, 1e-3, 200e-6, fine_stage_frames(fd=False))
    assert classic.busiest_cycle_s == pytest.approx(1195e-6)
    assert classic.load == pytest.approx(0.995)
    assert not classic.fits and classic.fastest_period_s() == pytest.approx(1.195e-3)
    fd = cycle_budget(BusSpec(1_000_000, 5_000_000), 1e-3, 200e-6, fine_stage_frames(fd=True))
    assert fd.fits and fd.busiest_cycle_s < 0.7e-3


def test_slower_transmission_types_load_the_bus_on_average_and_all_come_in_the_busiest_cycle():
    every_8th = [CycleFrame("status", 8, False, False, False, 8, "emulator")]
    heartbeat = [CycleFrame("heartbeat", 3, False, False, False, 100, "emulator", pdo=False)]
    budget = cycle_budget(ONE_MBIT, 1e-3, 0.0, fine_stage_frames(fd=False)[:1] + every_8th + heartbeat)
    assert budget.load == pytest.approx((75 + 135 / 8 + 85 / 100) / 1000)
    # The SYNC that is every transmission type's brings the status too; the heartbeat, of the
    # lowest priority, waits for an idle bus: in the load, not in the cycle's span.
    assert budget.busiest_cycle_s == pytest.approx((75 + 135) * 1e-6)


# ---- lockstep: a command takes effect when the modelled bus has carried it -------------------


def rig_on_bus(tmp_path: Path, bus: str, dbc: str = "fine_stage.dbc") -> Path:
    """The fine-stage emulator config with another [bus] and DBC, paths made absolute."""
    text = (ROOT / "rigs" / "fine_stage" / "emulator.toml").read_text()
    head, rest = text.split("\n[bus]", 1)
    rest = rest[rest.index("\n[sync]"):]
    text = f"{head}\n[bus]\n{bus}\n{rest}"
    text = text.replace('dbc = "../../dbc/fine_stage_fd.dbc"', f'dbc = "{ROOT / "dbc" / dbc}"')
    text = text.replace('plant = "plant.toml"', f'plant = "{ROOT / "rigs" / "fine_stage" / "plant.toml"}"')
    path = tmp_path / "emulator.toml"
    path.write_text(text)
    return path


def step_run(config_path: Path) -> tuple[list[float], dict]:
    """Enable, then step the theta_y drive's torque at SYNC 15: theta_y's truth per SYNC, and the
    emulator's report (where the drives are, and the modelled bus)."""
    config = load_emulator_config(config_path)
    node = Node(config)
    try:
        for controlword in (0x06, 0x07, 0x0F):  # three SYNCs each: on a slow bus a command lags
            for _ in range(3):
                node.command_all(controlword)
                node.sync()
        truth = next(t for t in config.truth if t.quantity == "theta_y")
        setpoints = {"vcm_x1": 0.0, "vcm_x2": 0.0, "theta_y": 0.0}
        thetas = []
        for cycle in range(10, 35):
            if cycle == 15:
                setpoints = {"vcm_x1": 0.0, "vcm_x2": 0.0, "theta_y": 0.05}
            node.command_all(0x0F, setpoints)
            thetas.append(node.sync().signals[truth.message][truth.signal])
        return thetas, node.service.report()
    finally:
        node.close()


ENABLED = {name: "OPERATION_ENABLED" for name in ("vcm_x1", "vcm_x2", "theta_y")}


def test_on_a_slower_bus_commands_take_effect_later_and_the_step_response_changes(tmp_path):
    fd_thetas, fd_report = step_run(ROOT / "rigs" / "fine_stage" / "emulator.toml")
    fd_bus = fd_report["bus_model"]
    assert fd_report["drive_states"] == ENABLED
    assert fd_bus["command_effect_after_periods"].keys() == {1} and fd_bus["commands_late"] == 0

    # Classic CAN at 1 Mbit/s (allowed to run over budget): the last commands of a cycle (theta_y's,
    # and x2's once the previous one holds SYNC back) end after the next SYNC and take effect a
    # period later; the first one, x1's, still makes it.
    (tmp_path / "1m").mkdir()
    classic_thetas, classic_report = step_run(rig_on_bus(tmp_path / "1m", 'bitrate = 1000000\noverload = "run"'))
    classic_bus = classic_report["bus_model"]
    assert classic_report["drive_states"] == ENABLED and classic_bus["frames_lost"] == {}
    assert classic_bus["command_effect_after_periods"].get(1, 0) > 0
    assert classic_bus["command_effect_after_periods"].get(2, 0) > 0
    assert {late["message"] for late in classic_bus["first_late_commands"]} <= {"THY_Command", "VCM2_Command"}
    assert set(classic_bus["latency_us"]) >= {"THY_Command", "VCM1_Command"}
    assert classic_bus["latency_us"]["THY_Command"]["p50"] > classic_bus["latency_us"]["VCM1_Command"]["p50"]
    # The step shows in theta_y one SYNC later than on CAN FD, and the response differs from then on.
    first_fd = next(i for i, theta in enumerate(fd_thetas) if theta != 0.0)
    first_classic = next(i for i, theta in enumerate(classic_thetas) if theta != 0.0)
    assert first_classic == first_fd + 1

    # At 500 kbit/s the frame set needs more than the period: the bus saturates, the commands of
    # lowest priority never get the wire (each is replaced by the next: lost), the highest one's
    # come periods late, and the drives that lose their commands never get enabled.
    (tmp_path / "500k").mkdir()
    _, slow_report = step_run(rig_on_bus(tmp_path / "500k", 'bitrate = 500000\noverload = "run"'))
    slow_bus = slow_report["bus_model"]
    assert slow_bus["frames_lost"].keys() >= {"THY_Command", "VCM2_Command"}
    assert max(slow_bus["command_effect_after_periods"]) > max(classic_bus["command_effect_after_periods"])
    assert slow_bus["load_percent_per_cycle"]["p50"] > 90.0
    assert slow_report["drive_states"]["theta_y"] != "OPERATION_ENABLED"


def test_a_frame_set_that_does_not_fit_is_refused_at_start_with_its_figures(tmp_path):
    with pytest.raises(ConfigError) as refused:
        load_emulator_config(rig_on_bus(tmp_path, "bitrate = 1000000"))
    message = str(refused.value)
    for words in ("bus.bitrate", "does not fit", "classic CAN 1 Mbit/s", "1195 us", "fastest period it fits is 1.2 ms", "busiest cycle"):
        assert words in message, message


def test_a_lockstep_run_on_the_modelled_bus_is_the_same_on_a_rerun():
    (first_thetas, first), (second_thetas, second) = (step_run(ROOT / "rigs" / "fine_stage" / "emulator.toml")
                                                      for _ in range(2))
    assert first_thetas == second_thetas and first["bus_model"] == second["bus_model"]


def test_the_commands_go_out_the_compute_time_after_the_last_awaited_answer_and_apply_at_the_next_sync():
    fd = BusSpec(1_000_000, 5_000_000)
    bus = LockstepBus(fd, 1e-3, 200e-6)
    sync, answers = frame(0x080, bytes(2)), [frame(0x181, fd=True), frame(0x182, fd=True)]
    command = frame(0x201, fd=True)
    assert bus.on_sync(sync, 1e-3) == (True, [])
    bus.on_answers([("a", answers[0]), ("b", answers[1])], others=[("truth", frame(0x3F0, fd=True))])
    bus.on_command("cmd", command, "the command")
    on_the_wire, applied = bus.on_sync(sync, 2e-3)
    assert on_the_wire and applied == [(pytest.approx(2e-3), "the command")]

    def wire(f: can.Message) -> float:
        return fd.duration_s(fd.frame_bits(f))

    answers_end = 1e-3 + wire(sync) + wire(answers[0]) + wire(answers[1])
    # Released at answers_end + 200 us, the command found the truth frame on the wire (it went
    # out at answers_end and lasts less than 200 us), so it went at once: latency = its duration.
    assert wire(frame(0x3F0, fd=True)) < 200e-6
    latency = bus.report()["latency_us"]
    assert latency["cmd"]["max"] == round(wire(command) * 1e6)
    assert latency["b"]["max"] == round((answers_end - 1e-3 - wire(sync)) * 1e6)


def test_canrig_bus_shows_which_bus_carries_each_rig_at_its_rate():
    done = subprocess.run([str(Path(sys.executable).parent / "canrig"), "bus"], capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0, done.stderr
    rows = {tuple(cell.strip() for cell in line.strip("|").split("|")[:2]): line
            for line in done.stdout.splitlines()[2:]}
    assert len(rows) == 4 * 6  # four rigs, six buses
    assert "not its rate" in rows["fine_stage at 1000 Hz", "classic CAN 1 Mbit/s"]
    fd_row = rows["fine_stage at 1000 Hz", "CAN FD 1 Mbit/s / 5 Mbit/s"]
    assert "not its rate" not in fd_row and fd_row.rstrip().endswith("| yes |")
    for rig in ("fine_stage", "xy_table", "backlash_pair", "dual_stage"):  # each rig's own bus carries it
        declared = [line for (name, _), line in rows.items() if name.startswith(rig) and line.endswith("| yes |")]
        assert len(declared) == 1 and "not its rate" not in declared[0], rig


def test_canrig_bus_says_a_one_frame_per_node_set_needs_can_fd_and_how_much_it_saves():
    done = subprocess.run([str(Path(sys.executable).parent / "canrig"), "bus", "--config",
                           str(ROOT / "rigs" / "backlash_pair" / "emulator_per_node.toml")], capture_output=True,
                          text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    rows = [line for line in done.stdout.splitlines()[2:]]
    assert sum("none: its 12-byte frames need CAN FD" in row for row in rows) == 3  # the three classic buses
    declared = [row for row in rows if row.rstrip().endswith("| yes |")]
    assert len(declared) == 1 and "42.4 %" in declared[0] and "622 us" in declared[0]  # against 54.4 % / 741 us


def test_realtime_places_the_frames_where_the_emulator_met_them_and_reports_the_same_figures():
    bus = RealtimeBus(BusSpec(1_000_000, 5_000_000), 1e-3)
    sync, answer, command = frame(0x080, bytes(2)), frame(0x181, fd=True), frame(0x201, fd=True)
    for k in range(1, 4):
        t = k * 1e-3
        bus.note("SYNC", sync, t)
        bus.note("answer", answer, t + 20e-6)  # sent while SYNC is still on the wire: it waits
        bus.note("command", command, t + 400e-6)
    assert bus.backlog == 9
    bus.catch_up(at_most=4)
    assert bus.backlog == 5
    report = bus.report()
    assert bus.backlog == 0 and report["bus"] == "CAN FD 1 Mbit/s / 5 Mbit/s"
    fd = BusSpec(1_000_000, 5_000_000)
    assert report["latency_us"]["SYNC"]["max"] == round(fd.wire_s(sync) * 1e6)
    assert report["latency_us"]["answer"]["max"] == round((fd.wire_s(sync) - 20e-6 + fd.wire_s(answer)) * 1e6)
    assert report["latency_us"]["command"]["count"] == 3 and report["frames_lost"] == {}
    assert "command_effect_after_periods" not in report  # a realtime command acts on arrival


def test_a_realtime_emulator_reports_the_machine_s_bus_as_it_met_the_frames():
    """The service in realtime on a fake clock: SYNC, then the commands 300 us later, each cycle."""
    config = load_emulator_config(ROOT / "rigs" / "fine_stage" / "emulator.toml")
    now = [100.0]
    node = Node(config)  # for its codec and virtual bus; the service below is a realtime one
    service = EmulatorService(config, node.bus, Pacing.REALTIME, clock=lambda: now[0])
    try:
        for _ in range(20):
            now[0] += 1e-3
            service.handle(node.sync_frame())
            now[0] += 300e-6
            for d in config.drives:
                service.handle(node.command_frame(d.name, 0x0F, 0.0))
            now[0] -= 300e-6
        model = service.report()["bus_model"]
    finally:
        node.close()
    assert model["bus"] == "CAN FD 1 Mbit/s / 5 Mbit/s"
    assert {"SYNC", "VCM1_Command", "XSENS_Position", "THY_Feedback"} <= set(model["latency_us"])
    assert "TRUTH_Xm" not in model["latency_us"]  # the evaluation frames are not the machine's
    assert model["latency_us"]["SYNC"]["count"] == 20 and model["frames_lost"] == {}


def test_with_wire_timing_a_realtime_emulator_sends_each_answer_at_its_modelled_end():
    """Realtime with --wire-timing: the answers leave in arbitration order, each no earlier than
    its modelled end after the SYNC's arrival (a lower bound: a slower machine can only make
    them later)."""
    config = load_emulator_config(ROOT / "rigs" / "fine_stage" / "emulator.toml")
    node = Node(config)
    service = EmulatorService(config, node.bus, Pacing.REALTIME, wire_timing=True)
    try:
        before = time.time()  # the virtual bus stamps frames with time.time(); before the SYNC's arrival
        service.handle(node.sync_frame())
        frames = node.drain().frames
    finally:
        node.close()
    truth = {node.codec.message(t.message).frame_id for t in config.truth}
    machine = [f for f in frames if f.arbitration_id not in truth]
    assert [f.arbitration_id for f in machine] == sorted(f.arbitration_id for f in machine)
    assert len(machine) == 5 and frames[-len(truth):] == [f for f in frames if f.arbitration_id in truth]
    wire = [config.bus.wire_s(f) for f in machine]
    for i, f in enumerate(machine):  # each no earlier than its end (1 us: the two clocks' reads)
        assert f.timestamp - before >= sum(wire[:i + 1]) - 1e-6, i


def test_where_the_budget_guarantees_the_next_sync_the_model_deferred_reports_what_it_reports_online(monkeypatch):
    """The fine stage on CAN FD: its budget guarantees every command the next SYNC, so the
    emulator applies them so at once and plays the model out after its answers. Forced online,
    the same run gives the same trace and the same bus figures."""
    deferred_thetas, deferred = step_run(ROOT / "rigs" / "fine_stage" / "emulator.toml")
    monkeypatch.setattr(Budget, "guarantees_next_sync", property(lambda self: False))
    online_thetas, online = step_run(ROOT / "rigs" / "fine_stage" / "emulator.toml")
    assert deferred["bus_model"].pop("deferred") and not online["bus_model"].pop("deferred")
    assert deferred_thetas == online_thetas and deferred["bus_model"] == online["bus_model"]
    assert deferred["bus_model"]["guarantee_broken"] == 0


def test_a_deferred_model_that_finds_a_command_later_than_promised_says_so(caplog):
    slow = BusSpec(125_000)  # SYNC, two answers, 200 us and a command: past the next SYNC at 125 kbit/s
    bus = LockstepBus(slow, 1e-3, 200e-6, deferred=True)
    bus.on_sync(frame(0x080, bytes(2)), 1e-3)
    bus.on_answers([("a", frame(0x181)), ("b", frame(0x182))])
    bus.on_command("cmd", frame(0x201), "the command")
    for t_sync in (2e-3, 3e-3, 4e-3, 5e-3):  # the command's frame ends after 4 ms
        assert bus.on_sync(frame(0x080, bytes(2)), t_sync) == (True, [])  # deferred: the caller applied it itself
    bus.catch_up()
    assert bus.guarantee_broken == 1
    assert "promised every command the next SYNC, but cmd of the SYNC at 0.001000 s" in caplog.text
