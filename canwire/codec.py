"""Frames to signals and back, through cantools from the DBC, with E2E protection.

Every cyclic frame carries an alive counter and a CRC-8 (SAE J1850) computed over the
frame's bytes with the CRC field zeroed, so a receiver can tell lost, repeated, stale and
corrupted frames apart. The counter and CRC signals are found by name (a per-DBC
convention given in the rig config), so another vendor's DBC only needs other names.

A frame that fails any check is counted and returned as an `RxError`; it never comes
back as signals, so it cannot reach a plant or a control law as if it were valid.
"""

from __future__ import annotations

import enum
from collections import Counter
from dataclasses import dataclass, field
from typing import Iterable, Mapping

import can
import cantools
from cantools.database.can import Message

from canwire.crc8 import crc8_sae_j1850

# Consecutive rejected counters after which a receiver re-synchronises to the sender
# (a sender that restarted); fewer than this and a single stale frame cannot steal the sequence.
RESYNC_AFTER_REJECTS = 3


class RxError(enum.Enum):
    UNKNOWN_ID = "unknown_id"
    WRONG_FRAME_TYPE = "wrong_frame_type"  # remote, error, FD or ID-format mismatch
    WRONG_LENGTH = "wrong_length"
    UNDECODABLE = "undecodable"
    BAD_CRC = "bad_crc"
    REPEATED_COUNTER = "repeated_counter"
    STALE_COUNTER = "stale_counter"
    SKIPPED_COUNTER = "skipped_counter"
    OUT_OF_RANGE = "out_of_range"


@dataclass(frozen=True)
class Rx:
    """A frame that passed every check: its message name and signals in DBC units."""

    name: str
    signals: Mapping[str, float]
    timestamp: float


@dataclass
class FrameStats:
    """Per-message frame counts and per-kind error counts, for results and logs."""

    tx: Counter = field(default_factory=Counter)
    rx: Counter = field(default_factory=Counter)
    ignored: Counter = field(default_factory=Counter)  # known IDs this side does not listen to
    errors: Counter = field(default_factory=Counter)  # by RxError value
    errors_by_id: Counter = field(default_factory=Counter)  # by "0x1ab"

    def as_dict(self) -> dict:
        return {
            "tx": dict(self.tx),
            "rx": dict(self.rx),
            "ignored": dict(self.ignored),
            "errors": dict(self.errors),
            "errors_by_id": dict(self.errors_by_id),
            "tx_total": sum(self.tx.values()),
            "rx_total": sum(self.rx.values()),
            "errors_total": sum(self.errors.values()),
        }


class _E2ESlot:
    """E2E layout of one message: where its counter and CRC live and the counter's modulus."""

    def __init__(self, message: Message, counter_signal: str, crc_signal: str):
        names = {s.name for s in message.signals}
        self.protected = counter_signal in names and crc_signal in names
        self.counter_signal = counter_signal
        self.crc_signal = crc_signal
        self.modulus = 0
        self.crc_mask = bytes(message.length)
        self.crc_patterns: list[bytes] = []
        if not self.protected:
            return
        counter = message.get_signal_by_name(counter_signal)
        crc = message.get_signal_by_name(crc_signal)
        for sig in (counter, crc):
            if sig.scale != 1 or sig.offset != 0 or sig.is_float:
                raise ValueError(f"{message.name}.{sig.name}: E2E signals must be raw integers")
        if crc.length != 8:
            raise ValueError(f"{message.name}.{crc.name}: CRC-8 needs an 8-bit signal, not {crc.length}")
        self.modulus = 1 << counter.length
        zeros = {s.name: 0 for s in message.signals}
        for sig in message.signals:  # a multiplexed message: any multiplexer value it defines
            if sig.is_multiplexer:
                zeros[sig.name] = min(i for s in message.signals if s.multiplexer_signal == sig.name for i in s.multiplexer_ids)
        # The frame bits of each CRC value alone: the sender ORs one into the frame it encoded
        # with CRC = 0, so a frame is encoded once, and the receiver masks the field out.
        base = message.encode({**zeros, crc_signal: 0}, scaling=False, strict=False)
        self.crc_patterns = [
            bytes(a ^ b for a, b in zip(message.encode({**zeros, crc_signal: value}, scaling=False, strict=False), base))
            for value in range(256)
        ]
        self.crc_mask = self.crc_patterns[0xFF]


class BusCodec:
    """Encodes the messages one side sends and validates the ones it receives."""

    def __init__(
        self,
        db: cantools.database.can.Database,
        rx: Iterable[str],
        tx: Iterable[str],
        counter_signal: str,
        crc_signal: str,
    ):
        self.db = db
        self.stats = FrameStats()
        self._messages: dict[str, Message] = {}
        self._slots: dict[str, _E2ESlot] = {}
        for name in set(rx) | set(tx):
            self._messages[name] = message_by_name(db, name)
            self._slots[name] = _E2ESlot(self._messages[name], counter_signal, crc_signal)
        self._rx_by_id = {
            (self._messages[n].frame_id, self._messages[n].is_extended_frame): n for n in set(rx)
        }
        self._tx_counter: dict[str, int] = {n: 0 for n in tx}
        self._rx_counter: dict[str, int] = {}
        self._rx_rejects: Counter = Counter()

    def message(self, name: str) -> Message:
        return self._messages[name]

    # ---- sending ---------------------------------------------------------------------

    def encode(self, name: str, signals: Mapping[str, float], raw: bool = False) -> can.Message:
        """A frame of message `name`; the counter and CRC are filled in here.

        `raw=True` takes the signals as raw integers (encoder counts), bypassing scaling.
        Values outside the DBC range raise cantools.database.EncodeError: a caller that
        can exceed them must clamp first (limits are checked against the DBC at start).
        """
        message = self._messages[name]
        slot = self._slots[name]
        values = dict(signals)
        if slot.protected:
            counter = self._tx_counter[name]
            values[slot.counter_signal] = counter
            values[slot.crc_signal] = 0
        data = message.encode(values, scaling=not raw, strict=True)
        if slot.protected:
            self._tx_counter[name] = (counter + 1) % slot.modulus  # only once the frame is built
            pattern = slot.crc_patterns[crc8_sae_j1850(data)]
            data = bytes(b | p for b, p in zip(data, pattern))
        self.stats.tx[name] += 1
        return can.Message(
            arbitration_id=message.frame_id,
            is_extended_id=message.is_extended_frame,
            data=data,
            is_fd=False,
        )

    # ---- receiving -------------------------------------------------------------------

    def decode(self, frame: can.Message, raw: bool = False) -> Rx | RxError | None:
        """Signals of a valid frame, the reason a frame is rejected, or None if not ours."""
        key = (frame.arbitration_id, frame.is_extended_id)
        name = self._rx_by_id.get(key)
        if name is None:
            if (frame.arbitration_id, not frame.is_extended_id) in self._rx_by_id:
                return self._reject(frame, RxError.WRONG_FRAME_TYPE)  # ID-format mismatch
            if self._is_known(frame):
                self.stats.ignored[self.db.get_message_by_frame_id(frame.arbitration_id).name] += 1
                return None
            return self._reject(frame, RxError.UNKNOWN_ID)
        if frame.is_remote_frame or frame.is_error_frame or frame.is_fd:
            return self._reject(frame, RxError.WRONG_FRAME_TYPE)
        message = self._messages[name]
        data = bytes(frame.data)
        if len(data) != message.length:
            return self._reject(frame, RxError.WRONG_LENGTH)
        try:
            signals = message.decode(data, decode_choices=False, scaling=not raw, allow_excess=False)
        except Exception:  # cantools raises several types for bad payloads
            return self._reject(frame, RxError.UNDECODABLE)
        # The sequence is checked last: a corrupt or out-of-range frame must not move it.
        error = (
            self._check_crc(name, data, signals)
            or self._check_range(message, signals, raw)
            or self._check_counter(name, signals)
        )
        if error is not None:
            return self._reject(frame, error)
        self.stats.rx[name] += 1
        return Rx(name=name, signals=signals, timestamp=frame.timestamp)

    def _is_known(self, frame: can.Message) -> bool:
        try:
            message = self.db.get_message_by_frame_id(frame.arbitration_id)
        except KeyError:
            return False
        return message.is_extended_frame == frame.is_extended_id

    def _check_crc(self, name: str, data: bytes, signals: Mapping[str, float]) -> RxError | None:
        slot = self._slots[name]
        if not slot.protected:
            return None
        zeroed = bytes(b & ~m & 0xFF for b, m in zip(data, slot.crc_mask))
        return None if crc8_sae_j1850(zeroed) == int(signals[slot.crc_signal]) else RxError.BAD_CRC

    def _check_counter(self, name: str, signals: Mapping[str, float]) -> RxError | None:
        slot = self._slots[name]
        if not slot.protected:
            return None
        counter = int(signals[slot.counter_signal])
        last = self._rx_counter.get(name)
        error = None if last is None else _counter_error(counter, last, slot.modulus)
        # A skip means lost frames; many rejects in a row mean the sender restarted: follow it.
        if error in (None, RxError.SKIPPED_COUNTER) or self._rx_rejects[name] + 1 >= RESYNC_AFTER_REJECTS:
            self._rx_counter[name] = counter
            self._rx_rejects[name] = 0
        else:
            self._rx_rejects[name] += 1
        return error

    def _check_range(self, message: Message, signals: Mapping[str, float], raw: bool) -> RxError | None:
        if raw:
            return None  # raw counts are checked by the caller against scaled limits
        for sig in message.signals:
            value = signals.get(sig.name)
            if value is None:
                continue  # a multiplexed signal that this frame's multiplexer value does not carry
            tolerance = abs(sig.scale) * 1e-6
            if sig.minimum is not None and value < sig.minimum - tolerance:
                return RxError.OUT_OF_RANGE
            if sig.maximum is not None and value > sig.maximum + tolerance:
                return RxError.OUT_OF_RANGE
        return None

    def _reject(self, frame: can.Message, error: RxError) -> RxError:
        self.stats.errors[error.value] += 1
        self.stats.errors_by_id[hex(frame.arbitration_id)] += 1
        return error


def _counter_error(counter: int, last: int, modulus: int) -> RxError | None:
    delta = (counter - last) % modulus
    if delta == 1:
        return None
    if delta == 0:
        return RxError.REPEATED_COUNTER
    if delta > modulus // 2:
        return RxError.STALE_COUNTER
    return RxError.SKIPPED_COUNTER


def message_by_name(db: cantools.database.can.Database, name: str) -> Message:
    """The DBC message `name`, or a ValueError that says which DBC lacks it."""
    try:
        return db.get_message_by_name(name)
    except KeyError:
        raise ValueError(f"message {name!r} is not in the DBC") from None


def require_signal(db: cantools.database.can.Database, message: str, signal: str) -> None:
    """Fail with one line if the DBC's `message` has no `signal`."""
    if signal not in {s.name for s in message_by_name(db, message).signals}:
        raise ValueError(f"message {message!r} in the DBC has no signal {signal!r}")


def load_dbc(path: str) -> cantools.database.can.Database:
    """The DBC at `path` (strict: overlapping signals are an error)."""
    try:
        return cantools.database.load_file(path, database_format="dbc", strict=True)
    except FileNotFoundError:
        raise ValueError(f"DBC file not found: {path}") from None
    except Exception as exc:
        raise ValueError(f"DBC file {path} does not parse: {exc}") from None
