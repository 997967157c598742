"""Readers of the CSV files the tests inspect (the code under test has its own; these are the plain csv module)."""

from __future__ import annotations

import csv
from pathlib import Path


def rows(path: Path) -> list[dict]:
    """Every row of a CSV file as a dict of strings."""
    with open(path, newline="", encoding="utf-8") as fh:
        return list(csv.DictReader(fh))


def header(path: Path) -> list[str]:
    """The column names of a CSV file."""
    with open(path, newline="", encoding="utf-8") as fh:
        return next(csv.reader(fh))
