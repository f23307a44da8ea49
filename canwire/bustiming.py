"""A modelled CAN bus: when each frame is on the wire, from its length, the bitrate and arbitration.

A CAN bus carries one frame at a time and never interrupts one. When it falls idle (after a
frame's intermission), every node with a frame waiting starts it at once and arbitration keeps
the one with the lowest identifier (bit by bit: a dominant 0 wins); the others wait for the next
idle. So a frame's latency, from the moment its node queued it (its release) to its end, is its
own duration plus whatever was on the wire when it came plus every frame of higher priority
that was waiting too (Tindell and Burns' analysis, and Davis et al. 2007 for its corrections).

`BusTimeline` plays that out for frames given with their release times. It commits the wire in
time order and only as far as it is told to: a frame released later but of higher priority
changes what starts after its release, so a caller commits up to an instant only once it knows
every frame released before it. Nothing here reads a clock.
"""

from __future__ import annotations

import bisect
import itertools
from dataclasses import dataclass
from typing import Hashable, NamedTuple

import can

from canwire.busload import frame_bits_worst_case
from canwire.wiretime import FrameBits, classic_frame_bits, fd_frame_bits, fd_frame_bits_worst_case


@dataclass(frozen=True)
class BusSpec:
    """A bus as a rig declares it: the (nominal) bitrate and, for CAN FD, the data phase's."""

    bitrate: int
    data_bitrate: int | None = None  # CAN FD with bit-rate switch; None: classic CAN only
    exact_stuffing: bool = True  # each frame's own stuff bits; False: the worst case for its length

    @property
    def fd(self) -> bool:
        return self.data_bitrate is not None

    def frame_bits(self, frame: can.Message) -> FrameBits:
        """The bits `frame` takes on this bus (ValueError for an FD frame on a classic bus)."""
        if frame.is_fd and not self.fd:
            raise ValueError(f"frame 0x{frame.arbitration_id:x} is a CAN FD frame on a classic CAN bus")
        if not self.exact_stuffing:
            return self.worst_case_bits(len(frame.data), frame.is_extended_id, frame.is_fd, frame.bitrate_switch)
        if frame.is_fd:
            return fd_frame_bits(frame.arbitration_id, frame.data, frame.is_extended_id, frame.bitrate_switch)
        return FrameBits(classic_frame_bits(frame.arbitration_id, frame.data, frame.is_extended_id))

    def worst_case_bits(self, length: int, extended: bool, fd: bool, bitrate_switch: bool) -> FrameBits:
        """The most bits a frame of this shape can take, whatever its data."""
        if fd:
            return fd_frame_bits_worst_case(length, extended, bitrate_switch)
        return FrameBits(frame_bits_worst_case(length, extended))

    def duration_s(self, bits: FrameBits) -> float:
        return bits.duration_s(self.bitrate, self.data_bitrate)

    def wire_s(self, frame: can.Message) -> float:
        """`frame`'s time on this bus (what duration_s(frame_bits(frame)) gives, in one call)."""
        nominal, data = self.frame_bits(frame)
        return nominal / self.bitrate + (data / self.data_bitrate if data else 0.0)

    def describe(self) -> str:
        rate = f"{self.bitrate / 1e6:g} Mbit/s"
        return f"CAN FD {rate} / {self.data_bitrate / 1e6:g} Mbit/s" if self.fd else f"classic CAN {rate}"


def arbitration_key(arbitration_id: int, extended: bool) -> int:
    """Sorts as arbitration decides: the 11-bit base identifier first; at a tie a standard frame
    (its RTR/RRS bit dominant where an extended one sends a recessive SRR) before an extended
    one; then the 18-bit extension. (One integer: it is compared for every frame modelled.)"""
    if extended:
        return (arbitration_id >> 18) << 19 | 1 << 18 | arbitration_id & 0x3FFFF
    return arbitration_id << 19


class Transmission(NamedTuple):
    """One frame on the modelled wire (a tuple: one is built per frame)."""

    key: Hashable  # the caller's name for the frame
    arbitration_id: int
    release_s: float  # when its node queued it
    start_s: float
    end_s: float  # after its intermission: the bus is free again

    @property
    def latency_s(self) -> float:
        return self.end_s - self.release_s


class BusTimeline:
    """Frames queued with their release times, put on the wire one at a time in arbitration order."""

    def __init__(self, spec: BusSpec):
        self.spec = spec
        self.free_at_s = 0.0  # when the frame on the wire ends (the bus is idle from then)
        # Waiting frames in arbitration order: (arbitration key, queue order, release, key,
        # identifier, duration). A bus has a handful at a time: a sorted list beats a heap here.
        self._pending: list[tuple] = []
        self._order = itertools.count()  # FIFO among equal identifiers, as a node's queue

    def queue(self, key: Hashable, frame: can.Message, release_s: float) -> Hashable | None:
        """`frame` waits from `release_s` on. A node keeps one frame per identifier waiting (one
        transmit buffer per PDO, as CANopen stacks do): a newer frame replaces an older one not
        yet on the wire, whose key is returned (that frame is lost)."""
        rank = arbitration_key(frame.arbitration_id, frame.is_extended_id)
        pending = self._pending
        replaced = None
        for index, entry in enumerate(pending):
            if entry[0] == rank:
                replaced = pending.pop(index)[3]
                break
        duration_s = self.spec.wire_s(frame)
        bisect.insort(pending, (rank, next(self._order), release_s, key, frame.arbitration_id, duration_s))
        return replaced

    def withdraw(self, key: Hashable) -> None:
        """The waiting frame `key` never gets the wire (its sender gave up on it)."""
        self._pending = [entry for entry in self._pending if entry[3] != key]

    @property
    def pending(self) -> int:
        return len(self._pending)

    def next_start_s(self) -> float | None:
        """When the next frame would start, were nothing else to come."""
        if not self._pending:
            return None
        earliest = min([entry[2] for entry in self._pending])
        return earliest if earliest > self.free_at_s else self.free_at_s

    def commit_until(self, t_s: float) -> list[Transmission]:
        """Put on the wire every frame that starts before `t_s`; the caller knows every frame
        released before `t_s` (one released later could win a start from `t_s` on)."""
        sent = []
        while (start := self.next_start_s()) is not None and start < t_s:
            sent.append(self._send_one(start))
        return sent

    def commit_next(self) -> Transmission:
        """Put the next frame on the wire (the caller knows nothing can be released before it starts)."""
        start = self.next_start_s()
        if start is None:
            raise ValueError("no frame is waiting")
        return self._send_one(start)

    def _send_one(self, start: float) -> Transmission:
        """The first waiting frame in arbitration order that is released by `start` wins."""
        pending = self._pending
        index = 0
        while pending[index][2] > start:
            index += 1
        _, _, release, key, arbitration_id, duration = pending.pop(index)
        self.free_at_s = start + duration
        return Transmission(key, arbitration_id, release, start, self.free_at_s)
