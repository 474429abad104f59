"""DataLoader worker errors with their original message.

A worker's exception reaches the main process re-raised as the same type, but with a message
that starts "Caught X in DataLoader worker process N. Original Traceback ..." and names the
file only on its last line; :func:`original_errors` restores the original message.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from typing import TypeVar

T = TypeVar("T")

_MARK = "Original Traceback (most recent call last):"


def original_message(text: str) -> str | None:
    """The original exception's message inside a worker's re-raised text (None when it is not one)."""
    if not text.startswith("Caught ") or _MARK not in text:
        return None
    lines = text.split(_MARK, 1)[1].strip("\n").splitlines()
    # The traceback's frames are indented; the exception line ("module.Type: message") is not.
    for i, line in enumerate(lines):
        if line and not line.startswith(" "):
            head, _, rest = line.partition(": ")
            first = rest if rest and " " not in head else line
            return "\n".join([first, *lines[i + 1:]]).strip()
    return None


def original_errors(loader: Iterable[T]) -> Iterator[T]:
    """Iterate ``loader``; a worker's exception is re-raised with its original message, without traceback text."""
    iterator = iter(loader)
    while True:
        try:
            item = next(iterator)
        except StopIteration:
            return
        except Exception as error:
            message = original_message(str(error))
            if message is None:
                raise
            try:
                rebuilt = type(error)(message)
            except Exception:  # a type that cannot be built from one message
                raise error from None
            raise rebuilt from None
        yield item
