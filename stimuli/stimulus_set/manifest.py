"""The manifest and the targets tables of a stimulus set (format ``wisar-stimuli/2``).

A stimulus set is a folder::

    SET/
      manifest.json
      calibration.json          (or wherever "calibration" points, relative to SET)
      <video files>             (any container OpenCV reads; paths relative to SET)
      <targets CSV per video>

``manifest.json``::

    {
      "format": "wisar-stimuli/2",
      "name": "winter-synthetic",
      "calibration": "calibration.json",
      "videos": [
        {"id": "v1", "role": "study", "number": 1,
         "visible": "v1_visible.mp4", "ir": "v1_ir.mp4",
         "fps": 30.0, "frames": 1800, "targets": "v1_targets.csv"},
        {"id": "t1", "role": "training", "number": null, ...},
        ...
      ]
    }

Version 2 (``"format": "wisar-stimuli/2"``) adds two optional fields:

- ``"fusion"``: the combined display's settings for this set's footage,
  ``{"threshold": 150 | "otsu" | "p99" | "scene:4:15" | "global:4" | "30C", "alpha": 0.5,
  "hue_deg": 300, "flicker_on_s": 0.5, "flicker_off_s": 0.5}`` (any field
  missing takes the thesis value; :class:`stimuli.fusion.FusionSettings`);
- ``"ir_input"``: what the IR frames are (8- or 16-bit, the gain to 8-bit,
  counts -> degrees C; :class:`stimuli.ir_input.IrInput`). With 16-bit IR a
  video's ``ir`` may name a folder of numbered PNG/TIFF frames (its ``fps``
  is then the manifest's).

Version 1 sets still read, with the thesis' fusion settings and 8-bit IR.
``wisar synth`` also writes ``"synthetic": {"seed", "duration_s", "truth":
"truth.json"}`` (how the set was made); no reader interprets it, and a
manifest may carry other fields of its own, which are ignored.

``role`` is ``study`` or ``training``; study videos carry ``number`` 1..N (N = the protocol's
``design.study_videos``; 1-8 in the thesis preset), the
column of Table 3.1 (training videos: ``null``). The targets CSV has one row
per target per frame in view, with the columns :data:`TARGET_COLUMNS`:
``target_id, kind, variant, detectable_in (visible|ir|both),
frame, x, y, w, h`` (box in visible-frame pixels, x/y the top-left corner). ``kind`` is a name
(letters, digits, ``_``: :func:`is_kind_name`): the thesis' ``person`` and ``circle``
(:data:`TARGET_KINDS`) or any kind the set's protocol declares in ``[[targets]]``; which kinds a
set may hold is the protocol's (``wisar check`` refuses a kind its protocol gives no keys, by name).

This module reads and checks the *format* of a set (manifest fields, the
targets table). ``stimuli.check`` checks that the whole set is usable (files
decode, frame counts match, targets fit the frames, calibration fits).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from wisar_common.errors import InputError
from wisar_common.inputs import read_versioned_json, sha256_file
from stimuli.fusion.settings import THESIS_FUSION, FusionSettings
from stimuli.stimulus_set.identity import path_problem

FORMAT = "wisar-stimuli/2"
#: The first version (no "fusion" or "ir_input"); still read, with the thesis' settings.
FORMAT_V1 = "wisar-stimuli/1"
TARGET_COLUMNS = ("target_id", "kind", "variant", "detectable_in", "frame", "x", "y", "w", "h")
#: The thesis' target kinds (the preset ``thesis2009``'s ``[[targets]]``); a protocol may declare others.
TARGET_KINDS = ("person", "circle")
DETECTABLE_IN = ("visible", "ir", "both")
ROLES = ("study", "training")


@dataclass(frozen=True)
class VideoEntry:
    """One paired video of a stimulus set. Paths are absolute."""

    id: str
    role: str
    number: int | None
    visible: Path
    ir: Path
    fps: float
    frames: int
    targets: Path

    @property
    def duration_s(self) -> float:
        return self.frames / self.fps


@dataclass(frozen=True)
class StimulusSet:
    """A parsed ``manifest.json``. Paths are absolute."""

    root: Path
    name: str
    calibration: Path
    videos: tuple[VideoEntry, ...]
    manifest_path: Path
    #: The set's combined-display settings (stimuli.fusion.FusionSettings); None: the thesis values.
    fusion: object = None
    #: What the IR frames are (stimuli.ir_input.IrInput); None: 8-bit grey video.
    ir_input: object = None
    #: The manifest's format, FORMAT or FORMAT_V1.
    format: str = FORMAT
    #: The study's protocol the set names (manifest ``protocol``): a file's absolute path or a preset
    #: name; None: the set names none (the stages' default, the preset thesis2009).
    protocol: str | None = None

    def fusion_settings(self):
        """The set's :class:`stimuli.fusion.FusionSettings` (the thesis values when the manifest has none)."""
        return self.fusion if self.fusion is not None else THESIS_FUSION

    def ir_input_settings(self):
        """The set's :class:`stimuli.ir_input.IrInput` (8-bit grey when the manifest has none)."""
        # here, not at the top: stimuli.ir_input loads OpenCV; importing this package does not
        from stimuli.ir_input import IrInput

        return self.ir_input if self.ir_input is not None else IrInput()

    @property
    def study_videos(self) -> tuple[VideoEntry, ...]:
        """Study videos ordered by number."""
        return tuple(sorted((v for v in self.videos if v.role == "study"), key=lambda v: v.number))

    @property
    def training_videos(self) -> tuple[VideoEntry, ...]:
        return tuple(v for v in self.videos if v.role == "training")

    def video(self, video_id: str) -> VideoEntry:
        for v in self.videos:
            if v.id == video_id:
                return v
        raise InputError(f"{self.manifest_path}: no video with id {video_id!r}; "
                         f"the set has {', '.join(v.id for v in self.videos)}")

    def manifest_sha256(self) -> str:
        return sha256_file(self.manifest_path)

    def calibration_sha256(self) -> str:
        return sha256_file(self.calibration)


def parse_manifest(root: str | Path) -> tuple[dict, list[str]]:
    """Read ``root/manifest.json`` and list every format problem in it.

    Returns
    -------
    data : dict
        The parsed manifest.
    problems : list of str
        One line per problem, each naming the file and the field; empty when
        the manifest is well formed.

    Raises
    ------
    InputError
        If the folder or the manifest is missing, not JSON, or of another format.
    """
    root = Path(root)
    if not root.is_dir():
        raise InputError(f"{root}: not a folder; expected a stimulus set folder with manifest.json "
                         f"(make one with 'wisar synth {root}')")
    mpath = root / "manifest.json"
    data = read_versioned_json(mpath, FORMAT_V1 if _declared_format(mpath) == FORMAT_V1 else FORMAT)
    problems: list[str] = []

    def bad(field: str, msg: str) -> None:
        problems.append(f"{mpath}: field '{field}' {msg}")

    problems.extend(_v2_problems(data, mpath))

    if not isinstance(data.get("name"), str) or not data.get("name"):
        bad("name", f"must be a non-empty string, got {data.get('name')!r}")
    if not isinstance(data.get("calibration"), str) or not data.get("calibration"):
        bad("calibration", f"must be the relative path of calibration.json, got {data.get('calibration')!r}")
    elif (why := path_problem(root, data["calibration"])):
        bad("calibration", why)
    if "protocol" in data:
        from wisar_common.formats.protocol import PRESETS

        spec = data["protocol"]
        if not isinstance(spec, str) or not spec:
            bad("protocol", f"must be the relative path of the set's protocol file or a preset name "
                f"({', '.join(sorted(PRESETS))}), got {spec!r}")
        elif spec not in PRESETS and (why := path_problem(root, spec)):
            bad("protocol", why)
    videos = data.get("videos")
    if not isinstance(videos, list) or not videos:
        bad("videos", "must be a non-empty list of video entries")
        return data, problems
    seen_ids: set[str] = set()
    for i, v in enumerate(videos):
        where = f"videos[{i}]"
        if not isinstance(v, dict):
            bad(where, "must be an object")
            continue
        vid = v.get("id")
        if not isinstance(vid, str) or not vid:
            bad(f"{where}.id", f"must be a non-empty string, got {vid!r}")
        elif vid in seen_ids:
            bad(f"{where}.id", f"{vid!r} is used twice; ids must be unique")
        else:
            seen_ids.add(vid)
            where = f"videos[{i}] ({vid})"
        role = v.get("role")
        if role not in ROLES:
            bad(f"{where}.role", f"must be one of {ROLES}, got {role!r}")
        num = v.get("number")
        if role == "study" and not (isinstance(num, int) and not isinstance(num, bool) and num >= 1):
            bad(f"{where}.number", "must be a whole number >= 1 for a study video (its column of the protocol's "
                f"design: 1-8 in the thesis' Table 3.1), got {num!r}")
        if role == "training" and num is not None:
            bad(f"{where}.number", f"must be null for a training video, got {num!r}")
        for key in ("visible", "ir", "targets"):
            if not isinstance(v.get(key), str) or not v.get(key):
                bad(f"{where}.{key}", f"must be a relative file path, got {v.get(key)!r}")
            elif (why := path_problem(root, v[key])):
                bad(f"{where}.{key}", why)
        fps = v.get("fps")
        if not isinstance(fps, (int, float)) or isinstance(fps, bool) or not math.isfinite(fps) or fps <= 0:
            bad(f"{where}.fps", f"must be a positive number, got {fps!r}")
        frames = v.get("frames")
        if not isinstance(frames, int) or isinstance(frames, bool) or frames <= 0:
            bad(f"{where}.frames", f"must be a positive integer, got {frames!r}")
    numbers = [v.get("number") for v in videos if isinstance(v, dict) and v.get("role") == "study"]
    dup = sorted({n for n in numbers if isinstance(n, int) and numbers.count(n) > 1})
    if dup:
        bad("videos", f"study numbers must be unique, {dup} appear more than once")
    if not any(isinstance(v, dict) and v.get("role") == "training" for v in videos):
        bad("videos", "needs at least one training video (role 'training')")
    return data, problems


def _declared_format(mpath: Path) -> object:
    """The manifest's "format" value, or None if it cannot be read (read_versioned_json then says why)."""
    try:
        return json.loads(mpath.read_text(encoding="utf-8")).get("format")
    except (OSError, ValueError, AttributeError, RecursionError):
        return None


def _v2_problems(data: dict, mpath: Path) -> list[str]:
    """Problems of the version 2 fields "fusion" and "ir_input" (one line each)."""
    # here, not at the top: stimuli.ir_input loads OpenCV; importing this package does not
    from stimuli.ir_input import IrInput

    out = []
    if data.get("format") == FORMAT_V1:
        for key in ("fusion", "ir_input"):
            if key in data:
                out.append(f"{mpath}: field '{key}' needs \"format\": \"{FORMAT}\" (this manifest says "
                           f"{FORMAT_V1}, which has no '{key}'); change the format line")
        return out
    for key, cls in (("fusion", FusionSettings), ("ir_input", IrInput)):
        if key in data:
            try:
                cls.from_dict(data[key], source=str(mpath))
            except ValueError as exc:
                out.append(str(exc))
    return out


def load_set(root: str | Path) -> StimulusSet:
    """Load a stimulus set's manifest, refusing a malformed one.

    This checks the manifest only; run :func:`stimuli.check.check_set` to
    check that the files exist and decode.

    Raises
    ------
    InputError
        With every manifest problem, one per line.
    """
    root = Path(root).resolve()
    data, problems = parse_manifest(root)
    if problems:
        raise InputError("; ".join(problems))
    videos = tuple(
        VideoEntry(id=v["id"], role=v["role"], number=v.get("number"), visible=root / v["visible"],
                   ir=root / v["ir"], fps=float(v["fps"]), frames=int(v["frames"]), targets=root / v["targets"])
        for v in data["videos"])
    # here, not at the top: stimuli.ir_input loads OpenCV; importing this package does not
    from stimuli.ir_input import IrInput

    mpath = root / "manifest.json"
    fusion = FusionSettings.from_dict(data["fusion"], source=str(mpath)) if "fusion" in data else None
    ir_input = IrInput.from_dict(data["ir_input"], source=str(mpath)) if "ir_input" in data else None
    return StimulusSet(root=root, name=data["name"], calibration=root / data["calibration"], videos=videos,
                       manifest_path=mpath, fusion=fusion, ir_input=ir_input, format=data["format"],
                       protocol=protocol_spec(root, data))


def protocol_spec(root: Path, data: dict) -> str | None:
    """The protocol a parsed manifest names: a preset name, the absolute path of its file, or None."""
    from wisar_common.formats.protocol import PRESETS

    spec = data.get("protocol")
    if not isinstance(spec, str) or not spec:
        return None
    return spec if spec in PRESETS else str(Path(root) / spec)


def is_kind_name(value: object) -> bool:
    """Whether ``value`` can be a target kind: a name of letters, digits and ``_`` not starting with a digit
    (what a protocol's ``[[targets]] kind`` must be, ``str.isidentifier``)."""
    return isinstance(value, str) and value.isidentifier()


#: How a kind must look, for error messages.
KIND_NAME_RULE = ("a kind name: letters, digits and '_', not starting with a digit (person, circle or "
                  "another kind the protocol's [[targets]] declares)")


def load_targets(path: str | Path, kinds: tuple[str, ...] | None = None) -> pd.DataFrame:
    """Read a targets CSV, checking its columns and values.

    ``kinds``: the target kinds allowed (a protocol's ``Targets.kind_names``); None: any kind name
    (:func:`is_kind_name`; the stages that know the protocol refuse a kind it does not declare).

    Returns
    -------
    DataFrame
        Columns :data:`TARGET_COLUMNS`; ``frame`` int, ``x, y, w, h`` float
        (visible-frame pixels).

    Raises
    ------
    InputError
        Naming the file, the column and the first bad row.
    """
    path = Path(path)
    if path.is_dir():
        raise InputError(f"{path}: is a folder, not a targets CSV file")
    if not path.is_file():
        raise InputError(f"{path}: targets file not found")
    try:
        df = pd.read_csv(path, dtype={"target_id": str, "kind": str, "variant": str, "detectable_in": str},
                         keep_default_na=False)
    except (pd.errors.ParserError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: not a readable CSV ({exc})") from None
    except pd.errors.EmptyDataError:
        raise InputError(f"{path}: an empty file (not even the header line); a targets CSV starts with the "
                         f"header {','.join(TARGET_COLUMNS)}") from None
    missing = [c for c in TARGET_COLUMNS if c not in df.columns]
    if missing:
        raise InputError(f"{path}: missing columns {missing}; expected {list(TARGET_COLUMNS)}")
    badrows = df.index[~df["kind"].map(is_kind_name)]
    if len(badrows):
        r = badrows[0]
        raise InputError(f"{path}: row {r + 2}, column 'kind': expected {KIND_NAME_RULE}, got {df.at[r, 'kind']!r}")
    for col, allowed in ((("kind", kinds),) if kinds is not None else ()) + (("detectable_in", DETECTABLE_IN),):
        badrows = df.index[~df[col].isin(allowed)]
        if len(badrows):
            r = badrows[0]
            raise InputError(f"{path}: row {r + 2}, column '{col}': expected one of {allowed}, got {df.at[r, col]!r}")
    for col in ("frame", "x", "y", "w", "h"):
        num = pd.to_numeric(df[col], errors="coerce")
        if num.isna().any():
            r = int(num.index[num.isna()][0])
            raise InputError(f"{path}: row {r + 2}, column '{col}': expected a number, got {df.at[r, col]!r}")
        df[col] = num
    if (df["frame"] != df["frame"].round()).any() or (df["frame"] < 0).any():
        raise InputError(f"{path}: column 'frame' must hold non-negative whole frame numbers")
    df["frame"] = df["frame"].astype(int)
    for col in ("x", "y", "w", "h"):
        df[col] = df[col].astype(float)
    if ((df["w"] <= 0) | (df["h"] <= 0)).any():
        raise InputError(f"{path}: columns 'w' and 'h' must be positive box sizes in pixels")
    return df[list(TARGET_COLUMNS)].reset_index(drop=True)
