"""LeanBus: the python-can interface (`interface="leanbus"`)."""

from __future__ import annotations

import logging
import select
import socket
import time
from collections import deque
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from typing import Any

import can
from can import BusABC, CanProtocol, Message
from can.typechecking import AutoDetectedConfig, CanFilters

from leanbus import wire
from leanbus.members import LOOPBACK, ChannelError, Membership, default_root, passes

log = logging.getLogger(__name__)

DEFAULT_CHANNEL = "lean0"


class LeanBus(BusABC):
    """A CAN bus between the processes of one machine, without CAN in the kernel and without a broker.

    Each bus is a UDP socket on 127.0.0.1; a frame is one cannelloni datagram sent to every
    other member of the channel (never back to its sender), found in the channel's directory.

    :param channel: the bus's name; buses of other names never hear each other
        (an absolute path is a directory of its own, to share a bus between users).
    :param receive_own_messages: also receive what this bus sends (is_rx False), as SocketCAN can.
    :param fd: accept CAN FD frames (default); without, sending one raises and received ones are dropped.
    :param batch: queue every send until :meth:`flush_tx_buffer` (see :meth:`batch` for a burst at a time).
    :param receive_buffer: the socket's receive buffer in bytes (candump's -r). By default the
        kernel's (net.core.rmem_default, as a SocketCAN socket has: 256 frames here): a
        receiver that falls behind has at most that many frames queued (what comes while it
        is full is dropped), not seconds of stale ones. A recorder that must not lose a frame
        asks for more.
    :param can_filters: python-can filters, applied in software by BusABC, and published to the
        senders, which send this bus no datagram none of whose frames passes (SocketCAN filters
        in the kernel: a filtered-out frame never wakes the socket).
    """

    def __init__(
        self,
        channel: str = DEFAULT_CHANNEL,
        can_filters: CanFilters | None = None,
        receive_own_messages: bool = False,
        fd: bool = True,
        batch: bool = False,
        receive_buffer: int | None = None,
        **kwargs: Any,
    ) -> None:
        channel = str(channel or DEFAULT_CHANNEL)
        self._channel = channel
        self._can_protocol = CanProtocol.CAN_FD if fd else CanProtocol.CAN_20
        self._receive_own = receive_own_messages
        self._always_batch = batch
        self._batch_depth = 0
        self._tx_frames: list[bytes] = []
        self._tx_stamps: list[float] = []
        self._tx_ids: list[tuple[int, bool]] = []  # the queued frames' (arbitration_id, is_extended_id)
        self._tx_bytes = 0
        self._seq = 0
        self._pending: deque[Message] = deque()
        self._last_stamp = 0.0
        self._tag = wire.channel_tag(channel)
        self._tail = wire.tail(self._tag)
        self._buffer = bytearray(wire.MAX_DATAGRAM)
        self._sock = self._open_socket(receive_buffer)
        self._port: int = self._sock.getsockname()[1]
        self._poller = _Poller(self._sock)
        try:
            self._members = Membership(channel, self._port)
            self._members.join()
        except (ChannelError, OSError) as exc:
            self._sock.close()
            raise can.CanInitializationError(f"leanbus channel {channel!r}: {exc}") from exc
        self.channel_info = f"leanbus channel {channel} ({self._members.directory})"
        try:
            super().__init__(channel, can_filters=can_filters, **kwargs)
        except BaseException:
            self._members.leave()
            self._sock.close()
            raise

    @staticmethod
    def _open_socket(receive_buffer: int | None) -> socket.socket:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            if receive_buffer:
                _set_receive_buffer(sock, int(receive_buffer))
            sock.bind((LOOPBACK, 0))
            sock.setblocking(False)  # recv waits in poll(); loopback sends never block
        except OSError as exc:
            sock.close()
            raise can.CanInitializationError(f"leanbus: cannot open a UDP socket on {LOOPBACK}: {exc}") from exc
        return sock

    @property
    def channel(self) -> str:
        return self._channel

    @property
    def port(self) -> int:
        """This bus's UDP port on 127.0.0.1: where the other members send to it."""
        return self._port

    # ---- sending -------------------------------------------------------------------------

    def send(self, msg: Message, timeout: float | None = None) -> None:
        """Send at once, or queue while batching. `timeout` is accepted and unused: a loopback
        send does not wait for its receivers (a full receiver drops, as on SocketCAN)."""
        if self._is_shutdown:
            raise can.CanOperationError("leanbus: cannot send on a bus that is shut down")
        if msg.is_fd and self._can_protocol is not CanProtocol.CAN_FD:
            raise can.CanOperationError("cannot send a CAN FD frame on a leanbus opened with fd=False")
        stamp = time.time()
        if self._always_batch or self._batch_depth:
            self._queue(wire.encode_frame(msg), stamp, (msg.arbitration_id, msg.is_extended_id))
        else:
            self._seq = (self._seq + 1) & 0xFF
            self._transmit(wire.encode_one(msg, stamp, self._seq, self._tail), ((msg.arbitration_id, msg.is_extended_id),))

    @contextmanager
    def batch(self) -> Iterator[LeanBus]:
        """`with bus.batch(): bus.send(a); bus.send(b)`: the burst leaves as one datagram on exit
        (or at an earlier flush_tx_buffer()), each frame keeping its order and its send time."""
        self._batch_depth += 1
        try:
            yield self
        finally:
            self._batch_depth -= 1
            if not self._batch_depth and not self._always_batch:
                self.flush_tx_buffer()

    def flush_tx_buffer(self) -> None:
        """Send the queued burst now, as one datagram (several past wire.MAX_DATAGRAM).

        python-can documents this method as *discarding* queued frames; here it transmits
        them (as cannelloni flushes its buffer). Frames queue only while the caller batches,
        so no other tool's frames are sent by surprise. Nothing queued: nothing sent."""
        if not self._tx_frames:
            return
        datagram = wire.encode_batch(self._tx_frames, self._tx_stamps, self._next_seq(), self._tail)
        ids = self._tx_ids
        self._tx_frames, self._tx_stamps, self._tx_ids, self._tx_bytes = [], [], [], 0
        self._transmit(datagram, ids)

    def _queue(self, frame: bytes, stamp: float, frame_id: tuple[int, bool]) -> None:
        if wire.batch_size(self._tx_bytes + len(frame), len(self._tx_frames) + 1) > wire.MAX_DATAGRAM:
            self.flush_tx_buffer()
        self._tx_frames.append(frame)
        self._tx_stamps.append(stamp)
        self._tx_ids.append(frame_id)
        self._tx_bytes += len(frame)

    def _next_seq(self) -> int:
        self._seq = (self._seq + 1) & 0xFF
        return self._seq

    def _transmit(self, datagram: bytes, ids: Sequence[tuple[int, bool]]) -> None:
        """The datagram to every member whose filters pass one of its frames (`ids`)."""
        members = self._members
        now = time.monotonic()
        if members.due(now):
            members.refresh(now)
        failed: list[str] = []
        for address, filters in zip(members.peers, members.peer_filters):
            if filters is not None and not any(passes(filters, *frame_id) for frame_id in ids):
                continue
            try:
                self._sock.sendto(datagram, address)
            except OSError as exc:
                failed.append(f"port {address[1]}: {exc}")
        if self._receive_own:
            self._sock.sendto(datagram, (LOOPBACK, self._port))
        if failed:
            raise can.CanOperationError(f"leanbus send failed for {', '.join(failed)}")

    def _apply_filters(self, filters: CanFilters | None) -> None:
        """Publish the filters to the senders (BusABC still applies them to what arrives: a
        batch may carry frames they do not pass)."""
        published = None if not filters else [(f["can_id"], f["can_mask"], f.get("extended")) for f in filters]
        try:
            self._members.publish_filters(published)
        except OSError as exc:  # the senders then send us everything: slower, never wrong
            log.warning("leanbus %s: filters not published: %s", self._channel, exc)

    # ---- receiving -----------------------------------------------------------------------

    def _recv_internal(self, timeout: float | None) -> tuple[Message | None, bool]:
        if self._pending:
            return self._pending.popleft(), False
        try:
            size, own = self._read_own() if self._receive_own else (self._sock.recv_into(self._buffer), False)
        except BlockingIOError:
            received = self._wait_and_read(timeout)
            if received is None:
                return None, False
            size, own = received
        try:
            messages = wire.decode(self._buffer, size, self._tag, self._channel)
        except wire.WireError as exc:
            log.debug("leanbus %s: dropped a datagram: %s", self._channel, exc)
            return None, False
        return self._deliver(messages, own), False

    def _wait_and_read(self, timeout: float | None) -> tuple[int, bool] | None:
        """Nothing was waiting: poll for up to `timeout`, then read (None on timeout)."""
        if timeout == 0 or not self._poller.wait(timeout):
            return None
        try:
            return self._read_own() if self._receive_own else (self._sock.recv_into(self._buffer), False)
        except BlockingIOError:
            return None

    def _read_own(self) -> tuple[int, bool]:
        """One datagram into the buffer: its size, and whether this bus sent it."""
        size, (_host, port) = self._sock.recvfrom_into(self._buffer)
        return size, port == self._port

    def _deliver(self, messages: list[Message], own: bool) -> Message | None:
        """The first frame now, the rest queued in order."""
        if own or len(messages) != 1 or self._can_protocol is not CanProtocol.CAN_FD:
            messages = self._screen(messages, own)
            if not messages:
                return None
            self._pending.extend(messages[1:])
            return messages[0]
        msg = messages[0]  # the common case: one frame from another bus
        if msg.timestamp < self._last_stamp:
            msg.timestamp = self._last_stamp
        self._last_stamp = msg.timestamp
        return msg

    def _screen(self, messages: list[Message], own: bool) -> list[Message]:
        """FD frames reach only an FD bus; stamps never go backwards at a receiver (two
        senders' frames may cross by a few us between stamping and sending)."""
        fd = self._can_protocol is CanProtocol.CAN_FD
        kept = []
        for msg in messages:
            if msg.is_fd and not fd:
                continue
            msg.is_rx = not own
            if msg.timestamp < self._last_stamp:
                msg.timestamp = self._last_stamp
            self._last_stamp = msg.timestamp
            kept.append(msg)
        return kept

    # ---- lifecycle -----------------------------------------------------------------------

    def fileno(self) -> int:
        return self._sock.fileno()

    def shutdown(self) -> None:
        """Send what is queued, leave the channel (our file goes, and the directory once empty),
        close the socket. Safe to call twice."""
        if self._is_shutdown:
            return
        try:
            self.flush_tx_buffer()
        except can.CanError as exc:
            log.warning("leanbus %s: queued frames lost at shutdown: %s", self._channel, exc)
        finally:
            super().shutdown()
            self._members.leave()
            self._sock.close()

    @staticmethod
    def _detect_available_configs() -> list[AutoDetectedConfig]:
        root = default_root()
        if not root.is_dir():
            return []
        return [{"interface": "leanbus", "channel": entry.name} for entry in sorted(root.iterdir()) if entry.is_dir()]


def _set_receive_buffer(sock: socket.socket, size: int) -> None:
    """As candump -r: past net.core.rmem_max where allowed (CAP_NET_ADMIN), else up to it."""
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUFFORCE, size)
    except (PermissionError, AttributeError):
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, size)


class _Poller:
    """Wait for one socket to become readable. select(), not poll(): poll() counts in whole
    milliseconds (rounded up), and a 1 kHz loop's recv(0.0002) must not sleep 1 ms."""

    def __init__(self, sock: socket.socket) -> None:
        self._fds = [sock.fileno()]

    def wait(self, timeout: float | None) -> bool:
        return bool(select.select(self._fds, [], [], timeout)[0])
