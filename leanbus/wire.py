"""The datagram: a cannelloni v2 data frame, plus a trailer that cannelloni ignores.

cannelloni's UDP format (github.com/mguentner/cannelloni, doc/udp_format.md), big-endian:

    header   version u8 = 2 | op code u8 = 0 (DATA) | sequence number u8 | frame count u16
    frame    can_id u32 (Linux canid_t: EFF 0x80000000, RTR 0x40000000, ERR 0x20000000)
             | len u8 (0x80 set: CAN FD) | flags u8 (CAN FD only: BRS 0x01, ESI 0x02, FDF 0x04)
             | data (len bytes; none for a remote frame, whose len is its DLC)

cannelloni's parser reads `count` frames and ignores whatever follows them, so leanbus appends

    trailer  send time f64 per frame (seconds, python-can's time.time() scale)
             | channel tag u32 (CRC-32 of the channel name) | b"LBT1"

The trailer keeps each frame's own send time through a batch (cannelloni has none), and the
tag lets a receiver drop a datagram meant for another channel (a crashed member's port that
the kernel handed to a member of another channel before the sweep noticed). A datagram
without the trailer (a real cannelloni peer's) is stamped on arrival instead.
"""

from __future__ import annotations

import struct
import time
import zlib
from collections.abc import Sequence

import can

VERSION = 2
OP_DATA = 0
CAN_EFF_FLAG = 0x80000000
CAN_RTR_FLAG = 0x40000000
CAN_ERR_FLAG = 0x20000000
CAN_EFF_MASK = 0x1FFFFFFF
CAN_SFF_MASK = 0x000007FF
CANFD_FRAME = 0x80  # in `len`: a CAN FD frame, flags byte follows
CANFD_BRS, CANFD_ESI, CANFD_FDF = 0x01, 0x02, 0x04
MAGIC = b"LBT1"
MAX_DATAGRAM = 16384  # a batch is split before it grows past this (about 200 FD frames)

HEADER = struct.Struct(">BBBH")
CLASSIC = struct.Struct(">IB")
FD = struct.Struct(">IBB")
# A one-frame datagram's header and frame head in one pack: the unbatched fast path.
ONE_CLASSIC = struct.Struct(">BBBHIB")
ONE_FD = struct.Struct(">BBBHIBB")
STAMP = struct.Struct(">d")
TAIL = struct.Struct(">I4s")
STAMP_TAIL = struct.Struct(">dI4s")  # a one-frame datagram's trailer


class WireError(ValueError):
    """A datagram that is not a well-formed cannelloni data frame."""


def channel_tag(channel: str) -> int:
    return zlib.crc32(channel.encode())


def tail(tag: int) -> bytes:
    return TAIL.pack(tag, MAGIC)


def _can_id(msg: can.Message) -> int:
    can_id = msg.arbitration_id
    if msg.is_extended_id:
        can_id |= CAN_EFF_FLAG
    if msg.is_remote_frame:
        can_id |= CAN_RTR_FLAG
    if msg.is_error_frame:
        can_id |= CAN_ERR_FLAG
    return can_id


def _fd_flags(msg: can.Message) -> int:
    return CANFD_FDF | (CANFD_BRS if msg.bitrate_switch else 0) | (CANFD_ESI if msg.error_state_indicator else 0)


def _payload(msg: can.Message) -> bytes:
    """`dlc` bytes of data (as SocketCAN sends them: padded or cut to the DLC); none if remote."""
    if msg.is_remote_frame:
        return b""
    data = bytes(msg.data)
    return data if len(data) == msg.dlc else data[: msg.dlc].ljust(msg.dlc, b"\0")


def encode_frame(msg: can.Message) -> bytes:
    """One frame as it sits inside a data frame (for a batch)."""
    if msg.is_fd:
        return FD.pack(_can_id(msg), msg.dlc | CANFD_FRAME, _fd_flags(msg)) + _payload(msg)
    return CLASSIC.pack(_can_id(msg), msg.dlc) + _payload(msg)


def encode_one(msg: can.Message, stamp: float, seq: int, tail_bytes: bytes) -> bytes:
    """A whole datagram carrying one frame."""
    data = msg.data
    if msg.is_remote_frame or len(data) != msg.dlc:
        data = _payload(msg)
    if msg.is_fd:
        head = ONE_FD.pack(VERSION, OP_DATA, seq, 1, _can_id(msg), msg.dlc | CANFD_FRAME, _fd_flags(msg))
    else:
        head = ONE_CLASSIC.pack(VERSION, OP_DATA, seq, 1, _can_id(msg), msg.dlc)
    return head + data + STAMP.pack(stamp) + tail_bytes


def encode_batch(frames: Sequence[bytes], stamps: Sequence[float], seq: int, tail_bytes: bytes) -> bytes:
    """A whole datagram carrying `frames` (from encode_frame) in order, with their send times."""
    count = len(frames)
    return b"".join((HEADER.pack(VERSION, OP_DATA, seq, count), *frames,
                     struct.pack(f">{count}d", *stamps), tail_bytes))


def batch_size(frame_bytes: int, count: int) -> int:
    """The datagram size of `count` frames totalling `frame_bytes`."""
    return HEADER.size + frame_bytes + count * STAMP.size + TAIL.size


def decode(buf: bytes | bytearray, size: int, tag: int, channel: str) -> list[can.Message]:
    """The frames of one datagram, in order; [] if it is meant for another channel.

    Raises WireError for a datagram that is not a cannelloni v2 data frame.
    """
    if size < HEADER.size:
        raise WireError(f"{size}-byte datagram is shorter than a header")
    one = _decode_one(buf, size, tag, channel) if size >= ONE_CLASSIC.size else None
    if one is not None:
        return one
    version, op, _seq, count = HEADER.unpack_from(buf, 0)
    if version != VERSION or op != OP_DATA:
        raise WireError(f"not a cannelloni v2 data frame (version {version}, op code {op})")
    heads, end = _frames(buf, size, count)
    stamps = _stamps(buf, size, end, count, tag)
    if stamps is None:
        return []
    return [_message(can_id, length, flags, data, stamp, channel)
            for (can_id, length, flags, data), stamp in zip(heads, stamps)]


def _decode_one(buf: bytes | bytearray, size: int, tag: int, channel: str) -> list[can.Message] | None:
    """The common case in two unpacks: one classic frame with our trailer (None: not that case)."""
    version, op, _seq, count, can_id, length = ONE_CLASSIC.unpack_from(buf, 0)
    if count != 1 or version != VERSION or op != OP_DATA or length > 8:
        return None
    end = ONE_CLASSIC.size if can_id & CAN_RTR_FLAG else ONE_CLASSIC.size + length
    if size != end + STAMP_TAIL.size:
        return None
    stamp, their_tag, magic = STAMP_TAIL.unpack_from(buf, end)
    if magic != MAGIC:
        return None
    if their_tag != tag:
        return []
    return [_message(can_id, length, -1, buf[ONE_CLASSIC.size:end], stamp, channel)]


def _frames(buf: bytes | bytearray, size: int, count: int) -> tuple[list[tuple[int, int, int, bytes | bytearray]], int]:
    frames = []
    offset = HEADER.size
    for _ in range(count):
        if offset + CLASSIC.size > size:
            raise WireError("datagram ends inside a frame header")
        can_id, length = CLASSIC.unpack_from(buf, offset)
        offset += CLASSIC.size
        flags = -1  # classic frame
        if length & CANFD_FRAME:
            flags = buf[offset]
            offset += 1
            length &= ~CANFD_FRAME
        end = offset if can_id & CAN_RTR_FLAG else offset + length
        if end > size or length > 64:
            raise WireError("datagram ends inside a frame's data")
        frames.append((can_id, length, flags, buf[offset:end]))
        offset = end
    return frames, offset


def _stamps(buf: bytes | bytearray, size: int, offset: int, count: int, tag: int) -> Sequence[float] | None:
    """Each frame's send time from the trailer; arrival time without one; None: another channel."""
    if size - offset != count * STAMP.size + TAIL.size or buf[size - 4:size] != MAGIC:
        return [time.time()] * count
    their_tag, _ = TAIL.unpack_from(buf, size - TAIL.size)
    if their_tag != tag:
        return None
    return struct.unpack_from(f">{count}d", buf, offset)


def _message(can_id: int, length: int, flags: int, data: bytes | bytearray, stamp: float, channel: str) -> can.Message:
    extended = bool(can_id & CAN_EFF_FLAG)
    error = bool(can_id & CAN_ERR_FLAG)
    fd = flags >= 0
    return can.Message(
        timestamp=stamp,
        arbitration_id=can_id & (CAN_EFF_MASK if extended or error else CAN_SFF_MASK),
        is_extended_id=extended,
        is_remote_frame=bool(can_id & CAN_RTR_FLAG),
        is_error_frame=error,
        channel=channel,
        dlc=length,
        data=data,
        is_fd=fd,
        bitrate_switch=fd and bool(flags & CANFD_BRS),
        error_state_indicator=fd and bool(flags & CANFD_ESI),
    )
