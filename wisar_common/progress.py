"""A terminal progress bar for long work (one line on stderr)."""

from __future__ import annotations

import sys
import time
from typing import Iterable, Iterator, TypeVar

T = TypeVar("T")


def progress(items: Iterable[T], *, total: int | None = None, desc: str = "",
             stream=None, min_interval_s: float = 0.2) -> Iterator[T]:
    """Yield from ``items`` while drawing a one-line progress bar on stderr.

    The bar is redrawn at most every ``min_interval_s`` seconds and finished
    with a newline. On a stream that is not a terminal it prints one line at
    the start and one at the end, so logs stay short.
    """
    stream = sys.stderr if stream is None else stream
    if total is None:
        try:
            total = len(items)  # type: ignore[arg-type]
        except TypeError:
            total = None
    tty = hasattr(stream, "isatty") and stream.isatty()
    start = time.monotonic()
    last = -1.0
    done = 0

    def draw(final: bool = False) -> None:
        elapsed = time.monotonic() - start
        if total:
            frac = done / total
            bar = "#" * int(30 * frac) + "-" * (30 - int(30 * frac))
            text = f"{desc} [{bar}] {done}/{total} {elapsed:5.1f}s"
        else:
            text = f"{desc} {done} {elapsed:5.1f}s"
        if tty:
            stream.write("\r" + text + ("\n" if final else ""))
        elif final:
            stream.write(text + "\n")
        stream.flush()

    if not tty and desc:
        stream.write(f"{desc} ...\n")
        stream.flush()
    for item in items:
        yield item
        done += 1
        now = time.monotonic()
        if tty and now - last >= min_interval_s:
            draw()
            last = now
    draw(final=True)
