"""Reading files every stage shares: versioned JSON documents and content hashes."""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

from wisar_common.errors import InputError


def read_versioned_json(path: str | os.PathLike, expected_format: str) -> dict:
    """Read a JSON file whose ``"format"`` field must equal ``expected_format``.

    Parameters
    ----------
    path : path-like
        The file.
    expected_format : str
        For example ``"wisar-calibration/1"``.

    Raises
    ------
    InputError
        If the file is missing, not JSON, not an object, or of another format
        or version.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: file not found; expected a {expected_format} JSON file")
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"{path}: not valid JSON ({exc}); expected a {expected_format} file") from None
    if not isinstance(data, dict):
        raise InputError(f"{path}: expected a JSON object with \"format\": \"{expected_format}\", got {type(data).__name__}")
    fmt = data.get("format")
    if fmt != expected_format:
        family = expected_format.split("/")[0]
        if isinstance(fmt, str) and fmt.split("/")[0] == family:
            hint = "it was written by another version of wisar-fusion; regenerate it with this version"
        else:
            hint = f"is this the right file? (expected \"format\": \"{expected_format}\")"
        raise InputError(f"{path}: format is {fmt!r}, expected {expected_format!r}: {hint}")
    return data


def sha256_file(path: str | os.PathLike, *, chunk_bytes: int = 1 << 20) -> str:
    """Hex SHA-256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        while True:
            block = fh.read(chunk_bytes)
            if not block:
                break
            h.update(block)
    return h.hexdigest()
