"""BusCodec's precomputed path agrees with cantools' own Message.encode(strict=True) and decode.

BusCodec packs with cantools' compiled formats but does the strict checks, the scaling and the
CRC from tables it works out once per message. These tests hold it to cantools on every
message of every DBC of the project, plus layouts those DBCs lack (big-endian, mixed byte
orders, float signals, a CRC field off the byte grid, value tables, a multiplexed message):
the same bytes, the same decoded values and types, the same refusals.
"""

from __future__ import annotations

import math
import random
from pathlib import Path

import can
import cantools
import pytest

from canwire.codec import BusCodec, Rx, RxError, load_dbc
from canwire.crc8 import crc8_sae_j1850

ROOT = Path(__file__).resolve().parent.parent
PROJECT_DBCS = sorted((ROOT / "dbc").glob("*.dbc"))
COUNTER, CRC = "AliveCounter", "CRC"

ODD_DBC = """VERSION ""

NS_ :

BS_:

BU_: A B

BO_ 291 Mixed: 8 A
 SG_ AliveCounter : 0|4@1+ (1,0) [0|15] "" B
 SG_ CRC : 4|8@1+ (1,0) [0|255] "" B
 SG_ Speed : 12|12@1- (0.05,-3) [-100|100] "m/s" B
 SG_ Level : 31|10@0+ (2,5) [5|2000] "" B
 SG_ Mode : 37|3@0+ (1,0) [0|5] "" B
 SG_ Gain : 40|8@1- (1,0) [-100|100] "" B
 SG_ Free : 48|16@1+ (1,0) [0|0] "" B

BO_ 292 Floaty: 8 A
 SG_ AliveCounter : 0|8@1+ (1,0) [0|255] "" B
 SG_ CRC : 8|8@1+ (1,0) [0|255] "" B
 SG_ Value : 16|32@1- (1,0) [-1000|1000] "" B
 SG_ Trim : 48|16@1- (0.5,0.25) [-10|10] "" B

BO_ 293 Muxed: 4 A
 SG_ Selector M : 0|8@1+ (1,0) [0|1] "" B
 SG_ Alpha m0 : 8|16@1+ (1,0) [0|1000] "" B
 SG_ Beta m1 : 8|16@1- (0.1,0) [-50|50] "" B
 SG_ Tail : 24|8@1+ (1,0) [0|255] "" B

SIG_VALTYPE_ 292 Value : 1;
VAL_ 291 Mode 0 "Off" 1 "On" 7 "Invalid" ;
"""


def odd_db() -> cantools.database.can.Database:
    return cantools.database.load_string(ODD_DBC, database_format="dbc", strict=True)


def all_databases() -> list[tuple[str, cantools.database.can.Database]]:
    return [(p.name, load_dbc(str(p))) for p in PROJECT_DBCS] + [("odd", odd_db())]


def is_e2e(sig) -> bool:
    return sig.name in (COUNTER, CRC)


def random_value(rng: random.Random, sig, raw: bool) -> float:
    """A value cantools' strict encode accepts: in range, on the signal's grid (or a float)."""
    if sig.is_float:
        value = rng.uniform(sig.minimum, sig.maximum)
        return value
    bits_lo, bits_hi = (-(1 << (sig.length - 1)), (1 << (sig.length - 1)) - 1) if sig.is_signed else (0, (1 << sig.length) - 1)
    lo, hi = bits_lo, bits_hi
    if sig.minimum is not None:
        lo = max(lo, math.ceil((sig.minimum - sig.offset) / sig.scale - 1e-9))
    if sig.maximum is not None:
        hi = min(hi, math.floor((sig.maximum - sig.offset) / sig.scale + 1e-9))
    counts = rng.randint(lo, hi)
    return counts if raw else counts * sig.scale + sig.offset


def cantools_frame(message, values: dict, counter: int | None, raw: bool) -> bytes:
    """The frame by cantools strict encode, the CRC by its definition (field zeroed)."""
    if counter is None:
        return message.encode(values, scaling=not raw, strict=True)
    zeroed = message.encode({**values, COUNTER: counter, CRC: 0}, scaling=not raw, strict=True)
    return message.encode({**values, COUNTER: counter, CRC: crc8_sae_j1850(zeroed)}, scaling=not raw, strict=True)


def plain_messages(db):
    return [m for m in db.messages if not m.is_multiplexed()]


@pytest.mark.parametrize("raw", [False, True], ids=["scaled", "raw"])
@pytest.mark.parametrize("dbc_name, db", all_databases(), ids=[name for name, _ in all_databases()])
def test_same_bytes_and_values_as_cantools(dbc_name: str, db, raw: bool) -> None:
    rng = random.Random(f"{dbc_name}-{raw}")
    for message in plain_messages(db):
        tx = BusCodec(db, rx=[], tx=[message.name], counter_signal=COUNTER, crc_signal=CRC)
        rx = BusCodec(db, rx=[message.name], tx=[], counter_signal=COUNTER, crc_signal=CRC)
        protected = {COUNTER, CRC} <= {s.name for s in message.signals}
        modulus = 1 << message.get_signal_by_name(COUNTER).length if protected else 0
        for k in range(120):
            values = {s.name: random_value(rng, s, raw) for s in message.signals if not (protected and is_e2e(s))}
            frame = tx.encode(message.name, values, raw=raw)
            expected = cantools_frame(message, values, k % modulus if protected else None, raw)
            assert bytes(frame.data) == expected, (message.name, values)
            assert (frame.arbitration_id, frame.is_extended_id, frame.dlc) == (message.frame_id, message.is_extended_frame, message.length)
            result = rx.decode(frame, raw=raw)
            assert isinstance(result, Rx), (message.name, result)
            reference = message.decode(expected, decode_choices=False, scaling=not raw)
            assert result.signals == reference
            assert [type(result.signals[n]) for n in reference] == [type(v) for v in reference.values()]


@pytest.mark.parametrize("dbc_name, db", all_databases(), ids=[name for name, _ in all_databases()])
def test_same_refusals_as_cantools_strict(dbc_name: str, db) -> None:
    # Values around each range end, on both sides of cantools' tolerance (|scale| * 1e-6).
    for message in plain_messages(db):
        tx = BusCodec(db, rx=[], tx=[message.name], counter_signal=COUNTER, crc_signal=CRC)
        protected = {COUNTER, CRC} <= {s.name for s in message.signals}
        base = {s.name: s.minimum if s.minimum is not None else 0 for s in message.signals if not (protected and is_e2e(s))}
        for sig in message.signals:
            if sig.name not in base or sig.minimum is None or sig.maximum is None:
                continue
            tol = abs(sig.scale) * 1e-6
            for probe in (sig.minimum - 2 * tol, sig.minimum - 0.5 * tol, sig.maximum + 0.5 * tol, sig.maximum + 2 * tol, sig.maximum + 1):
                values = {**base, sig.name: probe}
                full = {**values, COUNTER: 0, CRC: 0} if protected else values
                try:
                    message.encode(full, strict=True)
                    cantools_refuses = False
                except cantools.database.EncodeError:
                    cantools_refuses = True
                except Exception:  # in range for the DBC, not for the bits: both must refuse
                    cantools_refuses = True
                if cantools_refuses:
                    with pytest.raises(cantools.database.EncodeError):
                        tx.encode(message.name, values)
                else:
                    tx.encode(message.name, values)


def test_missing_and_unknown_signals_are_refused() -> None:
    db = load_dbc(str(ROOT / "dbc" / "fine_stage.dbc"))
    tx = BusCodec(db, rx=[], tx=["VCM1_Command"], counter_signal=COUNTER, crc_signal=CRC)
    with pytest.raises(cantools.database.EncodeError):
        tx.encode("VCM1_Command", {"Controlword": 15})
    with pytest.raises(cantools.database.EncodeError):
        tx.encode("VCM1_Command", {"Controlword": 15, "ForceSetpoint": 1.0, "Typo": 2})
    # The E2E pair is the codec's: a caller's values for it are overwritten, not refused.
    frame = tx.encode("VCM1_Command", {"Controlword": 15, "ForceSetpoint": 1.0, COUNTER: 99, CRC: 3})
    assert frame.data[4] == 0


def test_crc_off_the_byte_grid_is_checked_by_definition() -> None:
    # Mixed.CRC spans bits 4..11 and bits 32..34 belong to no signal: the receiver's check must
    # equal CRC-8 over the frame as received with only the CRC field zeroed, unused bits included.
    db = odd_db()
    message = db.get_message_by_name("Mixed")
    zeros = {s.name: 0 for s in message.signals}
    field_of = [message.encode({**zeros, CRC: v}, scaling=False, strict=False) for v in range(256)]
    mask = field_of[0xFF]
    assert bytes(b & 0x07 for b in mask[4:5]) == b"\x00"  # bits 32..34 are outside the field
    rx = BusCodec(db, rx=["Mixed"], tx=[], counter_signal=COUNTER, crc_signal=CRC)
    rng = random.Random(12)
    verdicts = {True: 0, False: 0}
    for _ in range(3000):
        data = rng.randbytes(8)
        zeroed = bytes(b & ~m & 0xFF for b, m in zip(data, mask))
        if rng.random() < 0.5:  # a frame whose CRC is right by definition
            data = bytes(z | f for z, f in zip(zeroed, field_of[crc8_sae_j1850(zeroed)]))
        crc_ok = crc8_sae_j1850(zeroed) == message.decode(data, scaling=False)[CRC]
        rx._rx_counter.clear()  # judge the CRC alone, not the sequence
        result = rx.decode(can.Message(arbitration_id=message.frame_id, is_extended_id=False, data=data))
        assert (result is RxError.BAD_CRC) == (not crc_ok)
        verdicts[crc_ok] += 1
        if crc_ok and rng.random() < 0.2:  # flipping an unused bit breaks it
            flipped = bytes([*data[:4], data[4] ^ 0x01, *data[5:]])
            rx._rx_counter.clear()
            assert rx.decode(can.Message(arbitration_id=message.frame_id, is_extended_id=False, data=flipped)) is RxError.BAD_CRC
    assert min(verdicts.values()) > 1000


def test_choice_names_and_multiplexed_messages_take_cantools_path() -> None:
    db = odd_db()
    tx = BusCodec(db, rx=[], tx=["Mixed", "Muxed"], counter_signal=COUNTER, crc_signal=CRC)
    rx = BusCodec(db, rx=["Mixed", "Muxed"], tx=[], counter_signal=COUNTER, crc_signal=CRC)
    values = {"Speed": 1.0, "Level": 7, "Mode": "On", "Gain": -3, "Free": 0}
    frame = tx.encode("Mixed", values)
    assert bytes(frame.data) == cantools_frame(db.get_message_by_name("Mixed"), values, 0, raw=False)
    result = rx.decode(frame)
    assert isinstance(result, Rx) and result.signals["Mode"] == 1
    # A listed value outside [min, max] passes, as in cantools' strict check; an unlisted one does not.
    tx.encode("Mixed", {**values, "Mode": 7})
    with pytest.raises(cantools.database.EncodeError):
        tx.encode("Mixed", {**values, "Mode": 6})
    muxed = db.get_message_by_name("Muxed")
    for mux_values in ({"Selector": 0, "Alpha": 700, "Tail": 9}, {"Selector": 1, "Beta": -12.5, "Tail": 200}):
        frame = tx.encode("Muxed", mux_values)
        assert bytes(frame.data) == muxed.encode(mux_values, strict=True)
        result = rx.decode(frame)
        assert isinstance(result, Rx)
        assert result.signals == muxed.decode(bytes(frame.data), decode_choices=False)
    with pytest.raises(cantools.database.EncodeError):
        tx.encode("Muxed", {"Selector": 1, "Beta": 60.0, "Tail": 0})
