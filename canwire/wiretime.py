"""How long a classic CAN frame occupies the wire, exactly: its bits with their stuff bits.

A classic data frame (ISO 11898-1) is, in order: SOF (dominant), the identifier (11 bits; or
11 + SRR + IDE + 18 for an extended one), RTR, IDE and r0 (or r1, r0), the 4-bit DLC, the data,
the 15-bit CRC over everything from SOF to the data's last bit; then CRC delimiter, ACK slot,
ACK delimiter, 7 bits of EOF and the 3-bit intermission. From SOF to the CRC's last bit a
transmitter inserts a bit of the opposite level after every 5 equal bits, the inserted bit
counting towards the next run. So the frame's length depends on its identifier and data, and the
emulator, which knows every bit it sends, can count it instead of assuming the worst case
(canwire/busload.py: 55 + 10n bits standard, 80 + 10n extended).

This is can-utils' `can_frame_length(..., CFL_EXACT, CAN_MTU)` (canframelen.c), written out
bit by bit; `tests/test_wiretime.py` checks it against values that program printed. CAN FD's
framing (stuff count, fixed stuff bits, CRC-17/21, two bitrates) is not here yet.
"""

from __future__ import annotations

from canwire.busload import MAX_CLASSIC_DLC

CRC15_POLYNOMIAL = 0x4599  # x^15 + x^14 + x^10 + x^8 + x^7 + x^4 + x^3 + 1
STUFF_RUN = 5  # equal bits after which a stuff bit follows
TAIL_BITS = 3 + 7 + 3  # CRC delimiter, ACK slot, ACK delimiter; EOF; intermission (never stuffed)


def classic_frame_bits(arbitration_id: int, data: bytes, extended: bool = False) -> int:
    """Bits one classic CAN data frame takes on the wire, stuff bits and the intermission included."""
    stuffed_part = _bits_sof_to_crc(arbitration_id, data, extended)
    return len(stuffed_part) + stuff_bits(stuffed_part) + TAIL_BITS


def frame_duration_s(bits: int, bitrate: int) -> float:
    """The time `bits` take at `bitrate` bit/s."""
    if bitrate <= 0:
        raise ValueError(f"bitrate must be positive, got {bitrate}")
    return bits / bitrate


def stuff_bits(bits: list[int]) -> int:
    """How many stuff bits a transmitter inserts into `bits` (0/1, in wire order)."""
    count, run, last = 0, 0, -1
    for bit in bits:
        run = run + 1 if bit == last else 1
        last = bit
        if run == STUFF_RUN:
            count += 1
            last, run = 1 - bit, 1  # the stuff bit, of the other level, starts the next run
    return count


def crc15(bits: list[int]) -> int:
    """CAN's CRC-15 over `bits` (from SOF to the data's last bit), initial value 0."""
    crc = 0
    for bit in bits:
        feedback = bit ^ (crc >> 14)
        crc = (crc << 1) & 0x7FFF
        if feedback:
            crc ^= CRC15_POLYNOMIAL
    return crc


def _bits_sof_to_crc(arbitration_id: int, data: bytes, extended: bool) -> list[int]:
    dlc = len(data)
    if not 0 <= dlc <= MAX_CLASSIC_DLC:
        raise ValueError(f"classic CAN payload length must be 0..8, got {dlc}")
    if not 0 <= arbitration_id < (1 << (29 if extended else 11)):
        raise ValueError(f"identifier 0x{arbitration_id:x} out of range for a {'29' if extended else '11'}-bit frame")
    if extended:  # SOF, base identifier, SRR, IDE, identifier extension, RTR, r1, r0
        header = [0, *_msb_first(arbitration_id >> 18, 11), 1, 1, *_msb_first(arbitration_id, 18), 0, 0, 0]
    else:  # SOF, identifier, RTR, IDE, r0
        header = [0, *_msb_first(arbitration_id, 11), 0, 0, 0]
    payload = [bit for byte in data for bit in _msb_first(byte, 8)]
    body = header + _msb_first(dlc, 4) + payload
    return body + _msb_first(crc15(body), 15)


def _msb_first(value: int, width: int) -> list[int]:
    return [(value >> shift) & 1 for shift in range(width - 1, -1, -1)]
