"""leanbus: a CAN bus between the processes of one machine, for hosts without SocketCAN.

A python-can interface (`can.Bus(interface="leanbus", channel="lean0")`, registered through the
`can.interface` entry point), so python-can's tools (can.logger, can.viewer, can.player,
can.bridge) run on it unchanged. No daemon: every bus is a peer.

Design, and why:

- **Transport: one UDP socket per bus on 127.0.0.1, a datagram sent to each other member.**
  A sender never addresses itself, so no process receives, or is woken by, its own frames
  (SocketCAN's default). AF_UNIX datagram sockets are a little cheaper (1-2 us per frame, see
  benchmarks/leanbus_benchmark.py) and would detect dead peers for free, but the kernel
  queues at most net.unix.max_dgram_qlen datagrams per receiver (10 on this machine, 512
  where systemd sets it): a burst of 11 unbatched frames to a receiver still waking up
  blocks the sender or loses frames (measured: in 12-frame bursts, 4-8 % of non-blocking
  sends failed). A UDP receiver queues what its buffer holds (256 frames by default, more on
  request) and senders never wait, as on SocketCAN.
- **Membership: a directory per channel with one flock()ed file per member, named by its
  port** (members.py). Two channels are two directories, so they never hear each other;
  a crashed member's file is found (its lock is free) and removed by the next sender's sweep.
  Datagrams also carry a channel tag, so a port reused by another channel within that
  second cannot cross-talk.
- **Datagram: cannelloni's UDP format (version 2)** (wire.py), so Wireshark's cannelloni
  dissector reads the traffic and a cannelloni peer could parse it; plus a trailer cannelloni
  ignores, with each frame's send time (kept through a batch) and the channel tag.
  socketcand was the other candidate: its ASCII protocol over TCP to a daemon would cost a
  broker and text formatting per frame, which is what this bus exists to avoid.
- **Batching: `with bus.batch(): ...` or `LeanBus(batch=True)` queue sends; `flush_tx_buffer()`
  sends the queue as one datagram** (as cannelloni batches). A plain `send()` goes at once.
- **Timestamps** are the sender's time.time() at send() (at queueing, in a batch), never
  earlier than the previous frame's at the same receiver.
"""

from leanbus.bus import DEFAULT_CHANNEL, LeanBus
from leanbus.members import ChannelError, channel_directory, default_root

__all__ = ["DEFAULT_CHANNEL", "ChannelError", "LeanBus", "channel_directory", "default_root"]
