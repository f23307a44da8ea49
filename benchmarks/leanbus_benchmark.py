"""leanbus benchmark: what a frame costs on the lean bus, beside the raw socket floor and udp_multicast.

Not a test: it asserts nothing and prints figures, all measured in the same run (this machine's
timing is noisy; compare the lines of one run, not runs of different days).

- per-frame cost: one process sends a frame on one bus and receives it on a second bus of the
  same channel, many times; min and median of the repetitions, in us per frame. This is the
  CPU a frame costs its sender and its receiver together, without the scheduler's wake-ups.
  The raw floors send the lean bus's datagram (same layout, struct-packed, no can.Message)
  over a bare socket. udp_multicast's line includes reading back its own frame, which every
  udp_multicast member receives and must read.
- ping-pong: a frame to a second process and its answer back, p50 / p99 / max, in us: the
  per-frame cost plus two wake-ups (on this VM, waking a halted vCPU costs tens of us, paid
  inside the sender's sendto). Beside it, the pinger's CPU time per round trip (process_time,
  kernel work included).

    python benchmarks/leanbus_benchmark.py [--frames 5000] [--repeats 15] [--pings 3000] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import random
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from contextlib import ExitStack
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))  # run from a checkout without an install, too

import can  # noqa: E402

from leanbus import wire  # noqa: E402

PING_ID, PONG_ID = 0x7A0, 0x7A1
PAYLOAD = bytes(range(8))
TAIL = wire.tail(wire.channel_tag("bench"))
PING_TIMEOUT_S = 1.0
WARMUP_PINGS = 200


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="leanbus_benchmark", description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=5000, help="frames per repetition (default 5000)")
    parser.add_argument("--repeats", type=int, default=15, help="repetitions of the per-frame loop (default 15)")
    parser.add_argument("--pings", type=int, default=3000, help="ping-pong round trips per transport (default 3000)")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    parser.add_argument("--echo", nargs=2, metavar=("KIND", "WHERE"), help=argparse.SUPPRESS)
    return parser


# ---- the transports, as (send bytes-or-frame, receive) pairs ---------------------------------


def raw_datagram(can_id: int, seq: int) -> bytes:
    """The lean bus's one-frame datagram, packed by hand: the floor has the same bytes to move."""
    return wire.ONE_CLASSIC.pack(2, 0, seq, 1, can_id, len(PAYLOAD)) + PAYLOAD + wire.STAMP.pack(time.time()) + TAIL


def raw_decode(buf: bytearray, size: int) -> tuple[int, bytes, float]:
    _v, _op, _seq, _count, can_id, length = wire.ONE_CLASSIC.unpack_from(buf, 0)
    data = bytes(buf[10:10 + length])
    (stamp,) = wire.STAMP.unpack_from(buf, 10 + length)
    return can_id, data, stamp


class RawSocket:
    """A bare datagram socket on loopback (UDP) or in a temporary directory (AF_UNIX)."""

    def __init__(self, family: socket.AddressFamily, address: object) -> None:
        self.sock = socket.socket(family, socket.SOCK_DGRAM)
        self.sock.bind(address)
        self.sock.settimeout(PING_TIMEOUT_S)
        self.address = self.sock.getsockname()
        self.buf = bytearray(wire.MAX_DATAGRAM)

    def send_to(self, data: bytes, address: object) -> None:
        self.sock.sendto(data, address)

    def receive(self) -> tuple[int, bytes, float] | None:
        try:
            size = self.sock.recv_into(self.buf)
        except TimeoutError:
            return None
        return raw_decode(self.buf, size)

    def close(self) -> None:
        self.sock.close()
        if isinstance(self.address, str):
            os.unlink(self.address)


def raw_pair(kind: str, tmp: Path) -> tuple[RawSocket, RawSocket]:
    if kind == "unix":
        return RawSocket(socket.AF_UNIX, str(tmp / "a")), RawSocket(socket.AF_UNIX, str(tmp / "b"))
    return RawSocket(socket.AF_INET, ("127.0.0.1", 0)), RawSocket(socket.AF_INET, ("127.0.0.1", 0))


def fresh_udp() -> tuple[str, int]:
    rng = random.SystemRandom()
    return f"239.{rng.randint(1, 254)}.{rng.randint(1, 254)}.{rng.randint(1, 254)}", rng.randint(20000, 60000)


def open_bus(kind: str, where: str) -> can.BusABC:
    if kind == "udp_multicast":
        group, port = where.rsplit(":", 1)
        return can.Bus(interface="udp_multicast", channel=group, port=int(port))
    return can.Bus(interface="leanbus", channel=where)


def fresh_where(kind: str) -> str:
    if kind == "udp_multicast":
        return "%s:%d" % fresh_udp()
    return f"bench-{os.getpid()}-{random.SystemRandom().randrange(1 << 30)}"


# ---- per-frame cost --------------------------------------------------------------------------


def round_robin(loops: dict[str, Callable[[int], None]], frames: int, repeats: int) -> dict:
    """Each loop once per repetition, in turn, so a load that drifts during the run hits all
    of them alike; min and median per frame over the repetitions."""
    for loop in loops.values():
        loop(min(frames, 500))  # warm up
    costs: dict[str, list[float]] = {key: [] for key in loops}
    for _ in range(repeats):
        for key, loop in loops.items():
            start = time.perf_counter()
            loop(frames)
            costs[key].append((time.perf_counter() - start) / frames)
    return {key: {"min_s": min(c), "median_s": statistics.median(c)} for key, c in costs.items()}


def raw_loop(a: RawSocket, b: RawSocket) -> Callable[[int], None]:
    def loop(n: int) -> None:
        for i in range(n):
            a.send_to(raw_datagram(0x100, i & 0xFF), b.address)
            if b.receive() is None:
                raise RuntimeError("raw floor: a datagram was lost")
    return loop


def bus_loop(a: can.BusABC, b: can.BusABC, own_echo: bool) -> Callable[[int], None]:
    msg = can.Message(arbitration_id=0x100, data=PAYLOAD, is_extended_id=False)

    def loop(n: int) -> None:
        for _ in range(n):
            a.send(msg)
            if b.recv(PING_TIMEOUT_S) is None or (own_echo and a.recv(PING_TIMEOUT_S) is None):
                raise RuntimeError("a frame was lost")
    return loop


def burst_loop(a: can.BusABC, b: can.BusABC, burst: int) -> Callable[[int], None]:
    messages = [can.Message(arbitration_id=0x181 + k, data=PAYLOAD, is_extended_id=False) for k in range(burst)]

    def loop(n: int) -> None:
        for _ in range(n // burst):
            with a.batch():
                for msg in messages:
                    a.send(msg)
            for _ in messages:
                if b.recv(PING_TIMEOUT_S) is None:
                    raise RuntimeError("a batched frame was lost")
    return loop


def per_frame_figures(frames: int, repeats: int) -> dict:
    with tempfile.TemporaryDirectory(prefix="leanbus-bench-") as tmp, ExitStack() as stack:
        loops = {}
        for kind in ("udp", "unix"):
            a, b = raw_pair(kind, Path(tmp))
            stack.callback(a.close), stack.callback(b.close)
            loops[f"raw_{kind}_floor"] = raw_loop(a, b)
        for kind in ("leanbus", "udp_multicast"):
            where = fresh_where(kind)
            a, b = open_bus(kind, where), open_bus(kind, where)
            stack.callback(a.shutdown), stack.callback(b.shutdown)
            loops[kind] = bus_loop(a, b, own_echo=kind == "udp_multicast")
            if kind == "leanbus":
                loops["leanbus_batch7"] = burst_loop(a, b, 7)
        return round_robin(loops, frames, repeats)


# ---- ping-pong between two processes ---------------------------------------------------------


def echo(kind: str, where: str) -> int:
    """The far side: answer each ping with a pong of the same data, until SIGTERM."""
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))  # unwinds through bus.shutdown()
    if kind in ("udp", "unix"):
        family = socket.AF_UNIX if kind == "unix" else socket.AF_INET
        side = RawSocket(family, where if kind == "unix" else ("127.0.0.1", 0))
        print(json.dumps(side.address), flush=True)
        side.sock.settimeout(None)
        while True:
            size, sender = side.sock.recvfrom_into(side.buf)
            can_id, data, _ = raw_decode(side.buf, size)
            if can_id == PING_ID:
                side.sock.sendto(wire.ONE_CLASSIC.pack(2, 0, 0, 1, PONG_ID, len(data)) + data
                                 + wire.STAMP.pack(time.time()) + TAIL, sender)
    bus = open_bus(kind, where)
    print(json.dumps(where), flush=True)
    try:
        while True:
            msg = bus.recv()
            if msg.arbitration_id == PING_ID:
                bus.send(can.Message(arbitration_id=PONG_ID, data=msg.data, is_extended_id=False))
    finally:
        bus.shutdown()


def distribution(samples: list[float]) -> dict:
    ordered = sorted(samples)
    return {"p50_s": ordered[len(ordered) // 2], "p99_s": ordered[min(len(ordered) - 1, int(0.99 * len(ordered)))],
            "max_s": ordered[-1], "count": len(ordered)}


PING_ROUNDS = 10  # the pings of each transport, in this many interleaved rounds


def ping_pongs(kinds: tuple[str, ...], pings: int, tmp: Path) -> dict:
    """Every transport's echo up at once, then the pings in rounds, transport after transport."""
    with ExitStack() as stack:
        pingers = {kind: _pinger(kind, tmp, stack) for kind in kinds}
        for ping, _ in pingers.values():
            for i in range(WARMUP_PINGS):
                ping(i)
        rtts: dict[str, list[float | None]] = {kind: [] for kind in kinds}
        cpu = dict.fromkeys(kinds, 0.0)
        for _ in range(PING_ROUNDS):
            for kind, (ping, _) in pingers.items():
                start = time.process_time()
                rtts[kind] += [ping(i) for i in range(pings // PING_ROUNDS)]
                cpu[kind] += time.process_time() - start
    return {kind: _ping_figures(rtts[kind], cpu[kind]) for kind in kinds}


def _pinger(kind: str, tmp: Path, stack: ExitStack) -> Pinger:
    where = str(tmp / "echo") if kind == "unix" else ("127.0.0.1" if kind == "udp" else fresh_where(kind))
    child = subprocess.Popen([sys.executable, str(Path(__file__).resolve()), "--echo", kind, where],
                             stdout=subprocess.PIPE, text=True)
    stack.callback(child.wait)
    stack.callback(child.terminate)
    far = json.loads(child.stdout.readline())
    ping, close = _raw_pinger(kind, far, tmp) if kind in ("udp", "unix") else _bus_pinger(kind, where)
    stack.callback(close)
    return ping, close


def _ping_figures(rtts: list[float | None], cpu_s: float) -> dict:
    answered = [r for r in rtts if r is not None]
    return {**distribution(answered), "lost": len(rtts) - len(answered), "pinger_cpu_per_ping_s": cpu_s / len(rtts)}


Pinger = tuple[Callable[[int], float | None], Callable[[], None]]  # one round trip, and the clean-up


def _raw_pinger(kind: str, far: object, tmp: Path) -> Pinger:
    family = socket.AF_UNIX if kind == "unix" else socket.AF_INET
    side = RawSocket(family, str(tmp / "ping") if kind == "unix" else ("127.0.0.1", 0))
    far_address = far if kind == "unix" else tuple(far)

    def ping(i: int) -> float | None:
        data = bytes([i & 0xFF, (i >> 8) & 0xFF])
        start = time.perf_counter()
        side.sock.sendto(wire.ONE_CLASSIC.pack(2, 0, i & 0xFF, 1, PING_ID, 2) + data + wire.STAMP.pack(time.time())
                         + TAIL, far_address)
        answer = side.receive()
        return time.perf_counter() - start if answer is not None and answer[1] == data else None
    return ping, side.close


def _bus_pinger(kind: str, where: str) -> Pinger:
    bus = open_bus(kind, where)
    deadline = time.monotonic() + 30
    while not _one_ping(bus, b"\xff\xff") and time.monotonic() < deadline:
        pass  # the echo's bus may still be opening (udp_multicast needs its socket up)

    def ping(i: int) -> float | None:
        data = bytes([i & 0xFF, (i >> 8) & 0x7F])
        start = time.perf_counter()
        return time.perf_counter() - start if _one_ping(bus, data) else None
    return ping, bus.shutdown


def _one_ping(bus: can.BusABC, data: bytes) -> bool:
    """Send a ping and wait for its pong; udp_multicast hands us our own ping too, skipped."""
    start = time.perf_counter()
    bus.send(can.Message(arbitration_id=PING_ID, data=data, is_extended_id=False))
    while (left := start + PING_TIMEOUT_S - time.perf_counter()) > 0:
        msg = bus.recv(timeout=left)
        if msg is not None and msg.arbitration_id == PONG_ID and bytes(msg.data) == data:
            return True
    return False


# ---- report ----------------------------------------------------------------------------------

LABELS = {
    "raw_udp_floor": "raw UDP socket, same datagram (floor)",
    "raw_unix_floor": "raw AF_UNIX socket, same datagram",
    "leanbus": "leanbus",
    "leanbus_batch7": "leanbus, bursts of 7 in batch()",
    "udp_multicast": "python-can udp_multicast (+ own echo)",
    "udp": "raw UDP socket, same datagram (floor)",
    "unix": "raw AF_UNIX socket, same datagram",
}


def us(seconds: float) -> str:
    return f"{seconds * 1e6:7.1f}"


def table(report: dict) -> str:
    m = report["machine"]
    lines = [f"leanbus benchmark: {m['cpus']} CPUs, load {m['load_before']} before / {m['load_after']} after,"
             f" Python {m['python']}, python-can {m['python_can']}",
             f"per-frame cost, send + receive in one process ({report['repeats']} x {report['frames']} frames):"
             "  min / median  us"]
    floor = report["per_frame"]["raw_udp_floor"]["min_s"]
    for key, d in report["per_frame"].items():
        lines.append(f"  {LABELS[key]:<40} {us(d['min_s'])} / {us(d['median_s'])}   {d['min_s'] / floor:4.1f}x floor")
    lines.append(f"ping-pong round trip between two processes ({report['pings']} pings):  p50 / p99 / max  us"
                 "   pinger's CPU per round trip")
    for key, d in report["ping_pong"].items():
        lost = f"  ({d['lost']} lost)" if d["lost"] else ""
        lines.append(f"  {LABELS[key]:<40} {us(d['p50_s'])} / {us(d['p99_s'])} / {us(d['max_s'])}"
                     f"   {us(d['pinger_cpu_per_ping_s'])}{lost}")
    return "\n".join(lines)


def benchmark(args: argparse.Namespace) -> dict:
    load_before = [round(x, 2) for x in os.getloadavg()]
    per = per_frame_figures(args.frames, args.repeats)
    with tempfile.TemporaryDirectory(prefix="leanbus-bench-") as tmp:
        pongs = ping_pongs(("udp", "unix", "leanbus", "udp_multicast"), args.pings, Path(tmp))
    return {
        "machine": {"cpus": os.cpu_count(), "load_before": load_before,
                    "load_after": [round(x, 2) for x in os.getloadavg()],
                    "python": sys.version.split()[0], "python_can": can.__version__},
        "frames": args.frames, "repeats": args.repeats, "pings": args.pings,
        "per_frame": per, "ping_pong": pongs,
    }


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.echo:
        return echo(*args.echo)
    report = benchmark(args)
    print(json.dumps(report, indent=2) if args.json else table(report))
    return 0


if __name__ == "__main__":
    sys.exit(main())
