"""What both daemons share: the bus flags, logging to stderr, and a clean stop on signals."""

from __future__ import annotations

import argparse
import json
import logging
import math
import signal
import sys
from pathlib import Path
from typing import Any, Callable, TypeVar

import can

from canwire.bus import BusOpenError, describe, open_bus, resolve_bus_config
from canwire.systemd import SystemdNotifier

EXIT_OK = 0
EXIT_RUN_FAILED = 1  # the run started but ended in a fault (for example silent drives)
EXIT_BAD_CONFIG = 2
EXIT_NO_BUS = 3

T = TypeVar("T")


def add_bus_arguments(parser: argparse.ArgumentParser) -> None:
    """--interface/--channel on top of python-can's own config (file, CAN_INTERFACE, CAN_CHANNEL)."""
    group = parser.add_argument_group("bus")
    group.add_argument("-i", "--interface", help="python-can interface (socketcan, udp_multicast, virtual, ...)")
    group.add_argument("-c", "--channel", help="channel: vcan0, or a multicast group for udp_multicast")
    group.add_argument("--port", type=int, help="udp_multicast: UDP port (what isolates concurrent runs)")
    parser.add_argument("--log-level", default="INFO", help="logging level on stderr (default INFO)")
    parser.add_argument("--debug", action="store_true", help="show tracebacks instead of one-line errors")


def open_bus_from(args: argparse.Namespace) -> tuple[can.BusABC, str]:
    """The bus the flags (over python-can's own config) name, and a description for the log."""
    config = resolve_bus_config(args.interface, args.channel, args.port)
    return open_bus(config), describe(config)


def positive(text: str) -> float:
    """An argparse type: a finite number > 0 (a period), with one line otherwise."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text}") from None
    if not (value > 0.0 and math.isfinite(value)):
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text}")
    return value


def finite_non_negative(text: str) -> float:
    """An argparse type: a finite number >= 0 (a delay), with one line otherwise."""
    value = non_negative(text)
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be a finite non-negative number, got {text}")
    return value


def non_negative(text: str) -> float:
    """An argparse type: a finite or infinite number >= 0 (nan refused), with one line otherwise."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a non-negative number, got {text}") from None
    if not value >= 0.0:
        raise argparse.ArgumentTypeError(f"must be a non-negative number, got {text}")
    return value


def load_then_open_bus(program: str, args: argparse.Namespace, load: Callable[[], T]) -> tuple[T, can.BusABC, str] | int:
    """What `load` builds from the config, the bus and its description; or, after one line
    naming the problem, the exit status: EXIT_BAD_CONFIG (a ValueError, which ConfigError is)
    or EXIT_NO_BUS. Nothing is opened before the config is known to be good."""
    try:
        loaded = load()
        bus, where = open_bus_from(args)
    except ValueError as exc:
        return fail(program, str(exc), EXIT_BAD_CONFIG)
    except BusOpenError as exc:
        return fail(program, str(exc), EXIT_NO_BUS)
    return loaded, bus, where


def setup_logging(level: str, name: str) -> None:
    logging.basicConfig(
        stream=sys.stderr,
        level=getattr(logging, level.upper(), logging.INFO),
        format=f"%(asctime)s {name} %(levelname)s %(message)s",
    )


class StopFlag:
    """Set by SIGINT or SIGTERM; loops poll it once per iteration, so the daemon stops between
    cycles. Being polled is also the proof of life: each poll may feed systemd's watchdog."""

    def __init__(self, notifier: SystemdNotifier | None = None) -> None:
        self.signal_name: str | None = None
        self.notifier = notifier or SystemdNotifier()
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self._handle)

    def _handle(self, signum: int, _frame: Any) -> None:
        self.signal_name = signal.Signals(signum).name

    def __call__(self) -> bool:
        self.notifier.keep_alive()
        return self.signal_name is not None


def fail(program: str, message: str, code: int) -> int:
    """One clear line on stderr, and the exit status to return."""
    print(f"{program}: error: {message}", file=sys.stderr, flush=True)
    return code


def write_json(path: str | Path, data: dict) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=2, sort_keys=True) + "\n")
