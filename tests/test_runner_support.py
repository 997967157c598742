"""Shared helpers of the runner tests (no tests here): the short stimulus set and file readers.

The set is ``tests/synth_data.short_set()``: 8 study + 2 training synthetic
videos of 3 s with the true DEFAULT_MOUNT calibration, made once per test
process and shared with the synthetic-set tests (read-only: copy it before
breaking it).
"""

from __future__ import annotations

import csv
import os
from pathlib import Path


def short_set(tmp_path_factory=None) -> Path:
    from synth_data import short_set as shared

    return shared()


def rows(path: Path) -> list[dict]:
    with open(path, newline="", encoding="utf-8") as fh:
        return list(csv.DictReader(fh))


def header(path: Path) -> list[str]:
    with open(path, newline="", encoding="utf-8") as fh:
        return next(csv.reader(fh))


def headless_env() -> dict:
    env = dict(os.environ)
    env.update(SDL_VIDEODRIVER="dummy", SDL_AUDIODRIVER="dummy", PYGAME_HIDE_SUPPORT_PROMPT="1")
    return env
