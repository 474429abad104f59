"""File helpers: atomic writes (a temporary file in the target folder, then a rename) and reads
that name the file at fault (missing, a directory, undecodable)."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import cv2
import numpy as np

from ..errors import DataError
from ..outputs import guarded_path, write_bytes_guarded

# OpenCV runs single-threaded in this process and so in every DataLoader worker forked from it. A
# worker forked while OpenCV's thread pool is alive hangs at its first call that touches the pool
# (seen at full size: 2 workers after a pass with 0 workers; the worker hung in cv2.setNumThreads);
# with no pool in the parent there is nothing to inherit, and the workers are the parallelism.
cv2.setNumThreads(1)


@contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path next to ``path``; on success it is renamed to ``path``: the one guarded
    write path (:func:`~pyfu_registry.outputs.guarded_path`; a failed write names the file, exit 2)."""
    with guarded_path(path) as tmp:
        yield tmp


def file_problem(path: str | Path, what: str) -> str | None:
    """Why ``path`` cannot be read as ``what`` (missing, or a directory), as a message naming it; None if it can."""
    path = Path(path)
    if path.is_file():
        return None
    if path.is_dir():
        return f"{path}: {what} is a directory, not a file"
    return f"{path}: {what} is missing"


def require_file(path: str | Path, what: str) -> Path:
    """``path`` if it is a readable file, else a :class:`DataError` naming it."""
    message = file_problem(path, what)
    if message is not None:
        raise DataError(message)
    return Path(path)


def read_file_bytes(path: str | Path, what: str) -> bytes:
    """The bytes of ``path``; missing, a directory or unreadable is a :class:`DataError` naming it."""
    path = require_file(path, what)
    try:
        return path.read_bytes()
    except OSError as error:
        raise DataError(f"{path}: {what} cannot be read ({error.strerror or error})") from None


def write_bytes_atomic(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically."""
    write_bytes_guarded(path, data)


def write_text_atomic(path: str | Path, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    write_bytes_atomic(path, text.encode("utf-8"))


def write_image_atomic(path: str | Path, image: np.ndarray) -> None:
    """Encode ``image`` (OpenCV channel order) by the file's extension and write it atomically."""
    ok, encoded = cv2.imencode(Path(path).suffix, image)
    if not ok:
        raise DataError(f"{path}: image could not be encoded")
    write_bytes_atomic(path, encoded.tobytes())


def check_image_complete(data: bytes, path: str | Path) -> None:
    """Refuse a JPEG without its end-of-image marker or a PNG without its ``IEND`` chunk (a truncated
    file, which decoders half decode with a warning only); other formats are left to the decoder."""
    if data[:3] == b"\xff\xd8\xff" and b"\xff\xd9" not in data[-64:]:
        raise DataError(f"{path}: JPEG image is truncated or corrupt (no end-of-image marker; "
                        f"{len(data)} bytes)")
    if data[:8] == b"\x89PNG\r\n\x1a\n" and b"IEND" not in data[-12:]:
        raise DataError(f"{path}: PNG image is truncated or corrupt (no IEND chunk; {len(data)} bytes)")


def read_image(path: str | Path, flags: int = cv2.IMREAD_COLOR) -> np.ndarray:
    """Read an image with OpenCV; a missing, truncated (:func:`check_image_complete`) or undecodable
    file is a :class:`DataError` naming it."""
    data = read_file_bytes(path, "image file")
    check_image_complete(data, path)
    image = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), flags)
    if image is None:
        raise DataError(f"{path}: image file cannot be decoded")
    return image


def read_rgb(path: str | Path) -> np.ndarray:
    """Read a colour image as RGB uint8 ``H × W × 3`` (contiguous)."""
    return cv2.cvtColor(read_image(path, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
