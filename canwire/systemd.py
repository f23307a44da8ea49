"""sd_notify for the daemons: readiness, watchdog keep-alive and stopping, where systemd runs them.

The protocol is one datagram of newline-separated KEY=VALUE fields to $NOTIFY_SOCKET
(sd_notify(3)); without that variable every call is a no-op, so the daemons behave the
same from a shell. The watchdog is fed at half the interval systemd asks for (WATCHDOG_USEC).
"""

from __future__ import annotations

import os
import socket
import time
from typing import Callable, Mapping


class SystemdNotifier:
    def __init__(self, environ: Mapping[str, str] = os.environ, clock: Callable[[], float] = time.monotonic):
        self.clock = clock
        self._address = _socket_address(environ.get("NOTIFY_SOCKET", ""))
        self._watchdog_interval_s = _watchdog_interval(environ)
        self._next_keep_alive = 0.0

    @property
    def active(self) -> bool:
        return self._address is not None

    def ready(self, status: str) -> None:
        self._send("READY=1", f"STATUS={status}")

    def status(self, status: str) -> None:
        self._send(f"STATUS={status}")

    def stopping(self) -> None:
        self._send("STOPPING=1")

    def keep_alive(self) -> None:
        """WATCHDOG=1 if half the watchdog interval has passed; cheap enough to call every cycle."""
        if self._watchdog_interval_s is None:
            return
        now = self.clock()
        if now >= self._next_keep_alive:
            self._next_keep_alive = now + self._watchdog_interval_s / 2
            self._send("WATCHDOG=1")

    def _send(self, *fields: str) -> None:
        if self._address is None:
            return
        with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as sock:
            try:
                # Never block the control loop: a receiver whose queue is full (a busy systemd, a
                # test not reading yet) loses this one notification, not a cycle.
                sock.sendto("\n".join(fields).encode(), socket.MSG_DONTWAIT, self._address)
            except OSError:
                pass  # systemd went away (or is full); the daemon carries on


def _socket_address(value: str) -> str | None:
    if not value:
        return None
    return "\0" + value[1:] if value.startswith("@") else value  # '@' marks the abstract namespace


def _watchdog_interval(environ: Mapping[str, str]) -> float | None:
    usec = environ.get("WATCHDOG_USEC")
    pid = environ.get("WATCHDOG_PID")
    if not usec or (pid and pid != str(os.getpid())):
        return None
    return int(usec) / 1e6
