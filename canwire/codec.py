"""Frames to signals and back, through cantools from the DBC, with E2E protection.

Every cyclic frame carries an alive counter and a CRC-8 (SAE J1850) computed over the
frame's bytes with the CRC field zeroed, so a receiver can tell lost, repeated, stale and
corrupted frames apart. The counter and CRC signals are found by name (a per-DBC
convention given in the rig config), so another vendor's DBC only needs other names.

A frame that fails any check is counted and returned as an `RxError`; it never comes
back as signals, so it cannot reach a plant or a control law as if it were valid.

Cost: a frame is on the real-time path of every cycle, so each message's layout is worked
out once (`_Layout`) and a frame costs a few microseconds each way. Bits are still packed
by cantools' own compiled bitstruct formats (`create_encode_decode_formats`, the C
extension `bitstruct.c`) from cantools' signals and conversions; what is precomputed is
everything `Message.encode(strict=True)` and `Message.decode` rebuild per call: the signal
order, the range limits with cantools' tolerance, which ranges can be exceeded at all, the
CRC field's place, and a CRC correction table so a receiver needs one CRC pass over the
frame as received. Multiplexed and container messages take cantools' general path.
"""

from __future__ import annotations

import enum
import math
import operator
from collections import Counter
from dataclasses import dataclass, field
from typing import Iterable, Mapping

import can
import cantools
from cantools.database import EncodeError
from cantools.database.can import Message
from cantools.database.conversion import IdentityConversion
from cantools.database.utils import create_encode_decode_formats

from canwire.busfault import RESYNC_AFTER_REJECTS, BusFaultMonitor, EchoMatcher, FaultLimits
from canwire.crc8 import crc8_sae_j1850


class RxError(enum.Enum):
    UNKNOWN_ID = "unknown_id"
    WRONG_FRAME_TYPE = "wrong_frame_type"  # remote, error, ID-format or classic/FD mismatch
    WRONG_LENGTH = "wrong_length"
    UNDECODABLE = "undecodable"
    BAD_CRC = "bad_crc"
    REPEATED_COUNTER = "repeated_counter"
    STALE_COUNTER = "stale_counter"
    SKIPPED_COUNTER = "skipped_counter"
    OUT_OF_RANGE = "out_of_range"
    # a frame on one of this node's own transmit IDs that it did not send (canwire/busfault.py)
    FOREIGN_ON_OWN_ID = "foreign_on_own_id"


# The rejects of a frame whose CRC and ranges held (the sequence is checked last): a restarted
# sender's, whose content can still be read.
COUNTER_ERRORS = (RxError.REPEATED_COUNTER, RxError.STALE_COUNTER, RxError.SKIPPED_COUNTER)


@dataclass(slots=True)
class Rx:
    """A frame that passed every check: its message name and signals in DBC units.

    Not frozen: a frozen dataclass builds itself through object.__setattr__, which tripled
    the cost of every received frame; nothing holds an Rx beyond handling it.
    """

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
    socket_drops: int = 0  # frames the kernel dropped at the socket before this side read them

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
            "socket_drops": self.socket_drops,
        }


def _range_limits(signal) -> tuple[float, float]:
    """cantools' strict range with its tolerance (Message._assert_signal_values_valid)."""
    tolerance = abs(signal.scale) * 1e-6
    low = -math.inf if signal.minimum is None else signal.minimum - tolerance
    high = math.inf if signal.maximum is None else signal.maximum + tolerance
    return low, high


def _range_can_be_exceeded(signal, low: float, high: float) -> bool:
    """False if every raw value the signal's bits can hold scales into [low, high]."""
    if signal.is_float:
        return True
    if signal.is_signed:
        raw_ends = (-(1 << (signal.length - 1)), (1 << (signal.length - 1)) - 1)
    else:
        raw_ends = (0, (1 << signal.length) - 1)
    ends = [signal.conversion.raw_to_scaled(raw, False) for raw in raw_ends]  # linear: the ends bound it
    return not all(low <= value <= high for value in ends)


def _caller_signal(signal) -> tuple:
    """What encoding one signal takes, as Message.encode(strict=True) does it.

    (name, scaled -> raw, raw -> scaled or None for the identity, is_float, low, high, choices)
    """
    conversion = signal.conversion
    identity = isinstance(conversion, IdentityConversion)
    # IdentityConversion.numeric_scaled_to_raw is round() for integers: call the builtin.
    to_raw = round if identity and not conversion.is_float else conversion.numeric_scaled_to_raw
    to_scaled = None if identity else conversion.raw_to_scaled
    return (signal.name, to_raw, to_scaled, conversion.is_float, *_range_limits(signal), conversion.choices or None)


class _Layout:
    """One message as this codec encodes and checks it, worked out once from cantools' view."""

    def __init__(self, message: Message, counter_signal: str, crc_signal: str):
        self.message = message
        self.name = message.name
        signals = message.signals
        self.signal_names = frozenset(s.name for s in signals)
        self.protected = counter_signal in self.signal_names and crc_signal in self.signal_names
        self.counter_signal = counter_signal
        self.crc_signal = crc_signal
        # cantools' general path for what the precomputed one does not cover.
        self.compiled = not message.is_container and not message.is_multiplexed()
        self.frame_kind = {"is_extended_id": message.is_extended_frame, "is_fd": message.is_fd,
                           "bitrate_switch": message.is_fd and bitrate_switches(message)}

        # Encoding: the signals a caller gives (the E2E pair is this codec's), each with
        # cantools' conversions, its range limits and its value table (a listed raw value
        # is always allowed, as in cantools' strict check).
        e2e = (counter_signal, crc_signal) if self.protected else ()
        self.caller_signals = [_caller_signal(s) for s in signals if s.name not in e2e]
        # Decoding: cantools' scaling of each signal that is not the identity, and the range
        # checks that can fail at all (a 16-bit [0|65535] Statusword cannot be out of range).
        self.scalings = [
            (s.name, s.conversion.raw_to_scaled) for s in signals if not isinstance(s.conversion, IdentityConversion)
        ]
        self.range_checks = [
            (s.name, *_range_limits(s)) for s in signals if _range_can_be_exceeded(s, *_range_limits(s))
        ]

        # cantools packs big-endian signals in network order and little-endian ones in a
        # reversed frame (utils.encode_data/decode_data); a message uses one or both.
        formats = create_encode_decode_formats(signals, message.length)
        self._big = formats.big_endian if any(s.byte_order == "big_endian" for s in signals) else None
        self._little = formats.little_endian if any(s.byte_order == "little_endian" for s in signals) else None

        self.modulus = 0
        self.crc_byte: int | None = None  # the CRC's byte index when it fills one byte exactly
        self.crc_patterns: list[bytes] = []
        self.crc_correction: list[int] = []
        if self.protected:
            self._init_e2e(message)

    def _init_e2e(self, message: Message) -> None:
        counter = message.get_signal_by_name(self.counter_signal)
        crc = message.get_signal_by_name(self.crc_signal)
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
        # The frame bits of each CRC value alone, encoded by cantools (XOR the frame with CRC 0,
        # so that a multiplexer value needed to encode at all leaves no bits of its own).
        base_frame = message.encode({**zeros, self.crc_signal: 0}, scaling=False, strict=False)
        self.crc_patterns = [
            bytes(a ^ b for a, b in zip(message.encode({**zeros, self.crc_signal: value}, scaling=False, strict=False), base_frame))
            for value in range(256)
        ]
        byte_aligned = [i for i, b in enumerate(self.crc_patterns[0xFF]) if b == 0xFF]
        if len(byte_aligned) == 1 and all(p[byte_aligned[0]] == v for v, p in enumerate(self.crc_patterns)):
            self.crc_byte = byte_aligned[0]
        # A CRC is affine in the frame: crc(a ^ b) = crc(a) ^ crc(b) ^ crc(0). A frame with CRC
        # field value v is its zeroed frame XOR pattern[v], so the CRC of the zeroed frame is
        # crc(frame) ^ correction[v]: one pass over the frame as received, no zeroed copy.
        base = crc8_sae_j1850(bytes(message.length))
        self.crc_correction = [crc8_sae_j1850(p) ^ base for p in self.crc_patterns]

    # ---- bits ------------------------------------------------------------------------

    def pack(self, raw: Mapping[str, int | float]) -> bytes:
        """The frame of raw signal values, by cantools' compiled formats."""
        if self._little is None:
            return self._big.pack(raw) if self._big is not None else bytes(self.message.length)
        little = self._little.pack(raw)[::-1]
        if self._big is None:
            return little
        return bytes(map(operator.or_, self._big.pack(raw), little))

    def unpack(self, data: bytes) -> dict[str, int | float]:
        """Raw signal values of a frame of the right length."""
        if self._little is None:
            return self._big.unpack(data) if self._big is not None else {}
        little = self._little.unpack(data[::-1])
        if self._big is None:
            return little
        return {**self._big.unpack(data), **little}

    def set_crc(self, frame: bytearray, crc: int) -> None:
        """Write `crc` into the zeroed CRC field of `frame`."""
        if self.crc_byte is not None:
            frame[self.crc_byte] = crc
        else:
            for i, bits in enumerate(self.crc_patterns[crc]):
                frame[i] |= bits

    # ---- signals -----------------------------------------------------------------------

    def raw_values(self, signals: Mapping[str, float], raw: bool) -> dict[str, int | float] | None:
        """The raw values of the caller's signals, with cantools' strict checks (EncodeError).

        None for values only cantools' general path takes (choice names).
        """
        if len(signals) > len(self.caller_signals):
            extra = set(signals) - self.signal_names
            if extra:
                raise EncodeError(f"{self.name}: signals not in the message: {sorted(extra)}")
        values: dict[str, int | float] = {}
        try:
            for name, to_raw, to_scaled, is_float, low, high, choices in self.caller_signals:
                value = signals[name]
                if raw:
                    raw_value = value if is_float else round(value)
                    scaled = value if to_scaled is None else to_scaled(value, False)
                else:
                    raw_value = to_raw(value)
                    scaled = value
                if (scaled < low or scaled > high) and not (choices and raw_value in choices):
                    raise EncodeError(
                        f'Expected signal "{name}" value within [{low}, {high}] in message "{self.name}", '
                        f"but got {scaled}."
                    )
                values[name] = raw_value
        except KeyError as exc:
            raise EncodeError(f'{self.name}: the signal "{exc.args[0]}" is required for encoding.') from None
        except TypeError:
            return None  # a choice name or another non-number: cantools' general path
        return values

    def scale_in_place(self, values: dict[str, int | float]) -> dict[str, float]:
        """Raw values (a fresh dict) to DBC units, as Message.decode(decode_choices=False) gives them."""
        for name, to_scaled in self.scalings:
            values[name] = to_scaled(values[name], False)
        return values

    def out_of_range(self, signals: Mapping[str, float]) -> bool:
        for name, low, high in self.range_checks:
            value = signals.get(name)  # None: a multiplexed signal this frame does not carry
            if value is not None and (value < low or value > high):
                return True
        return False


class BusCodec:
    """Encodes the messages one side sends and validates the ones it receives."""

    def __init__(
        self,
        db: cantools.database.can.Database,
        rx: Iterable[str],
        tx: Iterable[str],
        counter_signal: str,
        crc_signal: str,
        fault_limits: FaultLimits | None = None,
        echoes_own_frames: bool = False,
    ):
        """`fault_limits`: watch for a second producer (a daemon's codec; a tool's has none).
        `echoes_own_frames`: the transport hands this node its own frames back (udp_multicast)."""
        self.db = db
        self.stats = FrameStats()
        self.monitor = None if fault_limits is None else BusFaultMonitor(fault_limits)
        self._echoes = EchoMatcher() if echoes_own_frames else None
        rx, tx = set(rx), set(tx)
        self._layouts = {
            name: _Layout(message_by_name(db, name), counter_signal, crc_signal) for name in rx | tx
        }
        self._rx_by_id = {
            (layout.message.frame_id, layout.message.is_extended_frame): layout
            for name, layout in self._layouts.items()
            if name in rx
        }
        self._tx_counter: dict[str, int] = {n: 0 for n in tx}
        self._tx_by_id = {(self._layouts[n].message.frame_id, self._layouts[n].message.is_extended_frame): n for n in tx}
        self._rx_counter: dict[str, int] = {}
        self._rx_rejects: Counter = Counter()
        self._name_by_id = {(m.frame_id, m.is_extended_frame): m.name for m in db.messages}

    def message(self, name: str) -> Message:
        return self._layouts[name].message

    def name_of(self, frame: can.Message) -> str:
        """The DBC's name for the frame's message, or its identifier in hex if the DBC has none."""
        return self._name_by_id.get((frame.arbitration_id, frame.is_extended_id), hex(frame.arbitration_id))

    # ---- sending ---------------------------------------------------------------------

    def encode(self, name: str, signals: Mapping[str, float], raw: bool = False) -> can.Message:
        """A frame of message `name`; the counter and CRC are filled in here.

        `raw=True` takes the signals as raw integers (encoder counts), bypassing scaling.
        Values outside the DBC range raise cantools.database.EncodeError: a caller that
        can exceed them must clamp first (limits are checked against the DBC at start).
        """
        layout = self._layouts[name]
        values = layout.raw_values(signals, raw) if layout.compiled else None
        if layout.protected:
            counter = self._tx_counter[name]
        if values is None:
            data = bytearray(self._encode_by_cantools(layout, signals, raw))
        else:
            if layout.protected:
                values[layout.counter_signal] = counter
                values[layout.crc_signal] = 0
            try:
                data = bytearray(layout.pack(values))
            except (OverflowError, ValueError, TypeError) as exc:  # fits the DBC range, not the bits
                raise EncodeError(f"{name}: {exc}") from None
        if layout.protected:
            layout.set_crc(data, crc8_sae_j1850(data))
            self._tx_counter[name] = (counter + 1) % layout.modulus  # only once the frame is built
        self.stats.tx[name] += 1
        if self._echoes is not None:
            self._echoes.sent(layout.message.frame_id, data)
        return can.Message(arbitration_id=layout.message.frame_id, data=data, **layout.frame_kind)

    def restart(self, tx: Iterable[str] = (), rx: Iterable[str] = ()) -> None:
        """A node restarted (CiA 301 reset): the alive counters of its messages `tx` start at 0
        again, and those of the messages `rx` of a node that restarted are forgotten, so that
        its first frame is taken as a first frame, not rejected as a stale counter."""
        for name in tx:
            self._tx_counter[name] = 0
        for name in rx:
            self._rx_counter.pop(name, None)
            self._rx_rejects.pop(name, None)

    @property
    def bus_fault(self) -> str | None:
        """The first bus fault seen (a second producer), or None."""
        return None if self.monitor is None else self.monitor.fault

    def _encode_by_cantools(self, layout: _Layout, signals: Mapping[str, float], raw: bool) -> bytes:
        """cantools' strict encode (multiplexed messages, choice names), CRC field zeroed."""
        values = dict(signals)
        if layout.protected:
            values[layout.counter_signal] = self._tx_counter[layout.name]
            values[layout.crc_signal] = 0
        return layout.message.encode(values, scaling=not raw, strict=True)

    # ---- receiving -------------------------------------------------------------------

    def decode(self, frame: can.Message, raw: bool = False) -> Rx | RxError | None:
        """Signals of a valid frame, the reason a frame is rejected, or None if not ours."""
        if frame.is_error_frame or frame.is_remote_frame:  # no producer's data: never a second producer
            return self._reject(frame, RxError.WRONG_FRAME_TYPE)
        layout = self._rx_by_id.get((frame.arbitration_id, frame.is_extended_id))
        if layout is None:
            own = self._tx_by_id.get((frame.arbitration_id, frame.is_extended_id))
            if own is not None:
                return self._on_own_id(frame, own)
            if (frame.arbitration_id, not frame.is_extended_id) in self._rx_by_id:
                return self._reject(frame, RxError.WRONG_FRAME_TYPE)  # ID-format mismatch
            if self._is_known(frame):
                self.stats.ignored[self.db.get_message_by_frame_id(frame.arbitration_id).name] += 1
                return None
            return self._reject(frame, RxError.UNKNOWN_ID)
        if frame.is_fd != layout.message.is_fd:
            return self._reject(frame, RxError.WRONG_FRAME_TYPE)
        data = frame.data  # a bytearray; read here, never kept
        if len(data) != layout.message.length:
            return self._reject(frame, RxError.WRONG_LENGTH)
        try:
            if layout.compiled:
                signals = raw_values = layout.unpack(data)
                if not raw:  # in place: the E2E signals are raw integers, scaled or not
                    layout.scale_in_place(signals)
            else:  # the E2E signals are raw integers, so scaled and raw agree on them
                signals = raw_values = layout.message.decode(data, decode_choices=False, scaling=not raw)
        except Exception:  # cantools and bitstruct raise several types for bad payloads
            return self._reject(frame, RxError.UNDECODABLE)
        # The sequence is checked last: a corrupt or out-of-range frame must not move it.
        if layout.protected:
            crc = raw_values[layout.crc_signal]
            if crc8_sae_j1850(data) ^ layout.crc_correction[crc] != crc:
                return self._reject(frame, RxError.BAD_CRC)
        if not raw and layout.out_of_range(signals):  # raw counts are checked by the caller
            return self._reject(frame, RxError.OUT_OF_RANGE)
        if layout.protected:
            error = self._check_counter(layout, raw_values[layout.counter_signal])
            if error is not None:
                if self.monitor is not None and error in (RxError.STALE_COUNTER, RxError.REPEATED_COUNTER):
                    self.monitor.counter_rejected(layout.name, frame.timestamp)
                return self._reject(frame, error)
        self.stats.rx[layout.name] += 1
        return Rx(name=layout.name, signals=signals, timestamp=frame.timestamp)

    def _on_own_id(self, frame: can.Message, name: str) -> RxError | None:
        """A frame on one of this node's transmit IDs: its own echo, or another node's."""
        if self._echoes is not None and self._echoes.is_echo(frame.arbitration_id, frame.data):
            return None
        if self.monitor is not None:
            self.monitor.foreign_frame(name)
        return self._reject(frame, RxError.FOREIGN_ON_OWN_ID)

    def _is_known(self, frame: can.Message) -> bool:
        try:
            message = self.db.get_message_by_frame_id(frame.arbitration_id)
        except KeyError:
            return False
        return message.is_extended_frame == frame.is_extended_id

    def _check_counter(self, layout: _Layout, counter: int) -> RxError | None:
        name = layout.name
        last = self._rx_counter.get(name)
        error = None if last is None else _counter_error(counter, last, layout.modulus)
        # A skip means lost frames; many rejects in a row mean the sender restarted: follow it.
        if error is None or error is RxError.SKIPPED_COUNTER or self._rx_rejects[name] + 1 >= RESYNC_AFTER_REJECTS:
            self._rx_counter[name] = counter
            self._rx_rejects[name] = 0
        else:
            self._rx_rejects[name] += 1
        return error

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


def bitrate_switches(message: Message) -> bool:
    """Whether an FD message's frames switch to the data bitrate: the DBC's CANFD_BRS attribute
    (Vector's convention), on where the DBC does not say."""
    attribute = (message.dbc.attributes if message.dbc else {}).get("CANFD_BRS")
    return attribute is None or bool(attribute.value)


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


def require_e2e(db: cantools.database.can.Database, messages: Iterable[str], counter_signal: str,
                crc_signal: str) -> None:
    """Fail with one line if one of `messages` lacks the alive counter or the CRC: the codec
    would take such a message unprotected, so E2E must never be silently off (EMCY and NMT,
    which CANopen sends unprotected, are the callers' exceptions)."""
    for name in messages:
        names = {s.name for s in message_by_name(db, name).signals}
        missing = [signal for signal in (counter_signal, crc_signal) if signal not in names]
        if missing:
            raise ValueError(f"message {name!r} in the DBC has no {' and no '.join(repr(m) for m in missing)} "
                             f"signal ([e2e]): its frames would travel without E2E protection")


def load_dbc(path: str) -> cantools.database.can.Database:
    """The DBC at `path` (strict: overlapping signals are an error)."""
    try:
        return cantools.database.load_file(path, database_format="dbc", strict=True)
    except FileNotFoundError:
        raise ValueError(f"DBC file not found: {path}") from None
    except Exception as exc:
        raise ValueError(f"DBC file {path} does not parse: {exc}") from None
