"""argparse value types shared by every stage's command line.

Each raises ``argparse.ArgumentTypeError``, so a bad value ends the command
with exit 2 and one line naming the option, the value and what was expected.
"""

from __future__ import annotations

import argparse
import math
from typing import Callable


def whole_number(minimum: int) -> Callable[[str], int]:
    """A type accepting whole numbers >= ``minimum``."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            value = minimum - 1
        if value < minimum:
            raise argparse.ArgumentTypeError(f"expected a whole number >= {minimum}, got {text!r}")
        return value

    parse.__name__ = f"whole number >= {minimum}"
    return parse


positive_int = whole_number(1)
non_negative_int = whole_number(0)


def seconds(text: str) -> float:
    """A duration in seconds: a finite number >= 0."""
    try:
        value = float(text)
    except ValueError:
        value = -1.0
    if not math.isfinite(value) or value < 0:
        raise argparse.ArgumentTypeError(f"expected seconds (a number >= 0), got {text!r}")
    return value


def _number(expected: str, accept: Callable[[float], bool]) -> Callable[[str], float]:
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            value = math.nan
        if not (math.isfinite(value) and accept(value)):
            raise argparse.ArgumentTypeError(f"expected {expected}, got {text!r}")
        return value

    parse.__name__ = expected
    return parse


#: A finite number (no nan / inf); range checks with their own message come after parsing.
finite_number = _number("a finite number", lambda v: True)
#: A finite number > 0 (a length, a gain).
positive_number = _number("a number > 0", lambda v: v > 0)
#: A finite number >= 0 (a scale that may switch something off).
non_negative_number = _number("a number >= 0", lambda v: v >= 0)


def window_size(text: str) -> tuple[int, int]:
    """A window size ``WIDTHxHEIGHT`` in pixels, at least 160x120."""
    try:
        w, h = (int(v) for v in str(text).lower().split("x"))
    except ValueError:
        w = h = 0
    if w < 160 or h < 120:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT in pixels (at least 160x120), e.g. 1280x720, "
                                         f"got {text!r}")
    return w, h


def lazy_choice(module: str, attribute: str) -> Callable[[str], str]:
    """A type accepting a key of the mapping (or an item of the sequence) ``module.attribute``.

    Like argparse's ``choices``, but the module is imported only when a value is parsed, so
    building the command line (``wisar --help``) does not load what that module imports
    (OpenCV, for the renderer's presets). The help text should list the names.
    """

    def parse(text: str) -> str:
        import importlib

        names = tuple(getattr(importlib.import_module(module), attribute))
        if text not in names:
            raise argparse.ArgumentTypeError(f"expected one of {', '.join(names)}, got {text!r}")
        return text

    parse.__name__ = attribute.lower()
    return parse
