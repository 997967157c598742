"""Checks of a stimulus set that need more than one file or more than the first problem.

Used by ``stimuli.check.check_set`` (``wisar check``):

- :func:`calibration_problems`: every bad field of a ``calibration.json``, not
  only the first (``wisar_common.formats.calibration.validate_calibration_dict``
  stops at the first one, which is right for loading but makes a researcher
  fix a file one field per run).
- :func:`duplicate_target_ids`: a target id used in two videos' targets.
- :func:`targets_value_problems`: every bad value of a targets CSV, one line
  per column naming all bad rows.
"""

from __future__ import annotations

import copy
import re

import pandas as pd

from wisar_common.errors import InputError
from wisar_common.formats.calibration import validate_calibration_dict
from stimuli.stimulus_set.manifest import DETECTABLE_IN, KIND_NAME_RULE, TARGET_COLUMNS, is_kind_name, load_targets

#: A calibration that passes validation; each field is checked on its own by putting it into a copy of this.
_GOOD_CAMERA = {"image_size": [640, 480], "K": [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
                "dist": [0.0, 0.0, 0.0, 0.0, 0.0]}
_EYE = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
_FIELD = re.compile(r"field '([^']*)'")


def calibration_problems(data: dict, *, source: str) -> list[tuple[str, str]]:
    """Every bad field of a parsed calibration as ``(field, message)`` pairs (empty when valid).

    Each field (``visible.image_size``, ``visible.K``, ``visible.dist``, the
    same for ``ir``, ``R_ir_to_visible``, ``W_ir_to_visible``) is validated on
    its own with the project's validator, inside a copy of a known-good
    calibration, so one bad field does not hide another.
    """
    def run(probe: dict) -> str:
        try:
            validate_calibration_dict(probe, source=source)
        except InputError as exc:
            return str(exc)
        return ""

    good = {"visible": copy.deepcopy(_GOOD_CAMERA), "ir": copy.deepcopy(_GOOD_CAMERA),
            "R_ir_to_visible": _EYE, "W_ir_to_visible": _EYE}
    out: list[tuple[str, str]] = []
    for cam in ("visible", "ir"):
        d = data.get(cam)
        if not isinstance(d, dict):
            probe = copy.deepcopy(good)
            probe[cam] = d
            msg = run(probe)
            out.append((cam, _strip(msg, source, cam)))
            continue
        for key in ("image_size", "K", "dist"):
            probe = copy.deepcopy(good)
            probe[cam][key] = d.get(key)
            msg = run(probe)
            if msg:
                out.append((f"{cam}.{key}", _strip(msg, source, f"{cam}.{key}")))
    for key in ("R_ir_to_visible", "W_ir_to_visible"):
        probe = copy.deepcopy(good)
        probe[key] = data.get(key)
        msg = run(probe)
        if msg:
            out.append((key, _strip(msg, source, key)))
    if not out:  # fields fine alone: a problem of the combination, if any, as the validator words it
        msg = run(data)
        if msg:
            m = _FIELD.search(msg)
            out.append((m.group(1) if m else "", _strip(msg, source, m.group(1) if m else "")))
    return out


def _strip(msg: str, source: str, field: str) -> str:
    """The message without its ``source: field 'x'`` prefix (check prints them itself)."""
    for prefix in (f"{source}: field '{field}': ", f"{source}: field '{field}' ", f"{source}: "):
        if msg.startswith(prefix):
            return msg[len(prefix):]
    return msg


def duplicate_target_ids(videos) -> list[str]:
    """One phrase per target id that appears in the targets of two or more videos.

    Parameters
    ----------
    videos : iterable of (video id, targets path)
        Videos whose targets files exist.
    """
    seen: dict[str, list[str]] = {}
    for vid, path in videos:
        try:
            ids = set(load_targets(path)["target_id"].astype(str))
        except InputError:
            continue  # reported by the targets check
        for tid in ids:
            seen.setdefault(tid, []).append(vid)
    return [f"target id {tid!r} is used in videos {', '.join(vids)}; give each target its own id"
            for tid, vids in sorted(seen.items()) if len(vids) > 1]


def targets_value_problems(path) -> list[tuple[str, str]]:
    """Every bad value of a targets CSV as ``(column, message)``, one per column, naming all bad rows.

    :func:`~stimuli.stimulus_set.manifest.load_targets` stops at the first bad value (right
    for loading); ``wisar check`` lists them all. Returns [] when the file
    cannot be read as a CSV with the target columns (``load_targets``'s own
    message says why).
    """
    try:
        df = pd.read_csv(path, dtype=str, keep_default_na=False)
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError, OSError):
        return []
    if any(c not in df.columns for c in TARGET_COLUMNS):
        return []
    out: list[tuple[str, str]] = []

    def rows_of(mask) -> str:
        idx = [int(i) + 2 for i in df.index[mask]]  # file line numbers: header is line 1
        shown = ", ".join(str(r) for r in idx[:5]) + (", ..." if len(idx) > 5 else "")
        return f"row {shown}" if len(idx) == 1 else f"{len(idx)} rows ({shown})"

    bad = ~df["kind"].map(is_kind_name)
    if bad.any():
        values = sorted(set(df.loc[bad, "kind"]))[:5]
        out.append(("kind", f"expected {KIND_NAME_RULE}; {rows_of(bad)} have {', '.join(repr(v) for v in values)}"))
    bad = ~df["detectable_in"].isin(DETECTABLE_IN)
    if bad.any():
        values = sorted(set(df.loc[bad, "detectable_in"]))[:5]
        out.append(("detectable_in", f"expected one of {DETECTABLE_IN}; {rows_of(bad)} have "
                    f"{', '.join(repr(v) for v in values)}"))
    nums = {}
    for col in ("frame", "x", "y", "w", "h"):
        nums[col] = pd.to_numeric(df[col], errors="coerce")
        bad = nums[col].isna()
        if bad.any():
            values = sorted(set(df.loc[bad, col]))[:5]
            out.append((col, f"expected a number; {rows_of(bad)} have {', '.join(repr(v) for v in values)}"))
    f = nums["frame"]
    bad = f.notna() & ((f != f.round()) | (f < 0))
    if bad.any():
        out.append(("frame", f"must hold non-negative whole frame numbers; {rows_of(bad)} do not"))
    for col in ("w", "h"):
        bad = nums[col].notna() & (nums[col] <= 0)
        if bad.any():
            out.append((col, f"must be a positive box size in pixels; {rows_of(bad)} are not"))
    return out
