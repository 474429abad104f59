"""Outputs: folders checked before anything is written, so a bad ``--out`` is one clear message,
and the one guarded write path (:func:`guarded_path`) every file but a checkpoint goes through.

A write is a temporary file beside its target, renamed over it when complete: a reader never sees
half a file, a failure (full disk, read-only folder) is an :class:`OutputError` naming the file
(exit 2), and the temporary file is gone after any exit, SIGTERM included.
"""

from __future__ import annotations

import atexit
import contextlib
import errno
import os
import signal
import tempfile
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from .errors import PyfuError


class OutputError(PyfuError):
    """An output folder that cannot be used (a file, read-only, unreachable)."""


def prepare_output_dir(path: str | Path, what: str = "--out") -> Path:
    """Create ``path`` (and parents) if needed and check files can be written in it.

    Raises :class:`OutputError` naming ``what``, the path and the cause: a file where the folder
    should be, a read-only or full file system, missing permissions."""
    path = Path(path)
    for parent in (path, *path.parents):
        if parent.exists() and not parent.is_dir():
            raise OutputError(f"{what} {path}: {parent} is a file, not a folder")
        if parent.exists():
            break
    try:
        path.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=".pyfu-write-check.", dir=path)
        os.close(fd)
        os.unlink(probe)
    except OSError as error:
        raise OutputError(f"{what} {path} cannot be written: {error.strerror or error}") from error
    return path


# --- the one guarded write path ---------------------------------------------------------------

#: Temporary files being written now (removed by :func:`remove_temporaries` when the process ends).
_LIVE: set[Path] = set()


def current_umask() -> int:
    """This process's umask (read by setting it and putting it back)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def error_cause(error: BaseException) -> str:
    """An OS error as its message; a disk-full or failed write inside a library's writer (torch
    reports them as RuntimeError) named as such."""
    for item in (error, error.__cause__, error.__context__):
        if isinstance(item, OSError) and item.strerror:
            return item.strerror
    text = str(error)
    if "No space left" in text:
        return os.strerror(errno.ENOSPC)
    if "file write failed" in text:
        return "the write failed (is the disk full?)"
    return text.splitlines()[0] if text else type(error).__name__


@contextmanager
def guarded_path(path: str | Path, what: str = "file") -> Iterator[Path]:
    """Yield a temporary path next to ``path`` (same suffix, so writers that pick a format by it
    work); when the block ends it is renamed to ``path`` with the usual output permissions
    (``0666 & ~umask``). A full disk, a read-only folder or any failed write is an
    :class:`OutputError` naming ``path`` (``what`` says what it is); ``path`` then keeps its old
    content, and the temporary file is removed on every exit, SIGTERM included (:func:`install_sigterm`)."""
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        handle, name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp" + path.suffix, dir=path.parent)
        os.close(handle)
    except OSError as error:
        raise OutputError(f"cannot write {what} {path}: {error_cause(error)}") from error
    tmp = Path(name)
    _LIVE.add(tmp)
    try:
        try:
            yield tmp
            os.chmod(tmp, 0o666 & ~current_umask())
            os.replace(tmp, path)
        except OSError as error:
            kept = "its previous content is unchanged" if path.is_file() else "nothing was written"
            raise OutputError(f"cannot write {what} {path}: {error_cause(error)}; {kept}") from error
    finally:
        _LIVE.discard(tmp)
        tmp.unlink(missing_ok=True)


def write_bytes_guarded(path: str | Path, data: bytes, what: str = "file") -> Path:
    """``path`` gets ``data`` whole, or an :class:`OutputError` naming it (see :func:`guarded_path`)."""
    with guarded_path(path, what) as tmp:
        with tmp.open("wb") as handle:
            handle.write(data)
    return Path(path)


def save_figure(figure: Any, path: str | Path, what: str = "picture", **savefig: Any) -> Path:
    """Save a matplotlib figure through :func:`guarded_path` (its format from the suffix) and close it."""
    import matplotlib.pyplot as plt

    try:
        with guarded_path(path, what) as tmp:
            figure.savefig(tmp, **savefig)
    finally:
        plt.close(figure)
    return Path(path)


_INSTALLED: list[bool] = []


class Terminated(KeyboardInterrupt):
    """SIGTERM outside a training stage: unwinds like Ctrl-C, so temporaries are removed."""


def remove_temporaries() -> None:
    """Remove the temporary files of writes still in progress (the process is ending)."""
    for tmp in list(_LIVE):
        with contextlib.suppress(OSError):
            tmp.unlink()
        _LIVE.discard(tmp)


def _on_sigterm(signum: int, frame: Any) -> None:
    raise Terminated("SIGTERM")


def install_sigterm() -> None:
    """SIGTERM raises :class:`Terminated` (main thread only; a training stage installs its own handler
    while it runs); :func:`remove_temporaries` runs at exit whatever happens."""
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, _on_sigterm)
    if not _INSTALLED:
        atexit.register(remove_temporaries)
        _INSTALLED.append(True)
