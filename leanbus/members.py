"""Who is on a channel: one lock file per member in the channel's directory, named by its UDP port.

    $LEANBUS_DIR or /tmp/leanbus-<uid>/   the root, mode 0700, one per user
        <channel>/                        one directory per bus
            <port>                        a member: its socket's port on 127.0.0.1, flock()ed while it lives
            <port>.filters                its acceptance filters, if it set any (see below)

A member holds an exclusive flock() on its file for as long as its bus is open; the kernel drops
the lock when the process dies, however it dies. So a file whose lock can be taken belongs to
nobody: whoever finds one removes it (a sender sweeps its channel once a second; a joiner sweeps
every channel under the root, so a killed run's directory does not outlive the next run). Senders
re-list the directory when its mtime moves, checked at most once a millisecond, so a member
that joins a running bus hears every frame sent from about a millisecond after it opened.

A member's filters live beside its file, as SocketCAN keeps a socket's CAN_RAW_FILTER in the
kernel: a sender skips a member that none of a datagram's frames would pass, so a tool that
listens for one ID is not woken by every frame of a 1 kHz loop (on a VM a wake-up costs the
sender tens of microseconds). The file is replaced whole (rename), which moves the directory's
mtime, and names its member's lock file by inode, so a stale one never applies to a later
member of the same port. A file that cannot be read means no filters: frames are sent, and the
receiver's own (software) filtering still applies, so the worst case is a wasted wake-up.
"""

from __future__ import annotations

import errno
import fcntl
import logging
import os
import re
import tempfile
import time
from pathlib import Path

log = logging.getLogger(__name__)

CHECK_S = 0.001  # a sender looks at the directory's mtime at most this often
SWEEP_S = 1.0  # and probes every member's lock this often (crashed members leave files)
# A directory's mtime comes from a coarse clock (a jiffy): a change within that long after a
# listing may not move it, so a listing that close to the mtime is repeated at the next check.
MTIME_SLACK_NS = 50_000_000
JOIN_ATTEMPTS = 50
LOOPBACK = "127.0.0.1"
FILTERS_SUFFIX = ".filters"
TEMPORARY_PREFIX = "."  # a filters file being written: .<port>.filters

# (can_id, can_mask, extended or None): a python-can filter, as BusABC matches it
Filter = tuple[int, int, "bool | None"]
CHANNEL_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.-]{0,99}")


class ChannelError(ValueError):
    """The channel cannot be used: a bad name, or a directory that is not ours."""


def default_root() -> Path:
    """Not $XDG_RUNTIME_DIR: a shell and a service of one user may disagree on it, and then
    would not meet. LEANBUS_DIR moves every channel elsewhere."""
    return Path(os.environ.get("LEANBUS_DIR") or Path(tempfile.gettempdir()) / f"leanbus-{os.getuid()}")


def channel_directory(channel: str) -> Path:
    """A channel name lives under the root; an absolute path is a directory of its own
    (to share a bus between users, say: its parent must exist)."""
    if channel.startswith("/"):
        return Path(channel)
    if not CHANNEL_NAME.fullmatch(channel):
        raise ChannelError(f"bad leanbus channel name {channel!r}: letters, digits, '_', '.', '-'")
    return default_root() / channel


def _make_root(root: Path) -> None:
    root.mkdir(mode=0o700, parents=True, exist_ok=True)
    info = os.lstat(root)
    if not os.path.isdir(root) or os.path.islink(root) or info.st_uid != os.getuid():
        raise ChannelError(f"{root} is not a directory of this user's")


class Membership:
    """This bus's lock file in the channel directory, and the other members' ports."""

    def __init__(self, channel: str, port: int) -> None:
        self.directory = channel_directory(channel)
        self.port = port
        self._own_root = not channel.startswith("/")
        self._path = self.directory / str(port)
        self._lock_fd = -1
        self._dir_fd = -1
        self._mtime_ns = -1
        self._listed_ns = 0
        self._next_check = 0.0
        self._next_sweep = 0.0
        self.peers: tuple[tuple[str, int], ...] = ()  # the other members' addresses
        self.peer_filters: tuple[tuple[Filter, ...] | None, ...] = ()  # theirs, None: no filters

    def join(self) -> None:
        """Create and lock our file, clear out members that died, list the others."""
        self._lock_fd = self._create_locked()
        try:
            self._dir_fd = os.open(self.directory, os.O_RDONLY | os.O_DIRECTORY | os.O_CLOEXEC)
            self.sweep()
            if self._own_root:
                _sweep_other_channels(self.directory)
            self._list()
        except BaseException:
            self.leave()
            raise

    def _create_locked(self) -> int:
        """Our lock file, locked and still linked (a sweeper may unlink a stale file of our port
        just as we open it; a leaver may remove the directory just as we enter it)."""
        for _ in range(JOIN_ATTEMPTS):
            if self._own_root:
                _make_root(self.directory.parent)
            self.directory.mkdir(mode=0o700, exist_ok=True)
            try:
                fd = os.open(self._path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o600)
            except FileNotFoundError:
                continue
            if self._lock(fd) and _same_file(fd, self._path):
                return fd
            os.close(fd)
            time.sleep(0.001)
        raise OSError(errno.EAGAIN, f"could not register in {self.directory}")

    @staticmethod
    def _lock(fd: int) -> bool:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            return False
        return True

    def refresh(self, now: float) -> None:
        """Re-list the members if the directory changed; sweep the dead once a second."""
        self._next_check = now + CHECK_S
        if now >= self._next_sweep:
            self.sweep([str(port) for _, port in self.peers])  # those we send to; joiners list all
        mtime = os.stat(self._dir_fd).st_mtime_ns
        if mtime != self._mtime_ns or self._listed_ns - mtime < MTIME_SLACK_NS:
            self._list()

    def due(self, now: float) -> bool:
        return now >= self._next_check

    def _list(self) -> None:
        self._mtime_ns = os.stat(self._dir_fd).st_mtime_ns
        self._listed_ns = time.time_ns()
        names = os.listdir(self._dir_fd)
        with_filters = {name[: -len(FILTERS_SUFFIX)] for name in names if name.endswith(FILTERS_SUFFIX)}
        ports = [int(name) for name in names if name.isdigit() and int(name) != self.port]
        peers = tuple((LOOPBACK, port) for port in ports)
        if peers != self.peers:
            log.debug("leanbus %s: members %s", self.directory.name, ports)
        self.peers = peers
        self.peer_filters = tuple(self._read_filters(str(port)) if str(port) in with_filters else None
                                  for port in ports)

    def _read_filters(self, name: str) -> tuple[Filter, ...] | None:
        """A member's published filters; None (send it everything) if they cannot be read or
        belong to an earlier member of that port."""
        try:
            fd = os.open(name + FILTERS_SUFFIX, os.O_RDONLY | os.O_CLOEXEC, dir_fd=self._dir_fd)
            try:
                text = os.read(fd, 1 << 16).decode()
            finally:
                os.close(fd)
            inode, *lines = text.splitlines()
            if int(inode) != os.stat(name, dir_fd=self._dir_fd).st_ino:
                return None
            return tuple(_parse_filter(line) for line in lines)
        except (OSError, ValueError):
            return None

    def publish_filters(self, filters: list[Filter] | None) -> None:
        """Ours, for the senders (None: every frame). Written to a temporary name, then renamed."""
        path = self.directory / f"{self.port}{FILTERS_SUFFIX}"
        if filters is None:
            path.unlink(missing_ok=True)
            return
        lines = [str(os.fstat(self._lock_fd).st_ino)]
        lines += [f"{can_id} {can_mask} {'-' if extended is None else int(extended)}" for can_id, can_mask, extended in filters]
        temporary = self.directory / f"{TEMPORARY_PREFIX}{self.port}{FILTERS_SUFFIX}"
        temporary.write_text("\n".join(lines) + "\n")
        os.replace(temporary, path)

    def sweep(self, names: list[str] | None = None) -> None:
        """Remove the files (all, or `names`) of members whose lock is free: their process is gone."""
        self._next_sweep = time.monotonic() + SWEEP_S
        for name in os.listdir(self._dir_fd) if names is None else names:
            if name.isdigit() and int(name) != self.port:
                _remove_if_dead(self._dir_fd, name, self.directory)
        if names is None:
            _remove_orphan_filters(self._dir_fd, self.directory)

    def leave(self) -> None:
        """Our files go (unlinked before the lock drops, the filters first), then the directories
        if now empty."""
        if self._lock_fd >= 0:
            if _same_file(self._lock_fd, self._path):
                (self.directory / f"{self.port}{FILTERS_SUFFIX}").unlink(missing_ok=True)
                self._path.unlink(missing_ok=True)
            os.close(self._lock_fd)
            self._lock_fd = -1
        if self._dir_fd >= 0:
            os.close(self._dir_fd)
            self._dir_fd = -1
        _rmdir_if_empty(self.directory)
        if self._own_root:
            _rmdir_if_empty(self.directory.parent)
        self.peers, self.peer_filters = (), ()


def _parse_filter(line: str) -> Filter:
    can_id, can_mask, extended = line.split()
    return int(can_id), int(can_mask), None if extended == "-" else bool(int(extended))


def passes(filters: tuple[Filter, ...], arbitration_id: int, is_extended_id: bool) -> bool:
    """Whether a frame passes any of the filters, as python-can's BusABC._matches_filters decides."""
    for can_id, can_mask, extended in filters:
        if extended is not None and extended != is_extended_id:
            continue
        if (can_id ^ arbitration_id) & can_mask == 0:
            return True
    return False


def _same_file(fd: int, path: Path) -> bool:
    try:
        return os.stat(path).st_ino == os.fstat(fd).st_ino
    except FileNotFoundError:
        return False


def _remove_if_dead(dir_fd: int, name: str, directory: Path) -> None:
    """Opened relative to the directory's descriptor: half the cost of a path (a sender pays this)."""
    try:
        fd = os.open(name, os.O_RDONLY | os.O_CLOEXEC, dir_fd=dir_fd)
    except FileNotFoundError:
        return
    try:
        if Membership._lock(fd) and _same_file(fd, directory / name):
            log.debug("leanbus: removing %s (its member is gone)", directory / name)
            (directory / f"{name}{FILTERS_SUFFIX}").unlink(missing_ok=True)
            (directory / name).unlink(missing_ok=True)
    finally:
        os.close(fd)


def _remove_orphan_filters(dir_fd: int, directory: Path) -> None:
    """Filters files (or half-written ones) whose member's file is gone: a process killed
    between the two unlinks, or while writing."""
    names = os.listdir(dir_fd)
    members = {name for name in names if name.isdigit()}
    for name in names:
        if name.endswith(FILTERS_SUFFIX) and name.lstrip(TEMPORARY_PREFIX)[: -len(FILTERS_SUFFIX)] not in members:
            (directory / name).unlink(missing_ok=True)


def _sweep_other_channels(ours: Path) -> None:
    """Channels whose members were all killed leave a directory nobody joins again: the
    next member of any channel clears them (a joiner racing us retries, see _create_locked)."""
    for directory in ours.parent.iterdir():
        if directory != ours and directory.is_dir() and not directory.is_symlink():
            try:
                dir_fd = os.open(directory, os.O_RDONLY | os.O_DIRECTORY | os.O_CLOEXEC)
            except FileNotFoundError:
                continue
            try:
                for name in os.listdir(dir_fd):
                    if name.isdigit():
                        _remove_if_dead(dir_fd, name, directory)
                _remove_orphan_filters(dir_fd, directory)
            finally:
                os.close(dir_fd)
            _rmdir_if_empty(directory)


def _rmdir_if_empty(path: Path) -> None:
    try:
        path.rmdir()
    except OSError:
        pass  # not empty (another member), already gone, or not ours to remove
