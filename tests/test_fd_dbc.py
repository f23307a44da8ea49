"""The CAN FD DBCs are their classic twins with some messages made FD frames, nothing else.

`scripts/fd-dbc` wrote them; a hand edit of one twin and not the other would make the two
wire contracts drift apart, which this catches."""

from __future__ import annotations

from pathlib import Path

import pytest

from canwire.codec import bitrate_switches, load_dbc

DBC = Path(__file__).resolve().parent.parent / "dbc"
TWINS = sorted(DBC.glob("*_fd.dbc"))
CLASSIC_ONLY = ("NMT", "SYNC", "EMCY", "Emcy", "Heartbeat", "Hb", "Job", "Host", "Sync")  # name parts of non-PDOs


def _layout(message) -> tuple:
    return (message.frame_id, message.is_extended_frame, message.length, message.senders,
            [(s.name, s.start, s.length, s.byte_order, s.is_signed, s.scale, s.offset, s.minimum, s.maximum)
             for s in message.signals])


def test_every_rig_that_needs_it_has_an_fd_twin():
    assert {path.name for path in TWINS} == {
        "fine_stage_fd.dbc", "fine_stage_variant_fd.dbc", "backlash_pair_fd.dbc", "backlash_pair_variant_fd.dbc",
        "dual_stage_fd.dbc", "dual_stage_variant_fd.dbc"}


@pytest.mark.parametrize("fd_path", TWINS, ids=lambda p: p.name)
def test_an_fd_twin_carries_its_classic_dbc_s_messages_unchanged(fd_path: Path):
    fd, classic = load_dbc(str(fd_path)), load_dbc(str(DBC / fd_path.name.replace("_fd.dbc", ".dbc")))
    assert [m.name for m in fd.messages] == [m.name for m in classic.messages]
    for fd_message in fd.messages:
        assert _layout(fd_message) == _layout(classic.get_message_by_name(fd_message.name)), fd_message.name
        assert not classic.get_message_by_name(fd_message.name).is_fd
        non_pdo = any(part in fd_message.name for part in CLASSIC_ONLY)
        assert fd_message.is_fd == (not non_pdo), fd_message.name  # the PDOs and evaluation frames only
        if fd_message.is_fd:
            assert bitrate_switches(fd_message)


def _signal_scaling(signal) -> tuple:
    return (signal.length, signal.byte_order, signal.is_signed, signal.scale, signal.offset, signal.minimum, signal.maximum)


def test_the_per_node_dbc_is_its_fd_twin_with_each_encoder_in_its_drive_s_frame(tmp_path):
    """backlash_pair_fd_per_node.dbc: what scripts/per-node-dbc writes from backlash_pair_fd.dbc
    (rerun here), each drive's feedback frame carrying its encoder's Position with the encoder
    frame's scaling, a 12-byte FD frame, and every other message as it was."""
    import subprocess
    import sys

    per_node, fd = DBC / "backlash_pair_fd_per_node.dbc", DBC / "backlash_pair_fd.dbc"
    rewritten = tmp_path / "per_node.dbc"
    pairs = [f"{p}_Feedback:{p}_Position" for p in ("M", "S1", "S2")]
    subprocess.run([sys.executable, str(DBC.parent / "scripts" / "per-node-dbc"), str(fd), str(rewritten), *pairs], check=True)
    assert rewritten.read_text() == per_node.read_text()
    merged, twin = load_dbc(str(per_node)), load_dbc(str(fd))
    gone = {f"{p}_Position" for p in ("M", "S1", "S2")}
    assert [m.name for m in merged.messages] == [m.name for m in twin.messages if m.name not in gone]
    for message in merged.messages:
        original = twin.get_message_by_name(message.name)
        if not message.name.endswith("_Feedback"):
            assert _layout(message) == _layout(original), message.name
            continue
        encoder = twin.get_message_by_name(message.name.replace("_Feedback", "_Position")).get_signal_by_name("Position")
        assert message.is_fd and bitrate_switches(message) and message.length == 12
        assert _signal_scaling(message.get_signal_by_name("Position")) == _signal_scaling(encoder)
        for signal in original.signals:  # the drive's own signals where they were, counter and CRC after the encoder
            assert _signal_scaling(message.get_signal_by_name(signal.name)) == _signal_scaling(signal)
