"""Validate a stimulus set before a session uses it (``wisar check SET``).

:func:`check_set` lists *every* problem at once, each naming the file and the
field, so a researcher fixing a set built from real footage sees all that is
wrong in one run. The checks:

1. ``manifest.json`` against the format ``wisar-stimuli/2`` (or ``/1``)
   (:func:`stimuli.stimulus_set.parse_manifest`): fields, ids, roles, study
   numbers unique, at least one training video; and exactly the numbers
   1..N of the protocol's design present (``design.study_videos``: 8 in the
   thesis preset, whose Table 3.1 has eight columns).
2. Every file named is present; every video opens and decodes with OpenCV,
   its decoded frame count equals ``frames`` and its fps equals ``fps``; the
   visible and IR video of an entry have the same number of frames.
3. Every targets CSV reads (:func:`stimuli.stimulus_set.load_targets`), its kinds are
   kinds the protocol declares (``[[targets]]``; refused naming the kind), each
   row's ``frame`` lies in ``0 .. frames-1`` and its box inside the visible
   image; a target keeps one kind, variant and ``detectable_in``; a target
   has at most one row per frame.
4. The calibration is present and valid
   (:func:`wisar_common.formats.calibration.load_calibration`: W invertible, a
   proper rotation, camera matrices), and its image sizes equal the sizes of
   the visible and IR videos. Every bad field of the calibration and every
   bad value of a targets CSV is listed (``stimuli.stimulus_set.checks``), not only
   the first.
5. Every manifest path stays inside the set (``stimuli.stimulus_set.path_problem``);
   a path leading out is reported and never read.
6. When nothing else is wrong: the content of every file equals the set's
   recorded identity (``stimuli.stimulus_set.verify_recorded``), naming each
   file that changed.
7. The version 2 fields (``fusion``, ``ir_input``) are valid; a
   temperature threshold has a radiometric ``ir_input``; the IR frames have
   the declared bit depth, a 16-bit frame folder has one size and bit depth
   and no gaps in its numbering (:func:`stimuli.ir_input.frame_files`), and
   IR meant to be grey is not palette-coloured
   (:func:`stimuli.ir_input.palette_problem`).
8. Whatever ``wisar run`` will require of each video beyond the set's own
   format, passed in as ``video_checks`` (``wisar check`` and ``wisar run``
   pass the tone task's minimum duration,
   ``wisar_common.formats.schedule.tone_task_problem``, the same definition
   the schedule applies), so a set that passes
   ``wisar check`` is not refused by ``wisar run``.

The frame-size and frame-count rules are the functions
:func:`stimuli.video.size_problem` and :func:`stimuli.video.frame_count_problem`
(importable from here too), which ``wisar fuse`` and ``wisar live`` apply too.

Frame counts are counted by decoding (``cv2.VideoCapture.grab``), not taken
from the container, because a container's count can be an estimate and the
runner shows the frames the decoder gives.

A process decodes a video *file's content* once: what it decoded (frames,
fps, size, bit depth) and :func:`threshold_tallies`' tally are kept by the
SHA-256 of the file's bytes, which is computed each time (0.7 ms for a 4-s
video of the synthetic sets, against 22 ms to decode it). A session checks
its set before it starts, so a process running sessions one after another on
one set (a test run, a script calling ``study.session.run_session``) decodes it once; a changed
file has another hash and is decoded again. Results whose message names a
file (a failure, a palette warning) are not kept.
"""

from __future__ import annotations

import re
import threading
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
import pandas as pd

from wisar_common.errors import InputError
from wisar_common.formats.protocol import Protocol
from wisar_common.inputs import sha256_file
from stimuli.video import frame_count_problem, size_problem
from wisar_common.progress import progress
from stimuli.fusion.modes import read_protocol
from stimuli.stimulus_set.manifest import is_kind_name, protocol_spec
from stimuli.stimulus_set import (CACHE_NAME, calibration_problems, load_set, load_targets, parse_manifest,
                                  path_problem, targets_value_problems, verify_recorded)

#: fps may differ from the manifest's by this much (containers store fps as a rational).
FPS_TOLERANCE = 0.01


@dataclass(frozen=True)
class Problem:
    """One thing wrong with a stimulus set.

    Attributes
    ----------
    file : str
        The file the problem is in (or about).
    field : str
        The field, column or property, e.g. ``videos[3] (v4).frames`` or ``frame``.
    message : str
        What was expected, what came, and what to do.
    """

    file: str
    field: str
    message: str

    def __str__(self) -> str:
        return f"{self.file}: field '{self.field}' {self.message}" if self.field else f"{self.file}: {self.message}"


_MANIFEST_PROBLEM = re.compile(r"^(?P<file>.*?): field '(?P<field>[^']*)' (?P<msg>.*)$", re.S)


def _from_manifest_line(line: str, manifest: Path) -> Problem:
    m = _MANIFEST_PROBLEM.match(line)
    if m:
        return Problem(m.group("file"), m.group("field"), m.group("msg"))
    return Problem(str(manifest), "", line)


@dataclass(frozen=True)
class _Decoded:
    frames: int
    fps: float
    size: tuple[int, int]


#: What this process decoded, by (what, SHA-256 of the video file's bytes): see the module's docstring.
_DECODED: dict[tuple, object] = {}
_DECODED_LOCK = threading.Lock()  # check_set decodes in two threads


def _content(path: Path) -> str | None:
    """The SHA-256 of a video file's bytes, or None for a frame folder or a file that cannot be read."""
    if not path.is_file():
        return None
    try:
        return sha256_file(path)
    except OSError:
        return None


def _remembered(what: str, path: Path, decode: Callable[[Path], object], *extra) -> object:
    """``decode(path)``, once per content of ``path`` (and ``extra``) in this process; a result that is a
    message (it names the file) is given but not kept."""
    sha = _content(path)
    if sha is None:
        return decode(path)
    key = (what, sha, *extra)
    with _DECODED_LOCK:
        known = _DECODED.get(key)
    if known is not None:
        return known
    res = decode(path)
    if not isinstance(res, str) and getattr(res, "palette", None) is None:
        with _DECODED_LOCK:
            if len(_DECODED) > 4096:  # sets of a few dozen videos; a long test run checks many
                _DECODED.clear()
            _DECODED[key] = res
    return res


def _decode(path: Path) -> _Decoded | str:
    """:func:`_decode_file`, once per file content in this process."""
    return _remembered("video", path, _decode_file)


def _decode_file(path: Path) -> _Decoded | str:
    """Open and decode a video to the end; the decoded frame count, or why it failed."""
    import cv2

    from stimuli.video import still_image_kind, unreadable_reason

    if path.is_dir():  # a frame sequence: its frames decode one by one; its fps is the manifest's
        from stimuli.video import FrameSequence

        try:
            seq = FrameSequence(path)
            n = sum(1 for _ in iter(lambda: seq.read()[0] or None, None))
        except InputError as exc:
            return str(exc)
        return _Decoded(frames=n, fps=0.0, size=seq.size)
    if still_image_kind(path):
        return unreadable_reason(path)
    from wisar_common.inputs import path_text_problem

    if path_text_problem(path):
        return path_text_problem(path)
    cap = cv2.VideoCapture(str(path))
    try:
        if not cap.isOpened():
            return unreadable_reason(path)
        fps = float(cap.get(cv2.CAP_PROP_FPS))
        size = (int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)))
        n = 0
        ok, frame = cap.read()  # decode the first frame fully: the size is the decoded one
        if ok:
            n = 1
            size = (frame.shape[1], frame.shape[0])
        while cap.grab():
            n += 1
        if n == 0:
            return "OpenCV opens this video but decodes no frame; re-encode it"
        return _Decoded(frames=n, fps=fps, size=size)
    finally:
        cap.release()


@dataclass(frozen=True)
class _DecodedIr:
    frames: int
    fps: float
    size: tuple[int, int]
    bits: int
    palette: str | None


def _decode_ir(path: Path) -> _DecodedIr | str:
    """:func:`_decode_ir_source`, once per file content in this process (a frame folder each time)."""
    return _remembered("ir", path, _decode_ir_source)


def _decode_ir_source(path: Path) -> _DecodedIr | str:
    """Decode an IR source (video or frame folder) to the end: frames, size, bit depth, palette check."""
    from stimuli.ir_input import iter_ir_frames, palette_problem

    if path.is_file():
        res = _decode_file(path)
        if isinstance(res, str):
            return res
        first = next(iter_ir_frames(path), None)
        if first is None:
            return "OpenCV opens this video but decodes no frame; re-encode it"
        return _DecodedIr(frames=res.frames, fps=res.fps, size=res.size, bits=16 if first.dtype == np.uint16 else 8,
                          palette=palette_problem(first, path))
    try:
        n, first = 0, None
        for frame in iter_ir_frames(path):
            first = frame if first is None else first
            n += 1
    except InputError as exc:
        return str(exc).split(": ", 1)[1] if str(exc).startswith(str(path) + ": ") else str(exc)
    return _DecodedIr(frames=n, fps=0.0, size=(first.shape[1], first.shape[0]),
                      bits=16 if first.dtype == np.uint16 else 8, palette=palette_problem(first, path))


#: A requirement a session puts on each video: (video id, duration in seconds) -> a problem or None.
VideoCheck = Callable[[str, float], "str | None"]


def check_set(root: str | Path, *, show_progress: bool = False,
              video_checks: Sequence[VideoCheck] = (), protocol: Protocol | None = None) -> list[Problem]:
    """Every problem of the stimulus set at ``root`` (empty when the set is usable).

    Parameters
    ----------
    root : path-like
        The set folder (with ``manifest.json``).
    show_progress : bool
        Draw a progress bar on stderr while the videos are decoded.
    video_checks : sequence of callables
        Requirements of the stage that will use the set, each
        ``check(video_id, duration_s) -> str | None`` (the message of a
        problem). ``wisar check`` and ``wisar run`` pass the tone task's.
    protocol : Protocol, optional
        The design the set is for (its number of study videos); default the preset ``thesis2009``.

    Returns
    -------
    list of Problem
        ``str(problem)`` is one line naming the file and the field.
    """
    root = Path(root)
    mpath = root / "manifest.json"
    try:
        data, lines = parse_manifest(root)
    except InputError as exc:
        where = str(mpath) if root.is_dir() else str(root)
        msg = str(exc)
        return [Problem(where, "", msg[len(where) + 2:] if msg.startswith(where + ": ") else msg)]
    problems = [_from_manifest_line(s, mpath) for s in lines]
    videos = data.get("videos") if isinstance(data.get("videos"), list) else []

    if protocol is None:
        try:
            protocol = read_protocol(protocol_spec(root, data))  # the set's own protocol, or the default
        except InputError as exc:
            problems.append(Problem(str(mpath), "protocol", str(exc)))
            protocol = read_protocol()
    n_study = protocol.study_videos
    numbers = [v.get("number") for v in videos if isinstance(v, dict) and v.get("role") == "study"]
    missing = [n for n in range(1, n_study + 1) if n not in numbers]
    extra = sorted(n for n in numbers if isinstance(n, int) and n > n_study)
    if missing and videos:
        problems.append(Problem(str(mpath), "videos", f"needs study videos numbered 1-{n_study}, one each (the "
                                f"columns of protocol {protocol.name!r}'s design); numbers {missing} are missing"))
    if extra:
        problems.append(Problem(str(mpath), "videos", f"study videos numbered {extra}, but protocol "
                                f"{protocol.name!r} has {n_study} study videos; renumber them or use a protocol "
                                f"for {len(numbers)} videos (--protocol)"))

    # -- calibration ---------------------------------------------------------------------------
    cal = None
    cal_rel = data.get("calibration")
    cal_path = root / cal_rel if isinstance(cal_rel, str) and cal_rel and not _outside(root, cal_rel) else None
    if cal_path is not None:
        if not cal_path.is_file():
            problems.append(Problem(str(mpath), "calibration", f"names {cal_rel!r}, which does not exist in {root}; "
                                    f"put the mount's calibration.json there (wisar calibrate RIG_DIR --out ...)"))
        else:
            from wisar_common.formats.calibration import load_calibration
            try:
                cal = load_calibration(cal_path)
            except InputError as exc:
                msg = str(exc)
                fields = _calibration_fields(cal_path)  # every bad field, not only the first
                if fields:
                    problems.extend(Problem(str(cal_path), f, m) for f, m in fields)
                else:
                    m = re.match(r"^.*?: field '([^']*)' (.*)$", msg, re.S)
                    if m:
                        problems.append(Problem(str(cal_path), m.group(1), m.group(2)))
                    else:
                        problems.append(Problem(str(cal_path), "", msg.split(": ", 1)[-1]
                                                if msg.startswith(str(cal_path)) else msg))

    # -- version 2: fusion settings and IR input -------------------------------------------------
    ir_input = None
    if "ir_input" in data:
        from stimuli.ir_input import IrInput
        try:
            ir_input = IrInput.from_dict(data["ir_input"], source=str(mpath))
        except ValueError:
            pass  # parse_manifest reported it
    if "fusion" in data:
        from stimuli.fusion import FusionSettings, celsius_threshold
        try:
            fusion = FusionSettings.from_dict(data["fusion"], source=str(mpath))
        except ValueError:
            fusion = None  # parse_manifest reported it
        if fusion is not None and celsius_threshold(fusion.threshold) is not None \
                and (ir_input is None or not ir_input.radiometric):
            problems.append(Problem(str(mpath), "fusion.threshold", f"is a temperature ({fusion.threshold}) but the "
                                    f"set's IR is not radiometric; add 'planck' or 'linear' to 'ir_input', or use a "
                                    f"grey-level, 'scene' or 'pNN' threshold"))
    declared_bits = ir_input.bits if ir_input is not None else 8

    # -- which files to decode -------------------------------------------------------------------
    entries = []  # (index, label, entry dict)
    to_decode: dict[Path, None] = {}
    ir_paths: set[Path] = set()
    for i, v in enumerate(videos):
        if not isinstance(v, dict):
            continue
        label = f"videos[{i}] ({v['id']})" if isinstance(v.get("id"), str) and v.get("id") else f"videos[{i}]"
        entries.append((i, label, v))
        for key in ("visible", "ir", "targets"):
            rel = v.get(key)
            if not isinstance(rel, str) or not rel:
                continue  # parse_manifest reported it
            p = root / rel
            if _outside(root, rel):
                continue  # parse_manifest reported it; never read a file outside the set
            if key != "targets" and p.is_dir():  # a folder of numbered frames
                if key == "ir":
                    ir_paths.add(p)
                to_decode[p] = None
            elif not p.is_file():
                problems.append(Problem(str(mpath), f"{label}.{key}", f"names {rel!r}, which does not exist in {root}"))
            elif key != "targets":
                if key == "ir":
                    ir_paths.add(p)
                to_decode[p] = None

    decoded: dict[Path, _Decoded | str] = {}
    if to_decode:
        paths = list(to_decode)
        with ThreadPoolExecutor(max_workers=2) as pool:  # OpenCV decodes without holding the GIL
            it = pool.map(lambda q: _decode_ir(q) if q in ir_paths else _decode(q), paths)
            if show_progress:
                it = progress(it, total=len(paths), desc=f"wisar check: decoding {len(paths)} videos")
            results = list(it)
        decoded = dict(zip(paths, results))

    # -- per video ---------------------------------------------------------------------------
    for i, label, v in entries:
        frames = v.get("frames") if isinstance(v.get("frames"), int) and not isinstance(v.get("frames"), bool) else None
        frames = frames if frames is not None and frames > 0 else None  # parse_manifest reported a bad one
        fps = v.get("fps") if isinstance(v.get("fps"), (int, float)) and not isinstance(v.get("fps"), bool) else None
        got: dict[str, _Decoded] = {}
        for key in ("visible", "ir"):
            rel = v.get(key)
            if not isinstance(rel, str) or not rel:
                continue
            p = root / rel
            res = decoded.get(p)
            if res is None:
                continue
            if isinstance(res, str):
                problems.append(Problem(str(p), f"{label}.{key}", res))
                continue
            got[key] = res
            if isinstance(res, _DecodedIr):
                if res.palette is not None:
                    problems.append(Problem(str(p), f"{label}.ir", res.palette.split(": ", 1)[1]))
                if res.bits != declared_bits:
                    fix = ('"ir_input": {"bits": 16, "gain": {"mode": "auto", "percentiles": [1, 99]}}'
                           if res.bits == 16 else '"ir_input": {"bits": 8}')
                    problems.append(Problem(str(p), f"{label}.ir", f"holds {res.bits}-bit frames but the manifest's "
                                            f"ir_input says {declared_bits} bits; set {fix} (format wisar-stimuli/2)"))
            if frames is not None and res.frames != frames:
                problems.append(Problem(str(p), f"{label}.frames", f"declares {frames} frames in {mpath.name}, "
                                        f"but OpenCV decodes {res.frames}; set 'frames' to {res.frames} or "
                                        f"re-encode the video"))
            if fps is not None and res.fps > 0 and abs(res.fps - fps) > FPS_TOLERANCE:
                problems.append(Problem(str(p), f"{label}.fps", f"declares {fps:g} fps in {mpath.name}, but the video "
                                        f"runs at {res.fps:g} fps; set 'fps' to {res.fps:g} or re-encode the video"))
            if cal is not None:
                cam = cal.visible if key == "visible" else cal.ir
                msg = size_problem(res.size, cam.image_size, camera=key, calibration=cal_path.name)
                if msg:
                    problems.append(Problem(str(p), f"{label}.{key}", msg))
        if "visible" in got and "ir" in got:
            msg = frame_count_problem(got["visible"].frames, got["ir"].frames)
            if msg:
                problems.append(Problem(str(mpath), f"{label}.ir", msg))
        if video_checks and frames is not None and fps is not None and fps > 0:
            vid = v.get("id") if isinstance(v.get("id"), str) else label
            for check in video_checks:
                msg = check(vid, frames / fps)
                if msg:
                    problems.append(Problem(str(mpath), f"{label}.frames", msg))
        rel = v.get("targets")
        if isinstance(rel, str) and rel and not _outside(root, rel) and (root / rel).is_file():
            size = got["visible"].size if "visible" in got else (tuple(cal.visible.image_size) if cal else None)
            n_frames = frames if frames is not None else (got["visible"].frames if "visible" in got else None)
            problems.extend(_check_targets(root / rel, label=label, n_frames=n_frames, size=size))
            problems.extend(_kind_problems(root / rel, protocol))

    # -- against the set's recorded content ---------------------------------------------------
    if not problems:
        for msg in verify_recorded(load_set(root)):
            problems.append(Problem(str(root / CACHE_NAME), "content", f"{msg} since the set's content was "
                                    f"recorded; restore the file, or if the change is intended run "
                                    f"'wisar check {root} --record' (sessions run before it will then be "
                                    f"refused by the analysis)"))
    return problems


def _outside(root: Path, rel: str) -> bool:
    return bool(path_problem(root, rel))


def _calibration_fields(path: Path) -> list[tuple[str, str]]:
    import json

    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError, RecursionError):
        return []
    if not isinstance(data, dict) or data.get("format") != "wisar-calibration/1":
        return []
    return calibration_problems(data, source=str(path))


def targets_problems(path: str | Path, *, n_frames: int | None, size: tuple[int, int] | None,
                     label: str = "targets", protocol: Protocol | None = None) -> list[Problem]:
    """Every problem of one targets CSV, as ``wisar check`` lists them (``wisar annotate`` refuses the same).

    Parameters
    ----------
    path : path-like
        The targets CSV.
    n_frames : int or None
        The video's frame count (frames must be below it); None: not checked.
    size : (int, int) or None
        The visible frame's (width, height); boxes must lie inside it. None: not checked.
    label : str
        The field named when the file as a whole is bad.
    protocol : Protocol, optional
        Also refuse target kinds it does not declare (``[[targets]]``), as ``wisar check`` does.
    """
    out = _check_targets(Path(path), label=label, n_frames=n_frames, size=size)
    return out + (_kind_problems(Path(path), protocol) if protocol is not None else [])


def _kind_problems(path: Path, protocol: Protocol) -> list[Problem]:
    """Target kinds of the CSV that the protocol does not declare (``[[targets]]``): nobody could mark them,
    so each of their targets would count as missed. One problem per file, naming every such kind and its rows.
    (A protocol kind the set lacks is harmless: none to find.)"""
    try:  # the kind column alone: a bad value elsewhere in the file does not hide an undeclared kind
        kinds = pd.read_csv(path, dtype=str, keep_default_na=False)["kind"].to_numpy(dtype=object)
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError, OSError, KeyError):
        return []  # _check_targets reports it
    kinds = np.array([k if is_kind_name(k) else "" for k in kinds], dtype=object)  # a bad name: the format's problem
    declared = list(protocol.targets.kind_names)
    bad = (kinds != "") & ~np.isin(kinds, declared)
    if not bad.any():
        return []
    missing = sorted(set(kinds[bad]))
    idx = np.flatnonzero(bad) + 2  # file line numbers: header is line 1
    shown = ", ".join(str(r) for r in idx[:5]) + (", ..." if len(idx) > 5 else "")
    rows = f"row {shown}" if len(idx) == 1 else f"{len(idx)} rows ({shown})"
    return [Problem(str(path), "kind", f"{rows} have kind {', '.join(repr(k) for k in missing)}, which protocol "
                    f"{protocol.name!r} gives no keys ([[targets]] kinds {declared}): nobody could mark them; add "
                    f"a [[targets]] entry kind = {missing[0]!r} (docs/protocols.md), or use a protocol that has it")]


def _check_targets(path: Path, *, label: str, n_frames: int | None, size: tuple[int, int] | None) -> list[Problem]:
    """Problems of one targets CSV: format, frame range, boxes inside the image, per-target consistency."""
    try:
        df = load_targets(path)
    except InputError as exc:
        every = targets_value_problems(path)  # every bad value, not only the first
        if every:
            return [Problem(str(path), col, msg) for col, msg in every]
        msg = str(exc)
        prefix = f"{path}: "
        msg = msg[len(prefix):] if msg.startswith(prefix) else msg
        m = re.search(r"column '([^']*)'", msg)
        return [Problem(str(path), m.group(1) if m else f"{label}.targets", msg)]
    out: list[Problem] = []

    def rows_text(mask: np.ndarray) -> str:
        idx = np.flatnonzero(mask) + 2  # file line numbers: header is line 1
        shown = ", ".join(str(r) for r in idx[:5])
        return f"row {shown}" if len(idx) == 1 else f"{len(idx)} rows ({shown}{', ...' if len(idx) > 5 else ''})"

    if n_frames is not None:
        bad = (df["frame"].to_numpy() >= n_frames)
        if bad.any():
            out.append(Problem(str(path), "frame", f"must be 0 to {n_frames - 1} (the video has {n_frames} frames); "
                               f"{rows_text(bad)} lie beyond, up to frame {int(df['frame'].max())}"))
    if size is not None:
        w, h = size
        x, y, bw, bh = (df[c].to_numpy() for c in ("x", "y", "w", "h"))
        bad = (x < 0) | (y < 0) | (x + bw > w) | (y + bh > h)
        if bad.any():
            k = int(np.flatnonzero(bad)[0])
            out.append(Problem(str(path), "x, y, w, h", f"boxes must lie inside the {w}x{h} visible image; "
                               f"{rows_text(bad)} do not, e.g. target {df.at[k, 'target_id']} frame "
                               f"{df.at[k, 'frame']}: x={x[k]:g} y={y[k]:g} w={bw[k]:g} h={bh[k]:g}"))
    for col in ("kind", "variant", "detectable_in"):
        n_values = df.groupby("target_id")[col].nunique()
        mixed = n_values[n_values > 1]
        if len(mixed):
            out.append(Problem(str(path), col, f"must be the same in every row of a target; targets "
                               f"{list(mixed.index[:5])} change it"))
    dup = df.duplicated(["target_id", "frame"])
    if dup.any():
        out.append(Problem(str(path), "target_id, frame", f"a target has one row per frame in view; "
                           f"{rows_text(dup.to_numpy())} repeat a (target_id, frame) pair"))
    return out


def threshold_tallies(root: str | Path, *, threshold=None) -> list[tuple[str, "PaintedTally"]]:
    """What the set's threshold paints of each video's IR frames, at the set's own fusion settings.

    Parameters
    ----------
    root : path-like
        A stimulus set that passes :func:`check_set`.
    threshold : optional
        Another threshold than the set's (an option of the stage that will show the videos).

    Returns
    -------
    list of (video id, stimuli.fusion.PaintedTally)
        Every frame of every video, the scene window reset at each video's start
        as a session does (:meth:`stimuli.fusion.FramePipeline.painted`).
    """
    from wisar_common.formats.calibration import load_calibration
    from stimuli.fusion import FramePipeline, PaintedTally
    from stimuli.ir_input import iter_ir_frames
    from stimuli.stimulus_set import load_set

    sset = load_set(root)
    settings = sset.fusion_settings()
    pipe = FramePipeline(load_calibration(sset.calibration),
                         threshold=settings.threshold if threshold is None else threshold,
                         ir_input=sset.ir_input_settings())
    rule = (repr(pipe.threshold), repr(sset.ir_input_settings()), tuple(pipe.ir_size))

    def tally_of(path: Path) -> PaintedTally:
        pipe.reset()
        tally = PaintedTally()
        for ir in iter_ir_frames(path):
            # the window advances as in a session, where every frame is shown once
            tally.add(*pipe.painted(ir, advance=True))
        return tally

    # a copy each time: a caller may add to its tally
    return [(v.id, replace(_remembered("tally", Path(v.ir), tally_of, *rule))) for v in sset.videos]
