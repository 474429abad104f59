"""Progress a user sees during long phases: status lines on stderr that leave tqdm bars intact,
and a bar over the scans of an evaluation, prediction or picture pass."""

from __future__ import annotations

import sys
from collections.abc import Iterable, Iterator
from typing import TypeVar

T = TypeVar("T")


def say_progress(message: str) -> None:
    """One line on stderr (through tqdm, so that a running bar is redrawn below it)."""
    from tqdm import tqdm

    tqdm.write(message, file=sys.stderr)


def scan_progress(items: Iterable[T], *, total: int | None, desc: str, enabled: bool = True) -> Iterator[T]:
    """``items`` with a tqdm bar on stderr counting scans (none when ``enabled`` is false)."""
    if not enabled:
        yield from items
        return
    from tqdm import tqdm

    with tqdm(total=total, desc=desc, unit="scan", file=sys.stderr, dynamic_ncols=True, leave=False) as bar:
        for item in items:
            yield item
            bar.update(1)
