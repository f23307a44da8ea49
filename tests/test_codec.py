"""BusCodec against the DBC: exact wire bytes, E2E counter and CRC, and every bad-frame kind.

The expected bytes are worked out here from the DBC layout as read by hand (the tables
below), not from cantools' view of it, and the CRC from its definition: CRC-8 SAE J1850
over the frame with the CRC byte zeroed.
"""

from __future__ import annotations

from pathlib import Path
from typing import Mapping

import can
import cantools
import pytest

from canwire.busfault import FaultLimits
from canwire.codec import RESYNC_AFTER_REJECTS, BusCodec, Rx, RxError, load_dbc
from canwire.crc8 import crc8_sae_j1850

ROOT = Path(__file__).resolve().parent.parent
DBC_PATH = ROOT / "dbc" / "fine_stage.dbc"

COUNTER, CRC = "AliveCounter", "CRC"


@pytest.fixture(scope="module")
def db() -> cantools.database.can.Database:
    return load_dbc(str(DBC_PATH))


# ---- independent bit packing -----------------------------------------------------------


def _raw(value: float, factor: float, offset: float, length: int, signed: bool) -> int:
    raw = round((value - offset) / factor)
    lo, hi = (-(1 << (length - 1)), (1 << (length - 1)) - 1) if signed else (0, (1 << length) - 1)
    assert lo <= raw <= hi, "test value does not fit its signal"
    return raw & ((1 << length) - 1)


def pack_intel(length_bytes: int, fields: list[tuple[int, int, int]]) -> bytes:
    """fields: (start bit, length, raw unsigned); DBC @1 (Intel) numbering, LSB first."""
    out = bytearray(length_bytes)
    for start, length, raw in fields:
        for i in range(length):
            bit = start + i
            if (raw >> i) & 1:
                out[bit // 8] |= 1 << (bit % 8)
    return bytes(out)


def pack_motorola(length_bytes: int, fields: list[tuple[int, int, int]]) -> bytes:
    """fields: (start bit = MSB in DBC sawtooth numbering, length, raw unsigned); DBC @0."""
    out = bytearray(length_bytes)
    for start, length, raw in fields:
        pos = start
        for i in range(length - 1, -1, -1):
            if (raw >> i) & 1:
                out[pos // 8] |= 1 << (pos % 8)
            pos = (pos // 8 + 1) * 8 + 7 if pos % 8 == 0 else pos - 1
    return bytes(out)


def with_crc(payload: bytes, crc_byte: int) -> bytes:
    """The frame with its CRC byte set by definition: CRC over the frame, CRC byte zeroed."""
    zeroed = bytearray(payload)
    zeroed[crc_byte] = 0
    zeroed[crc_byte] = crc8_sae_j1850(bytes(zeroed))
    return bytes(zeroed)


# ---- the fine-stage DBC, read by hand ----------------------------------------------------
# name -> (frame id, length, {signal: (start, length, signed, factor)}, counter byte, CRC byte)

_CMD = lambda sp, f: {"Controlword": (0, 16, False, 1), sp: (16, 16, True, f), COUNTER: (32, 8, False, 1), CRC: (40, 8, False, 1)}  # noqa: E731
_FB = lambda act, f: {"Statusword": (0, 16, False, 1), act: (16, 16, True, f), COUNTER: (32, 8, False, 1), CRC: (40, 8, False, 1)}  # noqa: E731
_VAL32 = lambda sig, f: {sig: (0, 32, True, f), COUNTER: (32, 8, False, 1), CRC: (40, 8, False, 1)}  # noqa: E731
_EMCY = {"ErrorCode": (0, 16, False, 1), "ErrorRegister": (16, 8, False, 1), "ManufacturerError": (24, 40, False, 1)}
_HB = {"NmtState": (0, 8, False, 1), COUNTER: (8, 8, False, 1), CRC: (16, 8, False, 1)}

LAYOUT = {
    "NMT": (0x000, 2, {"NmtCommand": (0, 8, False, 1), "NmtNodeId": (8, 8, False, 1)}, None, None),
    "SYNC": (0x080, 2, {COUNTER: (0, 8, False, 1), CRC: (8, 8, False, 1)}, 0, 1),
    "VCM1_Command": (0x201, 6, _CMD("ForceSetpoint", 0.001), 4, 5),
    "VCM2_Command": (0x202, 6, _CMD("ForceSetpoint", 0.001), 4, 5),
    "THY_Command": (0x203, 6, _CMD("TorqueSetpoint", 0.0001), 4, 5),
    "VCM1_Feedback": (0x181, 6, _FB("ActualForce", 0.001), 4, 5),
    "VCM2_Feedback": (0x182, 6, _FB("ActualForce", 0.001), 4, 5),
    "THY_Feedback": (0x183, 6, _FB("ActualTorque", 0.0001), 4, 5),
    "XSENS_Position": (0x184, 6, _VAL32("Position", 1e-9), 4, 5),
    "THSENS_Angle": (0x185, 6, _VAL32("Angle", 1e-8), 4, 5),
    "VCM1_EMCY": (0x081, 8, _EMCY, None, None),
    "VCM2_EMCY": (0x082, 8, _EMCY, None, None),
    "THY_EMCY": (0x083, 8, _EMCY, None, None),
    "VCM1_Heartbeat": (0x701, 3, _HB, 1, 2),
    "VCM2_Heartbeat": (0x702, 3, _HB, 1, 2),
    "THY_Heartbeat": (0x703, 3, _HB, 1, 2),
    "XSENS_Heartbeat": (0x704, 3, _HB, 1, 2),
    "THSENS_Heartbeat": (0x705, 3, _HB, 1, 2),
    "TRUTH_Xm": (0x3F0, 6, _VAL32("XmTrue", 1e-10), 4, 5),
    "TRUTH_ThetaY": (0x3F1, 6, _VAL32("ThetaYTrue", 1e-10), 4, 5),
    "CTRL_JobStatus": (0x190, 8, {"State": (0, 8, False, 1), "Job": (8, 8, False, 1), "JobCounter": (16, 8, False, 1),
                                  "RequestCounter": (24, 8, False, 1), "ErrorCode": (32, 8, False, 1),
                                  "Progress": (40, 8, False, 1), COUNTER: (48, 8, False, 1), CRC: (56, 8, False, 1)}, 6, 7),
    "CTRL_Heartbeat": (0x710, 3, _HB, 1, 2),
}
MULTIPLEXED = {"CTRL_JobRequest"}  # by job code: its own table below

# (message, signals in SI units, expected bytes of the first frame (counter 0) with the CRC byte
# still zero; the CRC is filled in by definition in the test). Worked out by hand, LSB first.
ROUND_TRIP = [
    ("NMT", {"NmtCommand": 0x81, "NmtNodeId": 0}, "8100"),  # CiA 301: reset node, every node
    ("SYNC", {}, "0000"),
    ("VCM1_Command", {"Controlword": 0x000F, "ForceSetpoint": 12.345}, "0f0039300000"),  # 12345
    ("VCM2_Command", {"Controlword": 0x0006, "ForceSetpoint": -7.5}, "0600b4e20000"),  # -7500
    ("THY_Command", {"Controlword": 0x0007, "TorqueSetpoint": -2.5}, "0700589e0000"),  # -25000
    ("VCM1_Feedback", {"Statusword": 0x0637, "ActualForce": 19.999}, "37061f4e0000"),  # 19999
    ("VCM2_Feedback", {"Statusword": 0x0C37, "ActualForce": -0.001}, "370cffff0000"),  # -1
    ("THY_Feedback", {"Statusword": 0x0008, "ActualTorque": 1.2345}, "080039300000"),  # 12345
    ("XSENS_Position", {"Position": 1.234567e-3}, "87d612000000"),  # 1234567 nm
    ("THSENS_Angle", {"Angle": -5.0e-3}, "e05ef8ff0000"),  # -500000
    ("VCM1_EMCY", {"ErrorCode": 0x2310, "ErrorRegister": 0x03, "ManufacturerError": 0x0102030405}, "1023030504030201"),
    ("VCM2_EMCY", {"ErrorCode": 0x8611, "ErrorRegister": 0x80, "ManufacturerError": 0xFFFFFFFFFF}, "118680ffffffffff"),
    ("THY_EMCY", {"ErrorCode": 0x5530, "ErrorRegister": 0x11, "ManufacturerError": 0}, "3055110000000000"),
    ("VCM1_Heartbeat", {"NmtState": 5}, "050000"),
    ("VCM2_Heartbeat", {"NmtState": 127}, "7f0000"),
    ("THY_Heartbeat", {"NmtState": 4}, "040000"),
    ("XSENS_Heartbeat", {"NmtState": 127}, "7f0000"),
    ("THSENS_Heartbeat", {"NmtState": 5}, "050000"),
    ("TRUTH_Xm", {"XmTrue": -0.123456789}, "2efd69b60000"),  # -1234567890
    ("TRUTH_ThetaY", {"ThetaYTrue": 2.5e-6}, "a86100000000"),  # 25000
    # running (3), job step (1), its counter 7, request 8 answered busy (3), 42 %
    ("CTRL_JobStatus", {"State": 3, "Job": 1, "JobCounter": 7, "RequestCounter": 8, "ErrorCode": 3, "Progress": 42},
     "03010708032a0000"),
    ("CTRL_Heartbeat", {"NmtState": 5}, "050000"),
]

# The job request, multiplexed by its job code (byte 0): per job its parameters in bytes 1-5,
# the alive counter (the request counter) in byte 6, the CRC in byte 7. Read by hand, LSB first.
REQUESTS = [
    # step: amplitude 100 um = 1000 (0x03e8, 16 bit at bit 8), L_fx 0.051 m = 510 (0x1fe, 12 bit
    # at 24), decoupling 2 (4 bit at 36: byte 4's high nibble), duration 0.4 s = 4 (byte 5)
    ({"JobCode": 1, "StepAmplitude": 100e-6, "StepLfx": 0.051, "StepDecoupling": 2, "StepDuration": 0.4}, "01e803fe21040000"),
    # move: target -1 um = -1000 (24 bit two's complement 0xfffc18 at bit 8), duration 0.5 s = 5 (byte 5)
    ({"JobCode": 2, "MoveTarget": -1e-6, "MoveDuration": 0.5}, "0218fcff00050000"),
    # identify: L_fx -0.021 m = -210 (12 bit: 0xf2e), points 1 (bit 20), loop 2 (bit 24)
    ({"JobCode": 3, "IdentifyLfx": -0.021, "IdentifyPoints": 1, "IdentifyLoop": 2}, "032e1f0200000000"),
    ({"JobCode": 15}, "0f00000000000000"),  # reset: no parameters
]


@pytest.mark.parametrize("signals, hex_payload", REQUESTS, ids=[str(r[0]["JobCode"]) for r in REQUESTS])
def test_the_multiplexed_job_request_round_trips_with_its_counter_and_crc(db, signals: dict, hex_payload: str) -> None:
    name = "CTRL_JobRequest"
    tx = BusCodec(db, rx=[], tx=[name], counter_signal=COUNTER, crc_signal=CRC)
    rx = BusCodec(db, rx=[name], tx=[], counter_signal=COUNTER, crc_signal=CRC)
    for k in range(3):
        frame = tx.encode(name, signals)
        expected = bytearray.fromhex(hex_payload)
        expected[6] = k
        assert bytes(frame.data).hex() == with_crc(bytes(expected), 7).hex(), k
        assert (frame.arbitration_id, frame.dlc) == (0x210, 8)
        result = rx.decode(frame)
        assert isinstance(result, Rx) and result.signals.keys() == {**signals, COUNTER: 0, CRC: 0}.keys(), result
        for key, value in signals.items():
            assert result.signals[key] == pytest.approx(value), key


def test_a_request_with_a_job_code_without_a_layout_is_undecodable(db) -> None:
    rx = BusCodec(db, rx=["CTRL_JobRequest"], tx=[], counter_signal=COUNTER, crc_signal=CRC)
    frame = can.Message(arbitration_id=0x210, is_extended_id=False, data=with_crc(bytes.fromhex("0900000000000000"), 7))
    assert rx.decode(frame) is RxError.UNDECODABLE  # the daemon answers it with unknown_job


def expected_frame(name: str, signals: Mapping[str, float], counter: int) -> bytes:
    """Bytes of `name` from the hand-read layout and the CRC definition."""
    _, length, layout, _, crc_byte = LAYOUT[name]
    values = dict(signals)
    if crc_byte is not None:
        values.update({COUNTER: counter, CRC: 0})
    fields = []
    for sig, (start, bits, signed, factor) in layout.items():
        fields.append((start, bits, _raw(values[sig], factor, 0.0, bits, signed)))
    payload = pack_intel(length, fields)
    return payload if crc_byte is None else with_crc(payload, crc_byte)


def test_tables_cover_every_message_of_the_dbc(db) -> None:
    names = {m.name for m in db.messages} - MULTIPLEXED
    assert set(LAYOUT) == names
    assert [row[0] for row in ROUND_TRIP] == list(LAYOUT)
    for name, (frame_id, length, layout, _, _) in LAYOUT.items():
        message = db.get_message_by_name(name)
        assert (message.frame_id, message.length, message.is_extended_frame) == (frame_id, length, False)
        assert {s.name for s in message.signals} == set(layout)


@pytest.mark.parametrize("name, signals, hex_payload", ROUND_TRIP, ids=[r[0] for r in ROUND_TRIP])
def test_hand_hex_matches_the_layout(name: str, signals: dict, hex_payload: str) -> None:
    # Two independent readings of the DBC (hand hex and bit packer) must agree.
    _, _, _, _, crc_byte = LAYOUT[name]
    hand = bytes.fromhex(hex_payload)
    if crc_byte is not None:
        hand = with_crc(hand, crc_byte)
    assert expected_frame(name, signals, 0) == hand


@pytest.mark.parametrize("name, signals, hex_payload", ROUND_TRIP, ids=[r[0] for r in ROUND_TRIP])
def test_round_trip_every_message(db, name: str, signals: dict, hex_payload: str) -> None:
    frame_id, length, layout, counter_byte, crc_byte = LAYOUT[name]
    tx = BusCodec(db, rx=[], tx=[name], counter_signal=COUNTER, crc_signal=CRC)
    rx = BusCodec(db, rx=[name], tx=[], counter_signal=COUNTER, crc_signal=CRC)

    first = tx.encode(name, signals)
    expected_first = bytes.fromhex(hex_payload)
    if crc_byte is not None:
        expected_first = with_crc(expected_first, crc_byte)
    assert bytes(first.data).hex() == expected_first.hex()
    assert (first.arbitration_id, first.is_extended_id, first.is_remote_frame, first.dlc) == (frame_id, False, False, length)

    frames = [first] + [tx.encode(name, signals) for _ in range(299)]  # through the 255 -> 0 wrap
    for k, frame in enumerate(frames):
        data = bytes(frame.data)
        assert data.hex() == expected_frame(name, signals, k % 256).hex(), f"frame {k}"
        if crc_byte is not None:
            assert data[counter_byte] == k % 256
            zeroed = bytearray(data)
            zeroed[crc_byte] = 0
            assert data[crc_byte] == crc8_sae_j1850(bytes(zeroed))
        result = rx.decode(frame)
        assert isinstance(result, Rx), f"frame {k}: {result}"
        assert result.name == name
        for sig, value in signals.items():
            factor = layout[sig][3]
            assert abs(result.signals[sig] - value) <= factor / 2, sig
        if crc_byte is not None:
            assert result.signals[COUNTER] == k % 256
    assert tx.stats.tx[name] == 300
    assert rx.stats.rx[name] == 300
    assert sum(rx.stats.errors.values()) == 0


@pytest.mark.parametrize(
    "name, signals",
    [
        ("XSENS_Position", {"Position": 1234567}),
        ("XSENS_Position", {"Position": -10_000_000}),  # the DBC's -0.01 m in nm counts
        ("THSENS_Angle", {"Angle": -500000}),
        ("TRUTH_Xm", {"XmTrue": -2147483648}),
        ("VCM1_Command", {"Controlword": 0x0F, "ForceSetpoint": -29999}),
        ("VCM1_EMCY", {"ErrorCode": 0xFF00, "ErrorRegister": 1, "ManufacturerError": 0xFFFFFFFFFF}),
    ],
)
def test_raw_mode_round_trips_exactly(db, name: str, signals: dict) -> None:
    tx = BusCodec(db, rx=[], tx=[name], counter_signal=COUNTER, crc_signal=CRC)
    rx = BusCodec(db, rx=[name], tx=[], counter_signal=COUNTER, crc_signal=CRC)
    _, length, layout, _, crc_byte = LAYOUT[name]
    for k in range(3):
        frame = tx.encode(name, signals, raw=True)
        # Raw counts are the same bytes as the SI value counts * factor.
        si = {s: v * layout[s][3] for s, v in signals.items()}
        assert bytes(frame.data) == expected_frame(name, si, k)
        result = rx.decode(frame, raw=True)
        assert isinstance(result, Rx)
        for sig, value in signals.items():
            assert result.signals[sig] == value
            assert isinstance(result.signals[sig], int)


# ---- bad frames --------------------------------------------------------------------------

EMU_RX = ["SYNC", "VCM1_Command", "VCM2_Command", "THY_Command"]
EMU_TX = [
    "VCM1_Feedback", "VCM2_Feedback", "THY_Feedback", "XSENS_Position", "THSENS_Angle",
    "VCM1_EMCY", "VCM1_Heartbeat", "TRUTH_Xm",
]
CMD = "VCM1_Command"
CMD_VALUES = {"Controlword": 0x0F, "ForceSetpoint": 3.25}


class Link:
    """A controller-side sender and an emulator-side receiver of the fine-stage DBC."""

    def __init__(self, db):
        self.db = db
        self.tx = BusCodec(db, rx=[], tx=["SYNC", "VCM1_Command", "VCM2_Command", "THY_Command"], counter_signal=COUNTER, crc_signal=CRC)
        self.rx = BusCodec(db, rx=EMU_RX, tx=EMU_TX, counter_signal=COUNTER, crc_signal=CRC)
        self.last_counter = None

    def genuine(self, values: Mapping[str, float] = CMD_VALUES) -> can.Message:
        frame = self.tx.encode(CMD, values)
        self.last_counter = frame.data[4]
        return frame

    def deliver_genuine(self, values: Mapping[str, float] = CMD_VALUES) -> Rx:
        frame = self.genuine(values)
        result = self.accept(frame)
        assert all(abs(result.signals[k] - v) <= 0.0005 for k, v in values.items())
        return result

    def accept(self, frame: can.Message) -> Rx:
        before_rx, before_err = sum(self.rx.stats.rx.values()), sum(self.rx.stats.errors.values())
        result = self.rx.decode(frame)
        assert isinstance(result, Rx), f"genuine frame rejected: {result}"
        assert sum(self.rx.stats.rx.values()) == before_rx + 1
        assert sum(self.rx.stats.errors.values()) == before_err
        return result

    def reject(self, frame: can.Message, kind: RxError) -> None:
        before = dict(self.rx.stats.errors)
        before_rx = sum(self.rx.stats.rx.values())
        before_id = self.rx.stats.errors_by_id[hex(frame.arbitration_id)]
        result = self.rx.decode(frame)
        assert not isinstance(result, Rx)
        assert result is kind
        after = dict(self.rx.stats.errors)
        assert after.get(kind.value, 0) == before.get(kind.value, 0) + 1
        assert sum(after.values()) == sum(before.values()) + 1
        assert sum(self.rx.stats.rx.values()) == before_rx
        assert self.rx.stats.errors_by_id[hex(frame.arbitration_id)] == before_id + 1


def forge(db, name: str, values: Mapping[str, float], counter: int, raw: bool = False) -> can.Message:
    """A frame with any values, a chosen counter and a correct CRC: cantools strict=False."""
    message = db.get_message_by_name(name)
    _, _, _, _, crc_byte = LAYOUT[name]
    data = message.encode({**values, COUNTER: counter, CRC: 0}, scaling=not raw, strict=False)
    return can.Message(arbitration_id=message.frame_id, is_extended_id=False, data=with_crc(data, crc_byte))


def copy_frame(frame: can.Message, **changes) -> can.Message:
    fields = dict(
        arbitration_id=frame.arbitration_id,
        is_extended_id=frame.is_extended_id,
        data=bytes(frame.data),
        is_remote_frame=frame.is_remote_frame,
        is_error_frame=frame.is_error_frame,
        is_fd=frame.is_fd,
    )
    fields.update(changes)
    return can.Message(**fields)


@pytest.fixture
def link(db) -> Link:
    link = Link(db)
    for _ in range(5):
        link.deliver_genuine()
    return link


def test_unknown_id(link: Link) -> None:
    link.reject(can.Message(arbitration_id=0x7FF, is_extended_id=False, data=bytes(6)), RxError.UNKNOWN_ID)
    link.reject(can.Message(arbitration_id=0x1ABCDEF, is_extended_id=True, data=bytes(6)), RxError.UNKNOWN_ID)
    link.deliver_genuine()


def test_extended_flag_on_a_standard_id(link: Link) -> None:
    frame = link.genuine()
    link.reject(copy_frame(frame, is_extended_id=True), RxError.WRONG_FRAME_TYPE)
    link.accept(frame)  # the same frame with the right ID format is fine


def test_remote_error_and_fd_frames(link: Link) -> None:
    remote = can.Message(arbitration_id=0x201, is_extended_id=False, is_remote_frame=True, dlc=6)
    link.reject(remote, RxError.WRONG_FRAME_TYPE)
    frame = link.genuine()
    link.reject(copy_frame(frame, is_remote_frame=True), RxError.WRONG_FRAME_TYPE)
    link.reject(copy_frame(frame, is_fd=True), RxError.WRONG_FRAME_TYPE)
    link.reject(copy_frame(frame, is_error_frame=True), RxError.WRONG_FRAME_TYPE)
    link.accept(frame)


@pytest.mark.parametrize("length", [0, 1, 5, 7, 8])
def test_wrong_length(link: Link, length: int) -> None:
    frame = link.genuine()
    data = bytes(frame.data)
    bad = (data + bytes(8))[:length]
    link.reject(copy_frame(frame, data=bad), RxError.WRONG_LENGTH)
    link.accept(frame)


def test_every_single_bit_flip_is_a_bad_crc(link: Link) -> None:
    frame = link.genuine()
    data = bytes(frame.data)
    for bit in range(8 * len(data)):
        flipped = bytearray(data)
        flipped[bit // 8] ^= 1 << (bit % 8)
        link.reject(copy_frame(frame, data=bytes(flipped)), RxError.BAD_CRC)
    assert link.rx.stats.errors[RxError.BAD_CRC.value] == 48
    link.accept(frame)  # no corrupted frame moved the counter
    link.deliver_genuine()


def test_repeated_counter(link: Link) -> None:
    frame = link.genuine()
    link.accept(frame)
    link.reject(frame, RxError.REPEATED_COUNTER)  # a replay
    link.reject(forge(link.db, CMD, {"Controlword": 0x0F, "ForceSetpoint": -1.0}, link.last_counter), RxError.REPEATED_COUNTER)
    link.deliver_genuine()


def test_stale_counter(link: Link) -> None:
    stale = (link.last_counter - 2) % 256
    link.reject(forge(link.db, CMD, CMD_VALUES, stale), RxError.STALE_COUNTER)
    link.deliver_genuine()


def test_skipped_counter_is_rejected_and_followed(link: Link) -> None:
    for _ in range(3):
        link.genuine()  # lost on the bus
    link.reject(link.genuine(), RxError.SKIPPED_COUNTER)
    link.deliver_genuine()  # the receiver followed the sender
    link.deliver_genuine()


def test_out_of_range_value(link: Link, db) -> None:
    # 31 N and -31 N fit the 16-bit signal (+-32.767 N) but not the DBC's [-30, 30] N.
    with pytest.raises(cantools.database.EncodeError):
        link.tx.encode(CMD, {"Controlword": 0x0F, "ForceSetpoint": 31.0})
    link.deliver_genuine()
    next_counter = (link.last_counter + 1) % 256
    for raw_force in (31000, -31000, 32767, -32768):
        # the sequence's next counter and a correct CRC: only the range is wrong
        bad = forge(db, CMD, {"Controlword": 0x0F, "ForceSetpoint": raw_force}, next_counter, raw=True)
        link.reject(bad, RxError.OUT_OF_RANGE)
    link.deliver_genuine()  # rejected frames did not move the sequence: the sender's next one fits
    # Just inside the range is fine.
    link.genuine()
    link.accept(forge(db, CMD, {"Controlword": 0x0F, "ForceSetpoint": 30000}, link.last_counter, raw=True))
    link.deliver_genuine()


def test_a_refused_encode_uses_up_no_counter_value(link: Link) -> None:
    sent = link.last_counter
    for force in (30.5, -45.0):
        with pytest.raises(cantools.database.EncodeError):
            link.tx.encode(CMD, {"Controlword": 0x0F, "ForceSetpoint": force})
    frame = link.genuine()
    assert frame.data[4] == (sent + 1) % 256
    link.accept(frame)  # not SKIPPED_COUNTER: no frame was lost on the bus


def test_sender_restart_is_followed_after_resync_rejects(link: Link, db) -> None:
    assert RESYNC_AFTER_REJECTS >= 2  # else one stale frame could steal the sequence
    for _ in range(95):
        link.deliver_genuine()
    assert link.last_counter == 99
    restarted = Link(db)
    restarted.rx = link.rx
    for _ in range(RESYNC_AFTER_REJECTS):
        restarted.reject(restarted.genuine(), RxError.STALE_COUNTER)
    assert restarted.last_counter == RESYNC_AFTER_REJECTS - 1
    restarted.deliver_genuine()
    restarted.deliver_genuine()


def test_a_restarted_sender_is_no_bus_fault_by_default(db) -> None:
    """A restart costs its RESYNC_AFTER_REJECTS stale counters per message: the default
    limit takes them (a second producer keeps producing them)."""
    node = BusCodec(db, rx=EMU_RX, tx=EMU_TX, counter_signal=COUNTER, crc_signal=CRC, fault_limits=FaultLimits())
    sender = Link(db)
    for _ in range(100):
        node.decode(sender.genuine())
    restarted = Link(db)
    for _ in range(RESYNC_AFTER_REJECTS):
        assert node.decode(restarted.genuine()) is RxError.STALE_COUNTER
    assert isinstance(node.decode(restarted.genuine()), Rx)
    assert node.bus_fault is None
    for _ in range(RESYNC_AFTER_REJECTS + 1):  # and the old sender still there: a second producer
        node.decode(sender.genuine())
        node.decode(restarted.genuine())
    assert node.bus_fault is not None


def test_one_stale_injection_between_genuine_frames_costs_nothing(link: Link, db) -> None:
    for _ in range(40):
        genuine_counter = link.last_counter
        link.reject(forge(db, CMD, {"Controlword": 0, "ForceSetpoint": -20.0}, (genuine_counter - 3) % 256), RxError.STALE_COUNTER)
        link.deliver_genuine()
    assert link.rx.stats.errors[RxError.STALE_COUNTER.value] == 40


def test_nothing_is_poisoned_after_every_kind(link: Link, db) -> None:
    frame = link.genuine()
    link.reject(can.Message(arbitration_id=0x7FF, is_extended_id=False, data=bytes(6)), RxError.UNKNOWN_ID)
    link.reject(copy_frame(frame, is_extended_id=True), RxError.WRONG_FRAME_TYPE)
    link.reject(copy_frame(frame, is_remote_frame=True, data=b""), RxError.WRONG_FRAME_TYPE)
    link.reject(copy_frame(frame, data=bytes(frame.data)[:5]), RxError.WRONG_LENGTH)
    link.reject(copy_frame(frame, data=bytes(frame.data) + b"\x00"), RxError.WRONG_LENGTH)
    flipped = bytearray(frame.data)
    flipped[2] ^= 0x10
    link.reject(copy_frame(frame, data=bytes(flipped)), RxError.BAD_CRC)
    link.accept(frame)
    link.reject(frame, RxError.REPEATED_COUNTER)
    link.reject(forge(db, CMD, CMD_VALUES, (link.last_counter - 1) % 256), RxError.STALE_COUNTER)
    link.genuine()
    link.reject(link.genuine(), RxError.SKIPPED_COUNTER)
    next_counter = (link.last_counter + 1) % 256  # the sequence's next value: only the range is wrong
    link.reject(forge(db, CMD, {"Controlword": 0x0F, "ForceSetpoint": 31000}, next_counter, raw=True), RxError.OUT_OF_RANGE)
    link.reject(forge(db, CMD, CMD_VALUES, (link.last_counter - 5) % 256), RxError.STALE_COUNTER)
    assert sum(link.rx.stats.errors.values()) == 11
    result = link.deliver_genuine({"Controlword": 0x0F, "ForceSetpoint": -4.321})
    assert abs(result.signals["ForceSetpoint"] + 4.321) <= 0.0005
    # Other messages were never affected.
    sync = link.tx.encode("SYNC", {})
    assert isinstance(link.rx.decode(sync), Rx)


@pytest.mark.parametrize(
    "name, values",
    [
        ("VCM1_Feedback", {"Statusword": 0x0637, "ActualForce": 1.0}),
        ("XSENS_Position", {"Position": 1e-6}),
        ("VCM1_EMCY", {"ErrorCode": 0x2310, "ErrorRegister": 1, "ManufacturerError": 0}),
        ("VCM1_Heartbeat", {"NmtState": 5}),
        ("TRUTH_Xm", {"XmTrue": 0.0}),
    ],
)
def test_messages_not_listened_to_are_ignored_not_errors(db, name: str, values: dict) -> None:
    listener = BusCodec(db, rx=EMU_RX, tx=[], counter_signal=COUNTER, crc_signal=CRC)  # sends none of them
    other = BusCodec(db, rx=[], tx=[name], counter_signal=COUNTER, crc_signal=CRC)
    for k in range(3):
        assert listener.decode(other.encode(name, values)) is None
        assert listener.stats.ignored[name] == k + 1
    # Even a corrupted one of them is not ours to judge.
    frame = other.encode(name, values)
    assert listener.decode(copy_frame(frame, data=bytes(len(frame.data)))) is None
    assert sum(listener.stats.errors.values()) == 0
    assert name not in listener.stats.rx


@pytest.mark.parametrize("name, values", [("VCM1_Feedback", {"Statusword": 0x0637, "ActualForce": 1.0}),
                                          ("VCM1_Heartbeat", {"NmtState": 5})])
def test_another_node_s_frame_on_an_own_transmit_id_is_a_bus_fault(db, name: str, values: dict) -> None:
    """Every ID has one producer: a frame on one this node sends, which it did not send (no
    transport here echoes), is rejected, counted, and with the strict default a bus fault."""
    node = BusCodec(db, rx=EMU_RX, tx=EMU_TX, counter_signal=COUNTER, crc_signal=CRC, fault_limits=FaultLimits())
    other = BusCodec(db, rx=[], tx=[name], counter_signal=COUNTER, crc_signal=CRC)
    assert node.bus_fault is None
    assert node.decode(other.encode(name, values)) is RxError.FOREIGN_ON_OWN_ID
    assert node.stats.errors["foreign_on_own_id"] == 1 and node.stats.ignored[name] == 0
    assert name in node.bus_fault and "second producer" in node.bus_fault


@pytest.mark.parametrize("kind", ["error", "remote"])
def test_an_error_or_remote_frame_on_an_own_id_is_no_second_producer(db, kind: str) -> None:
    """An error frame (ID 0 here, the NMT command's) or a remote request on an ID this node
    sends carries no producer's data: a wrong frame type, counted, never a bus fault."""
    node = BusCodec(db, rx=[], tx=["NMT", "SYNC"], counter_signal=COUNTER, crc_signal=CRC, fault_limits=FaultLimits())
    frame = (can.Message(arbitration_id=0x000, is_extended_id=False, is_error_frame=True, data=bytes(8)) if kind == "error"
             else can.Message(arbitration_id=0x080, is_extended_id=False, is_remote_frame=True, dlc=2))
    assert node.decode(frame) is RxError.WRONG_FRAME_TYPE
    assert node.stats.errors == {"wrong_frame_type": 1} and node.bus_fault is None


def test_a_tolerated_number_of_foreign_frames_is_counted_without_a_fault(db) -> None:
    node = BusCodec(db, rx=EMU_RX, tx=EMU_TX, counter_signal=COUNTER, crc_signal=CRC,
                    fault_limits=FaultLimits(foreign_frames=2))
    other = BusCodec(db, rx=[], tx=["VCM1_Heartbeat"], counter_signal=COUNTER, crc_signal=CRC)
    for k in range(3):
        assert node.bus_fault is None, k
        node.decode(other.encode("VCM1_Heartbeat", {"NmtState": 5}))
    assert node.stats.errors["foreign_on_own_id"] == 3 and "3 frame(s)" in node.bus_fault


def test_on_an_echoing_transport_a_node_s_own_frames_are_not_foreign(db) -> None:
    """udp_multicast hands a node its own frames back: each echo is matched to a frame sent;
    one more frame with the same bytes (another node's SYNC has the same empty payload) is not."""
    node = BusCodec(db, rx=[], tx=["SYNC", CMD], counter_signal=COUNTER, crc_signal=CRC,
                    fault_limits=FaultLimits(), echoes_own_frames=True)
    sync, command = node.encode("SYNC", {}), node.encode(CMD, CMD_VALUES)
    assert node.decode(command) is None and node.decode(sync) is None  # the echoes, in any order
    assert node.bus_fault is None and not node.stats.errors
    assert node.decode(sync) is RxError.FOREIGN_ON_OWN_ID  # a SYNC this node did not send
    assert "SYNC" in node.bus_fault


def test_a_sustained_rate_of_stale_counters_is_a_bus_fault_a_skip_is_not(link: Link, db) -> None:
    """Two senders on one message interleave their counters (stale and repeated ones); a lost
    frame only skips one. Over the frames' own timestamps, more than the limit in a second."""
    node = BusCodec(db, rx=EMU_RX, tx=EMU_TX, counter_signal=COUNTER, crc_signal=CRC,
                    fault_limits=FaultLimits(counter_rejects_per_s=2))  # (the default tolerates a restart)
    frames = [link.genuine() for _ in range(12)]
    for k, frame in enumerate(frames):
        frame.timestamp = 0.1 * k
    for frame in frames[::2]:  # every other frame lost: skipped counters, no fault
        assert node.decode(frame) is RxError.SKIPPED_COUNTER or frame is frames[0]
    assert node.bus_fault is None
    replays = [copy_frame(frames[0], timestamp=2.0 + 0.4 * k) for k in range(3)]  # stale, 0.4 s apart
    for replay in replays[:2]:
        node.decode(replay)
    assert node.bus_fault is None  # two in a second: tolerated
    node.decode(replays[2])  # three within 0.8 s
    assert "stale or repeated" in node.bus_fault and CMD in node.bus_fault


# ---- the same facts for a big-endian DBC with an extended ID and other E2E names --------

MOTOROLA_DBC = """VERSION ""

NS_ :

BS_:

BU_: CTRL DRV

BO_ 2365456641 Axis_Cmd: 8 CTRL
 SG_ Checksum : 7|8@0+ (1,0) [0|255] "" DRV
 SG_ Mode : 15|4@0+ (1,0) [0|15] "" DRV
 SG_ RollingCounter : 11|4@0+ (1,0) [0|15] "" DRV
 SG_ Velocity : 23|16@0- (0.01,0) [-300|300] "m/s" DRV
 SG_ Position : 39|20@0- (0.5,-100) [-1000|1000] "um" DRV
 SG_ Temp : 51|12@0+ (0.1,-40) [-40|200] "degC" DRV

BO_ 2365456642 Axis_Status: 4 DRV
 SG_ Checksum : 7|8@0+ (1,0) [0|255] "" CTRL
 SG_ RollingCounter : 11|4@0+ (1,0) [0|15] "" CTRL
 SG_ State : 15|4@0+ (1,0) [0|15] "" CTRL
 SG_ Load : 23|16@0+ (0.1,0) [0|1000] "%" CTRL
"""

M_COUNTER, M_CRC = "RollingCounter", "Checksum"
M_ID = 0x0CFE0101
# signal: (MSB start bit, length, signed, factor, offset)
M_LAYOUT = {
    "Checksum": (7, 8, False, 1, 0),
    "Mode": (15, 4, False, 1, 0),
    "RollingCounter": (11, 4, False, 1, 0),
    "Velocity": (23, 16, True, 0.01, 0),
    "Position": (39, 20, True, 0.5, -100),
    "Temp": (51, 12, False, 0.1, -40),
}
M_VALUES = {"Mode": 9, "Velocity": -123.45, "Position": 250.5, "Temp": 23.4}
# Checksum 00 | Mode 9, counter 0 | Velocity -12345 = cfc7 | Position 701 = 002bd (20 bits),
# then Temp 634 = 27a (12 bits): 00 2b d2 7a.
M_HEX = "0090cfc7002bd27a"


@pytest.fixture
def mdb() -> cantools.database.can.Database:
    return cantools.database.load_string(MOTOROLA_DBC, database_format="dbc", strict=True)


def m_expected(values: Mapping[str, float], counter: int) -> bytes:
    all_values = {**values, M_COUNTER: counter, M_CRC: 0}
    fields = [
        (start, bits, _raw(all_values[sig], factor, offset, bits, signed))
        for sig, (start, bits, signed, factor, offset) in M_LAYOUT.items()
    ]
    return with_crc(pack_motorola(8, fields), 0)


def m_codecs(mdb) -> tuple[BusCodec, BusCodec]:
    tx = BusCodec(mdb, rx=[], tx=["Axis_Cmd"], counter_signal=M_COUNTER, crc_signal=M_CRC)
    rx = BusCodec(mdb, rx=["Axis_Cmd"], tx=[], counter_signal=M_COUNTER, crc_signal=M_CRC)
    return tx, rx


def m_forge(mdb, values: Mapping[str, float], counter: int) -> can.Message:
    message = mdb.get_message_by_name("Axis_Cmd")
    data = message.encode({**values, M_COUNTER: counter, M_CRC: 0}, strict=False)
    return can.Message(arbitration_id=M_ID, is_extended_id=True, data=with_crc(data, 0))


def m_reject(rx: BusCodec, frame: can.Message, kind: RxError) -> None:
    before = rx.stats.errors[kind.value]
    total = sum(rx.stats.errors.values())
    result = rx.decode(frame)
    assert not isinstance(result, Rx)
    assert result is kind
    assert rx.stats.errors[kind.value] == before + 1
    assert sum(rx.stats.errors.values()) == total + 1


def m_accept(rx: BusCodec, frame: can.Message) -> Rx:
    result = rx.decode(frame)
    assert isinstance(result, Rx), result
    return result


def test_motorola_layout_by_hand(mdb) -> None:
    assert m_expected(M_VALUES, 0) == with_crc(bytes.fromhex(M_HEX), 0)
    message = mdb.get_message_by_name("Axis_Cmd")
    assert message.is_extended_frame and message.frame_id == M_ID
    assert all(s.byte_order == "big_endian" for s in message.signals)


def test_motorola_round_trip_counter_wrap_and_crc(mdb) -> None:
    tx, rx = m_codecs(mdb)
    for k in range(40):  # the 4-bit counter wraps at 16, twice
        frame = tx.encode("Axis_Cmd", M_VALUES)
        assert frame.arbitration_id == M_ID and frame.is_extended_id
        data = bytes(frame.data)
        assert data.hex() == m_expected(M_VALUES, k % 16).hex(), f"frame {k}"
        assert data[1] & 0x0F == k % 16 and data[1] >> 4 == 9
        assert data[0] == crc8_sae_j1850(b"\x00" + data[1:])
        result = m_accept(rx, frame)
        assert result.signals[M_COUNTER] == k % 16
        for sig, value in M_VALUES.items():
            assert abs(result.signals[sig] - value) <= M_LAYOUT[sig][3] / 2, sig
    assert rx.stats.rx["Axis_Cmd"] == 40


def test_motorola_raw_round_trip(mdb) -> None:
    tx, rx = m_codecs(mdb)
    raw = {"Mode": 3, "Velocity": -30000, "Position": -1500, "Temp": 1234}
    result = rx.decode(tx.encode("Axis_Cmd", raw, raw=True), raw=True)
    assert isinstance(result, Rx)
    assert {k: result.signals[k] for k in raw} == raw


def test_motorola_bad_frames(mdb) -> None:
    tx, rx = m_codecs(mdb)
    for _ in range(6):
        m_accept(rx, tx.encode("Axis_Cmd", M_VALUES))  # counters 0..5
    frame = tx.encode("Axis_Cmd", M_VALUES)  # counter 6
    data = bytes(frame.data)
    for bit in range(64):
        flipped = bytearray(data)
        flipped[bit // 8] ^= 1 << (bit % 8)
        m_reject(rx, copy_frame(frame, data=bytes(flipped)), RxError.BAD_CRC)
    m_reject(rx, copy_frame(frame, is_extended_id=False), RxError.WRONG_FRAME_TYPE)
    m_reject(rx, copy_frame(frame, data=data[:7]), RxError.WRONG_LENGTH)
    m_reject(rx, copy_frame(frame, is_remote_frame=True, data=b""), RxError.WRONG_FRAME_TYPE)
    m_reject(rx, can.Message(arbitration_id=M_ID + 7, is_extended_id=True, data=data), RxError.UNKNOWN_ID)
    m_accept(rx, frame)
    m_reject(rx, frame, RxError.REPEATED_COUNTER)
    m_reject(rx, m_forge(mdb, M_VALUES, 4), RxError.STALE_COUNTER)  # 4 is behind 6
    m_accept(rx, tx.encode("Axis_Cmd", M_VALUES))  # 7: the stale one cost nothing
    m_reject(rx, m_forge(mdb, {**M_VALUES, "Velocity": 310.0}, 8), RxError.OUT_OF_RANGE)
    m_accept(rx, tx.encode("Axis_Cmd", M_VALUES))  # 8: the rejected frame did not move the sequence
    tx.encode("Axis_Cmd", M_VALUES)  # 9, lost
    m_reject(rx, tx.encode("Axis_Cmd", M_VALUES), RxError.SKIPPED_COUNTER)  # 10
    m_accept(rx, tx.encode("Axis_Cmd", M_VALUES))  # 11: followed
    m_accept(rx, tx.encode("Axis_Cmd", M_VALUES))  # 12
    m_accept(rx, tx.encode("Axis_Cmd", M_VALUES))  # 15
    m_accept(rx, tx.encode("Axis_Cmd", M_VALUES))  # 0: wrap
    m_accept(rx, tx.encode("Axis_Cmd", M_VALUES))  # 1
    m_accept(rx, tx.encode("Axis_Cmd", M_VALUES))  # 2
    m_accept(rx, tx.encode("Axis_Cmd", M_VALUES))  # 3
    m_accept(rx, tx.encode("Axis_Cmd", M_VALUES))  # 4
    m_accept(rx, tx.encode("Axis_Cmd", M_VALUES))  # 5
    # Sender restart: 0, 1, 2 are behind 5 (mod 16), so stale until the receiver re-syncs.
    restarted, _ = m_codecs(mdb)
    for _ in range(RESYNC_AFTER_REJECTS):
        m_reject(rx, restarted.encode("Axis_Cmd", M_VALUES), RxError.STALE_COUNTER)
    result = m_accept(rx, restarted.encode("Axis_Cmd", {**M_VALUES, "Velocity": 1.5}))
    assert abs(result.signals["Velocity"] - 1.5) <= 0.005
    assert rx.stats.errors[RxError.BAD_CRC.value] == 64


def test_motorola_unlistened_message_is_ignored(mdb) -> None:
    _, rx = m_codecs(mdb)
    status = BusCodec(mdb, rx=[], tx=["Axis_Status"], counter_signal=M_COUNTER, crc_signal=M_CRC)
    frame = status.encode("Axis_Status", {"State": 2, "Load": 55.5})
    assert frame.is_extended_id
    assert rx.decode(frame) is None
    assert rx.stats.ignored["Axis_Status"] == 1
    assert sum(rx.stats.errors.values()) == 0


# ---- CAN FD: the DBC says which messages travel as FD frames ----------------------------------


def test_an_fd_message_goes_out_as_an_fd_frame_with_bit_rate_switch_and_only_so_comes_in() -> None:
    fd_db = load_dbc(str(ROOT / "dbc" / "fine_stage_fd.dbc"))
    link = Link(fd_db)
    frame = link.genuine()
    assert frame.is_fd and frame.bitrate_switch
    assert not link.tx.encode("SYNC", {}).is_fd  # SYNC stays a classic frame in the FD DBC
    link.reject(copy_frame(frame, is_fd=False), RxError.WRONG_FRAME_TYPE)  # the classic twin of an FD message
    link.accept(link.genuine())
    classic = Link(load_dbc(str(DBC_PATH))).genuine()
    assert not classic.is_fd and not classic.bitrate_switch
