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
    if path.is_dir():
        raise InputError(f"{shown(path)}: is a folder, not a file; expected a {expected_format} JSON file")
    if not path.is_file():
        raise InputError(f"{shown(path)}: file not found; expected a {expected_format} JSON file")
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"{shown(path)}: not valid JSON ({exc}); expected a {expected_format} file") from None
    except RecursionError:
        raise InputError(f"{shown(path)}: nested too deeply to be a {expected_format} file (thousands of [ or {{); "
                         f"is this the right file?") from None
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


def path_text_problem(path: str | os.PathLike) -> str:
    """Why OpenCV cannot be given ``path`` (empty when it can).

    OpenCV converts a path to UTF-8 before opening it; a name with bytes that
    are not UTF-8 (Python keeps them as lone surrogates, e.g. a Latin-1 file
    name on a UTF-8 system) makes that conversion crash the process
    (segmentation fault, OpenCV 5.1) instead of raising.
    """
    text = os.fspath(path)
    if isinstance(text, bytes):
        text = os.fsdecode(text)
    try:
        text.encode("utf-8")
    except UnicodeEncodeError:
        return ("the name has bytes that are not UTF-8 (shown as \\x.. above), which OpenCV cannot open; "
                "rename the file or folder to a UTF-8 name (e.g. convmv -f latin1 -t utf8)")
    if "\x00" in text:
        return "the name holds a NUL character; give the file's real name"
    return ""


def opencv_path(path: str | os.PathLike, *, what: str = "file") -> str:
    """``str(path)`` once it is safe to hand to OpenCV (see :func:`path_text_problem`).

    Raises
    ------
    InputError
        ``"<path>: cannot open this <what>: <why>"``, the path shown with its
        bad bytes escaped (``\\xe9``), so the line itself prints anywhere.
    """
    why = path_text_problem(path)
    if why:
        raise InputError(f"{shown(path)}: cannot open this {what}: {why}")
    return os.fspath(path) if not isinstance(path, bytes) else os.fsdecode(path)


def shown(path: str | os.PathLike) -> str:
    """A path as text that always prints: bytes that are not UTF-8 shown as ``\\xNN``."""
    text = os.fspath(path)
    if isinstance(text, bytes):
        text = os.fsdecode(text)
    return text.encode("utf-8", "surrogateescape").decode("utf-8", "backslashreplace") \
        if _has_surrogates(text) else text


def _has_surrogates(text: str) -> bool:
    try:
        text.encode("utf-8")
        return False
    except UnicodeEncodeError:
        return True


def input_file(path: str | os.PathLike, *, option: str, what: str = "file") -> Path:
    """Check that an input file exists and is a file (not a folder) before it is read.

    Raises
    ------
    InputError
        ``"<option> <path>: ..."`` saying it is missing, a folder, or a name OpenCV cannot take.
    """
    p = Path(path)
    label = f"{option} {shown(p)}" if option else shown(p)
    if os.fspath(p) in ("", "."):
        raise InputError(f"{option}: an empty path; give the {what}")
    if p.is_dir():
        raise InputError(f"{label}: is a folder, not a {what}; give the {what} itself")
    if not p.exists():
        raise InputError(f"{label}: {what} not found; check the path")
    if not p.is_file():
        raise InputError(f"{label}: is not a regular file (a device or pipe?); give the {what}")
    return p


def finite_field(value, *, name: str, source: str, lo: float, hi: float, what: str,
                 lo_open: bool = False) -> float:
    """A number read from a file, refused unless finite and within ``lo .. hi``.

    Parameters
    ----------
    value
        The field as read (JSON number; strings, null and booleans are refused).
    name, source : str
        The field and the file, for the message.
    lo, hi : float
        The sensible range (inclusive; ``lo_open`` makes ``lo`` exclusive).
    what : str
        What the number is ("seconds", "frames per second"), for the message.

    Raises
    ------
    InputError
        ``"<source>: field '<name>': expected <what> in lo-hi, got <value>"``;
        NaN and infinity are named as such.
    """
    import math

    rng = f"{'more than ' if lo_open else ''}{lo:g} to {hi:g}"
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise InputError(f"{source}: field '{name}': expected {what} ({rng}), got {value!r}; "
                         f"write it again with the command that made the file")
    v = float(value)
    if math.isnan(v):
        raise InputError(f"{source}: field '{name}': is NaN (not a number); expected {what} ({rng})")
    if math.isinf(v):
        raise InputError(f"{source}: field '{name}': is infinite; expected {what} ({rng})")
    if v < lo or v > hi or (lo_open and v == lo):
        raise InputError(f"{source}: field '{name}': {v:g} is outside the sensible range of {what} ({rng})")
    return v
