"""Folder locks: one run at a time writes an output folder or a stage-store entry.

A lock is ``FOLDER/.pyfu.lock`` held with ``fcntl.flock`` (the kernel drops it when its process
ends, however it ends) and naming its holder (pid, host, start time, command) inside. A second
run is refused with the holder named (:class:`LockHeld`, exit 2), or waits for it (``wait=True``,
what a study does for a stage another study trains). A lock file that names a holder but is not
locked any more was left by a run that died: it is taken over with a line saying so.

Use (the whole API)::

    with folder_lock(path, "stage store entry", wait=True):
        ...  # only this process writes under path

:func:`folder_lock` is re-entrant within a process (a nested lock of the same folder is a no-op).
"""

from __future__ import annotations

import errno
import fcntl
import json
import os
import socket
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

from .errors import PyfuError

LOCK_NAME = ".pyfu.lock"

#: Seconds between tries while waiting for a lock.
POLL_S = 0.5

#: Folders this process holds (resolved path -> nesting depth): a nested lock is a no-op.
_HELD: dict[Path, int] = {}


class LockHeld(PyfuError):
    """A folder another live run holds (its holder named)."""


class LockError(PyfuError):
    """A lock file that cannot be created or read (read-only folder, not a folder)."""


@dataclass(frozen=True)
class Holder:
    """Who holds a lock: process id, host, start time (UTC, ISO 8601) and command line."""

    pid: int
    host: str
    started: str
    command: str = ""

    def __str__(self) -> str:
        command = f", {self.command}" if self.command else ""
        return f"pid {self.pid} on {self.host}, started {self.started}{command}"

    @classmethod
    def me(cls) -> Holder:
        started = datetime.now(timezone.utc).isoformat(timespec="seconds")
        return cls(os.getpid(), socket.gethostname(), started, " ".join(sys.argv)[:200])

    @classmethod
    def parse(cls, text: str) -> Holder | None:
        try:
            data = json.loads(text)
            return cls(int(data["pid"]), str(data["host"]), str(data["started"]), str(data.get("command", "")))
        except (ValueError, KeyError, TypeError):
            return None


def _say(message: str) -> None:
    print(f"pyfu: {message}", file=sys.stderr, flush=True)


def _read_holder(fd: int) -> Holder | None:
    os.lseek(fd, 0, os.SEEK_SET)
    return Holder.parse(os.read(fd, 4096).decode("utf-8", "replace"))


@contextmanager
def folder_lock(folder: str | Path, what: str = "output folder", *, wait: bool = False,
                timeout_s: float | None = None, announce: Callable[[str], None] = _say) -> Iterator[Path]:
    """Hold the lock of ``folder`` (created if needed) for the ``with`` block; yields the folder.

    Held by another live process: :class:`LockHeld` naming it, or (``wait``) wait for it, at most
    ``timeout_s`` seconds (None: as long as it takes), saying once who is waited for."""
    folder = Path(folder)
    key = folder.resolve()
    if key in _HELD:
        _HELD[key] += 1
        try:
            yield folder
        finally:
            _HELD[key] -= 1
        return
    fd = _open(folder, what)
    try:
        _acquire(fd, folder, what, wait, timeout_s, announce)
        stale = _read_holder(fd)
        if stale is not None:
            announce(f"taking over the lock of {what} {folder} from {stale}, which is no longer running")
        os.ftruncate(fd, 0)
        os.lseek(fd, 0, os.SEEK_SET)
        os.write(fd, (json.dumps(Holder.me().__dict__) + "\n").encode())
        _HELD[key] = 1
        try:
            yield folder
        finally:
            del _HELD[key]
            os.ftruncate(fd, 0)  # released cleanly: the next holder has nothing to take over
    finally:
        os.close(fd)  # closing drops the flock


def _open(folder: Path, what: str) -> int:
    try:
        folder.mkdir(parents=True, exist_ok=True)
        fd = os.open(folder / LOCK_NAME, os.O_RDWR | os.O_CREAT, 0o644)
    except OSError as error:
        raise LockError(f"{what} {folder}: cannot create its lock {folder / LOCK_NAME}: "
                        f"{error.strerror or error}") from error
    os.set_inheritable(fd, False)  # a child process (data workers, torchrun) never holds it
    return fd


def _acquire(fd: int, folder: Path, what: str, wait: bool, timeout_s: float | None,
             announce: Callable[[str], None]) -> None:
    start = time.monotonic()
    said = False
    while True:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            return
        except OSError as error:
            if error.errno not in (errno.EAGAIN, errno.EACCES, errno.EWOULDBLOCK):
                raise LockError(f"{what} {folder}: cannot lock {folder / LOCK_NAME}: {error.strerror}") from error
        holder = _read_holder(fd)
        who = str(holder) if holder else "another process (not named yet)"
        if not wait:
            raise LockHeld(f"{what} {folder} is in use by {who}: wait for it to finish, stop it, "
                           "or use another folder")
        if timeout_s is not None and time.monotonic() - start > timeout_s:
            raise LockHeld(f"{what} {folder} is still in use by {who} after {timeout_s:.0f} s of waiting")
        if not said:
            announce(f"{what} {folder} is in use by {who}; waiting for it")
            said = True
        time.sleep(POLL_S)


def lock_holder(folder: str | Path) -> Holder | None:
    """Who holds ``folder``'s lock now (None when nobody does); reads without taking it."""
    path = Path(folder) / LOCK_NAME
    try:
        fd = os.open(path, os.O_RDWR)
    except OSError:
        return None
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            return _read_holder(fd)
        fcntl.flock(fd, fcntl.LOCK_UN)
        return None
    finally:
        os.close(fd)
