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
