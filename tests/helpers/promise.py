"""The promise every command keeps on bad input, as a registry of cases per command (read by tests/test_promise.py).

The promise (README, docs/outputs.md): a bad value or file ends the command
with exit status 2 and one line saying what was wrong and what to do, no
traceback, no input overwritten, nothing half-written, no output folder
created. tests/test_promise.py runs every case below against one small
workspace (:func:`make_workspace`) and checks all of that for each.

How a command joins
-------------------
Register it with :func:`command`: a *base* command line that would run (it is
never run itself) and a function returning its hand-written :class:`Case` s::

    @command("live", base=lambda w: ["live", w.vis, w.ir, "--out", w.out / "l.mp4"])
    def _live(w):
        return [Case("live-out-is-input", ["live", w.vis, w.ir, "--out", w.vis], "is the input")]

From the parser the test then adds, for every option of the command that
takes a number, the values no option accepts (``nan``, ``inf``, ``-inf``,
a word, an empty string), each on the base command line; and
``test_every_command_of_the_parser_is_registered`` fails for a sub-command of
``wisar`` that is not registered here. Files a case reads are made by
:func:`make_workspace` (one folder per broken variant, made once).
"""

from __future__ import annotations

import json
import os
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np


@dataclass(frozen=True)
class Case:
    """One bad input: its id, the command line, and a piece of text the error line must hold ('' = any)."""

    id: str
    argv: list
    expect: str = ""
    #: run as a real subprocess too (a crash class: a segfault would kill the in-process runner)
    subprocess: bool = False


@dataclass(frozen=True)
class Command:
    name: str  # as typed: "sync", "rig render"
    base: Callable[["WS"], list]
    cases: Callable[["WS"], list[Case]]
    #: the command lists problems one per line ("wisar check: ..."), then how many, instead of one error line
    listing: str = ""


REGISTRY: dict[str, Command] = {}


def command(name: str, *, base: Callable[["WS"], list], listing: bool = False):
    """Register the cases of the ``wisar`` sub-command ``name`` (see the module docstring)."""

    def add(func: Callable[["WS"], list[Case]]):
        REGISTRY[name] = Command(name, base, func, name if listing else "")
        return func

    return add


# ------------------------------------------------------------------------------------------------ workspace

VIS_SIZE, IR_SIZE, FPS, FRAMES = (64, 48), (32, 24), 10.0, 40
#: a file name with a byte that is not UTF-8 (Latin-1 e-acute), as Python holds it (a lone surrogate)
NON_UTF8 = os.fsdecode(b"caf\xe9")


@dataclass
class WS:
    """The workspace: small inputs of every kind, and ``out/``, an empty folder outputs would go to."""

    root: Path

    #: the files every case may name by attribute (``w.vis``); any other attribute is the file of that name
    NAMES = {"vis": "vis.mp4", "ir": "ir.mkv", "out": "out", "set": "set"}

    def __getattr__(self, name: str) -> Path:
        if name.startswith("__"):
            raise AttributeError(name)
        return self.root / self.NAMES.get(name, name)


def _frames(size, n, seed, grey=False):
    rng = np.random.default_rng(seed)
    w, h = size
    tex = (rng.random((h * 3, w * 3)) * 255).astype(np.uint8)
    for k in range(n):
        f = tex[k:k + h, 2 * k % w:2 * k % w + w].copy()
        yield f if grey else np.dstack([f, f, f])


def write_video(path: Path, size, *, grey=False, seed=0, frames=FRAMES, fps=FPS) -> Path:
    from stimuli.video import VideoWriter

    with VideoWriter(path, fps=fps, size=size, is_color=not grey) as w:
        for f in _frames(size, frames, seed, grey):
            w.write(f)
    return path


def sync_json(**change) -> dict:
    d = {"format": "wisar-sync/1", "offset_s": 0.2, "visible_fps": FPS, "ir_fps": FPS, "ir_fps_measured": FPS,
         "score": 0.9, "peak_ratio": 2.0, "overlap_s": 3.8, "visible_frames": FRAMES, "ir_frames": FRAMES,
         "window_offsets_s": [], "window_centres_s": [], "visible": "vis.mp4", "ir": "ir.mkv"}
    for k, v in change.items():
        if v is _DROP:
            d.pop(k, None)
        else:
            d[k] = v
    return d


_DROP = object()

#: the values a number field of a file must refuse (JSON text; NaN / Infinity as Python's json writes them)
BAD_NUMBERS = {"missing": _DROP, "null": None, "string": "12", "bool": True, "nan": float("nan"),
               "inf": float("inf"), "-inf": float("-inf"), "huge": 1e300, "tiny": 1e-300, "negative": -5.0,
               "zero": 0, "list": [1], "object": {"v": 1}}


def points_rows(n=8, *, wild=(), seed=3):
    """Matched points of the IR -> visible similarity 2x + (1, 2): n rows, the rows in ``wild`` moved 200 px."""
    rng = np.random.default_rng(seed)
    ir = np.column_stack([rng.uniform(1, IR_SIZE[0] - 1, n), rng.uniform(1, IR_SIZE[1] - 1, n)])
    vis = 2 * ir + [1.0, 2.0]
    for i in wild:  # elsewhere in the frame: a wrong match, not an impossible pixel
        vis[i] = [VIS_SIZE[0] - 1 - vis[i, 0] * 0.5, VIS_SIZE[1] - 1 - vis[i, 1] * 0.3]
    return [{"name": f"p{i}", "visible_x": vis[i, 0], "visible_y": vis[i, 1], "ir_x": ir[i, 0], "ir_y": ir[i, 1]}
            for i in range(n)]


def write_points(path: Path, rows) -> Path:
    import pandas as pd

    pd.DataFrame(rows).to_csv(path, index=False)
    return path


TARGET_ROWS = [{"target_id": "P1", "kind": "person", "variant": "plain", "detectable_in": "both", "frame": f,
                "x": 10.0 + f, "y": 10.0, "w": 8.0, "h": 6.0} for f in range(5, 15)]


def _write_set(root: Path) -> Path:
    """A stimulus set of one study and one training video on the workspace's pair (8-bit IR, a similarity calibration)."""
    from stimuli.calibration.factory import calibration_from_similarity
    from wisar_common.formats.calibration import save_calibration
    import pandas as pd

    (root / "videos").mkdir(parents=True)
    (root / "targets").mkdir()
    shutil.copyfile(root.parent / "vis.mp4", root / "videos" / "v1_visible.mp4")
    shutil.copyfile(root.parent / "ir.mkv", root / "videos" / "v1_ir.mkv")
    save_calibration(calibration_from_similarity(2.0, 0.0, 0.0, visible_size=VIS_SIZE, ir_size=IR_SIZE),
                     root / "calibration.json")
    pd.DataFrame(TARGET_ROWS).to_csv(root / "targets" / "v1_targets.csv", index=False)
    pd.DataFrame(TARGET_ROWS[:0]).to_csv(root / "targets" / "t1_targets.csv", index=False)
    videos = [{"id": vid, "role": role, "number": num, "visible": "videos/v1_visible.mp4", "ir": "videos/v1_ir.mkv",
               "fps": FPS, "frames": FRAMES, "targets": f"targets/{vid}_targets.csv"}
              for vid, role, num in (("v1", "study", 1), ("t1", "training", None))]
    (root / "manifest.json").write_text(json.dumps({"format": "wisar-stimuli/1", "name": "promise-test",
                                                    "calibration": "calibration.json", "videos": videos}, indent=1))
    return root


def make_workspace(root: Path) -> WS:
    """Write every input the cases read under ``root`` (about 1 MB, a second or two)."""
    root.mkdir(parents=True, exist_ok=True)
    w = WS(root)
    write_video(w.vis, VIS_SIZE, seed=1)
    write_video(w.ir, IR_SIZE, grey=True, seed=2)
    write_video(root / "ir5.mkv", IR_SIZE, grey=True, seed=2, fps=5.0)
    (root / "out").mkdir()
    (root / "adir").mkdir()
    (root / "afile").write_text("not a folder\n")
    (root / "empty.csv").write_bytes(b"")
    (root / "latin1.txt").write_bytes(b"caf\xe9 = 1\n")
    (root / "deep.json").write_text("[" * 100_000 + "]" * 100_000)
    from wisar_common.formats.protocol import PRESETS

    preset = PRESETS["thesis2009"].read_text(encoding="utf-8")
    (root / "order-sorted.toml").write_text(preset.replace('order = "random"', 'order = "sorted"'), encoding="utf-8")
    (root / "training-trials-1.toml").write_text(preset.replace("\nrepeat_offer = true\n", "\nrepeat_offer = true\ntrials = 1\n", 1),
                                                 encoding="utf-8")
    _bad_screen_protocols(root)
    (root / "garbage.mp4").write_bytes(b"\x00not a video" * 100)
    (root / "sync.json").write_text(json.dumps(sync_json()))
    shutil.copyfile(w.vis, root / (NON_UTF8 + ".mp4"))
    (root / "sync").mkdir()
    for field_ in ("offset_s", "ir_fps_measured"):
        for label, value in BAD_NUMBERS.items():
            (root / "sync" / f"{field_}-{label}.json").write_text(json.dumps(sync_json(**{field_: value})))
    (root / "sync" / "other-format.json").write_text(json.dumps(sync_json(format="wisar-sync/9")))
    (root / "sync" / "not-an-object.json").write_text("[1, 2]")
    (root / "sync" / "truncated.json").write_text(json.dumps(sync_json())[:40])
    write_points(root / "points.csv", points_rows())
    (root / "points").mkdir()
    write_points(root / "points" / "3-wild-of-7.csv", points_rows(7, wild=(1, 3, 5)))
    write_points(root / "points" / "1-wild-of-5.csv", points_rows(5, wild=(2,)))
    write_points(root / "points" / "3-rows.csv", points_rows(3))
    write_points(root / "points" / "on-a-line.csv", [dict(r, ir_x=1.0 + i, ir_y=5.0, visible_x=3.0 + 2 * i, visible_y=12.0)
                                                     for i, r in enumerate(points_rows(6))])
    for col in ("visible_x", "visible_y", "ir_x", "ir_y"):
        for label, value in (("nan", "nan"), ("inf", "inf"), ("word", "left"), ("empty", ""), ("huge", "1e300")):
            rows = points_rows()
            rows[2][col] = value
            write_points(root / "points" / f"{col}-{label}.csv", rows)
        rows = [{k: v for k, v in r.items() if k != col} for r in points_rows()]
        write_points(root / "points" / f"{col}-missing.csv", rows)
    rig = root / "rig-non-utf8"
    rig.mkdir()
    import cv2

    for cam, size in (("visible", VIS_SIZE), ("ir", IR_SIZE)):
        cv2.imwrite(str(rig / f"pair00_{cam}.png"), np.zeros(size[::-1], np.uint8))
        os.replace(rig / f"pair00_{cam}.png", rig / (NON_UTF8 + f"_{cam}.png"))
    _write_set(root / "set")
    _broken_sets(root)
    _params(root)
    return w


def _copy_set(root: Path, name: str) -> Path:
    dst = root / "sets" / name
    shutil.copytree(root / "set", dst)
    return dst


#: targets CSV variants (name -> rows edit), each refused by both 'check' and 'annotate'
TARGET_EDITS = {
    "width-inf": lambda rows: rows[0].update(w="inf"),
    "width-nan": lambda rows: rows[0].update(w="nan"),
    "width-zero": lambda rows: rows[0].update(w=0),
    "frame-99999": lambda rows: rows[1].update(frame=99999),
    "frame-negative": lambda rows: rows[1].update(frame=-1),
    "frame-fraction": lambda rows: rows[1].update(frame=2.5),
    "box-outside-image": lambda rows: rows[2].update(x=500.0),
    "box-left-of-image": lambda rows: rows[2].update(x=-20.0),
    "duplicated-row": lambda rows: rows.append(dict(rows[3])),
    "kind-dog": lambda rows: rows[0].update(kind="dog"),
    "detectable-in-x": lambda rows: rows[0].update(detectable_in="x"),
    "x-word": lambda rows: rows[0].update(x="left"),
    "x-huge": lambda rows: rows[0].update(x=1e300),
    "kind-changes": lambda rows: rows[4].update(kind="circle"),
}

#: manifest variants (name -> edit of the parsed manifest, or the raw text)
MANIFEST_EDITS = {
    "fps-nan": lambda m: m["videos"][0].update(fps=float("nan")),
    "fps-inf": lambda m: m["videos"][0].update(fps=float("inf")),
    "fps-string": lambda m: m["videos"][0].update(fps="10"),
    "fps-zero": lambda m: m["videos"][0].update(fps=0),
    "frames-negative": lambda m: m["videos"][0].update(frames=-5),
    "frames-huge": lambda m: m["videos"][0].update(frames=10 ** 30),
    "number-9": lambda m: m["videos"][0].update(number=9),
    "visible-absolute": lambda m: m["videos"][0].update(visible="/etc/hostname"),
    "visible-escapes": lambda m: m["videos"][0].update(visible="../../vis.mp4"),
    "visible-non-utf8": lambda m: m["videos"][0].update(visible="videos/" + NON_UTF8 + ".mp4"),
    "targets-missing": lambda m: m["videos"][0].update(targets="targets/nope.csv"),
    "targets-folder": lambda m: m["videos"][0].update(targets="targets"),
    "no-training": lambda m: m["videos"].pop(1),
    "id-twice": lambda m: m["videos"][1].update(id="v1"),
    "calibration-null": lambda m: m.update(calibration=None),
    "videos-empty": lambda m: m.update(videos=[]),
    "format-other": lambda m: m.update(format="wisar-stimuli/99"),
}


def _broken_sets(root: Path) -> None:
    import pandas as pd

    for name, edit in TARGET_EDITS.items():
        s = _copy_set(root, "targets-" + name)
        rows = [dict(r) for r in TARGET_ROWS]
        edit(rows)
        pd.DataFrame(rows).to_csv(s / "targets" / "v1_targets.csv", index=False)
    s = _copy_set(root, "targets-empty-file")
    (s / "targets" / "v1_targets.csv").write_bytes(b"")
    s = _copy_set(root, "targets-latin1")
    (s / "targets" / "v1_targets.csv").write_bytes(b"target_id,kind\n\xe9,person\n")
    for name, edit in MANIFEST_EDITS.items():
        s = _copy_set(root, "manifest-" + name)
        m = json.loads((s / "manifest.json").read_text())
        edit(m)
        (s / "manifest.json").write_text(json.dumps(m))
    s = _copy_set(root, "manifest-nested-deep")
    (s / "manifest.json").write_text("[" * 100_000 + "]" * 100_000)
    s = _copy_set(root, "manifest-empty")
    (s / "manifest.json").write_bytes(b"")
    s = _copy_set(root, "video-garbage")
    (s / "videos" / "v1_visible.mp4").write_bytes(b"\x00not a video" * 100)
    s = _copy_set(root, "video-non-utf8-name")
    os.replace(s / "videos" / "v1_visible.mp4", s / "videos" / (NON_UTF8 + ".mp4"))
    m = json.loads((s / "manifest.json").read_text())
    for v in m["videos"]:
        v["visible"] = "videos/" + NON_UTF8 + ".mp4"
    (s / "manifest.json").write_text(json.dumps(m))
    for name, change in (("W-nan", lambda c: c["W_ir_to_visible"][0].__setitem__(0, float("nan"))),
                         ("W-huge", lambda c: c["W_ir_to_visible"][0].__setitem__(0, 1e300)),
                         ("W-singular", lambda c: c.__setitem__("W_ir_to_visible", [[0, 0, 0], [0, 0, 0], [0, 0, 1]])),
                         ("K-negative", lambda c: c["ir"]["K"][0].__setitem__(0, -1)),
                         ("size-string", lambda c: c["visible"].__setitem__("image_size", "64x48"))):
        s = _copy_set(root, "calibration-" + name)
        c = json.loads((s / "calibration.json").read_text())
        change(c)
        (s / "calibration.json").write_text(json.dumps(c))


#: participant parameter files for --params (name -> TOML text)
PARAMS = {"latin1": None, "not-toml": "this is = = not toml\n", "unknown-key": "[nope]\nx = 1\n",
          "deep": "x = " + "[" * 5000 + "]" * 5000 + "\n"}


def _params(root: Path) -> None:
    (root / "params").mkdir()
    for name, text in PARAMS.items():
        p = root / "params" / f"{name}.toml"
        if text is None:
            p.write_bytes(b"# caf\xe9\n[x\xe9]\n")
        else:
            p.write_text(text)


# ------------------------------------------------------------------------------------------------ the cases

def _numbers(prefix: str, argv_for: Callable[[str], list], values: dict[str, str], expect: str) -> list[Case]:
    return [Case(f"{prefix}-{label}", argv_for(v), expect) for label, v in values.items()]


#: values no number option takes
NOT_NUMBERS = {"nan": "nan", "inf": "inf", "-inf": "-inf", "word": "many", "empty": ""}


def _paths(prefix: str, argv_for: Callable[[Path], list], w: WS, *, what_missing: str = "not found") -> list[Case]:
    """An input path that is missing, a folder, empty garbage, or not UTF-8."""
    return [Case(f"{prefix}-missing", argv_for(w.root / "nope.mp4"), what_missing),
            Case(f"{prefix}-a-folder", argv_for(w.adir), "folder"),
            Case(f"{prefix}-garbage", argv_for(w.root / "garbage.mp4"), ""),
            Case(f"{prefix}-non-utf8", argv_for(w.root / (NON_UTF8 + ".mp4")), "not UTF-8", subprocess=True)]


def _sync_base(w: WS) -> list:
    return ["sync", w.vis, w.ir, "--json", w.out / "s.json", "--plot", w.out / "s.png"]


@command("sync", base=_sync_base)
def _sync(w: WS) -> list[Case]:
    cut = ["--cut", "--start-s", "0.5", "--length-s", "1", "--out-visible", w.out / "v.mp4", "--out-ir", w.out / "i.mkv"]
    cases = [
        Case("sync-json-is-the-ir-input", ["sync", w.vis, w.ir, "--json", w.ir], "is the input"),
        Case("sync-json-is-the-visible-input", ["sync", w.vis, w.ir, "--json", w.vis], "is the input"),
        Case("sync-plot-is-the-visible-input", ["sync", w.vis, w.ir, "--plot", w.vis], "is the input"),
        Case("sync-plot-txt", ["sync", w.vis, w.ir, "--plot", w.out / "x.txt"], "suffix '.txt'"),
        Case("sync-plot-no-suffix", ["sync", w.vis, w.ir, "--plot", w.out / "plot"], "no suffix"),
        Case("sync-json-a-folder", ["sync", w.vis, w.ir, "--json", w.adir], "is a folder"),
        Case("sync-json-in-missing-folder", ["sync", w.vis, w.ir, "--json", w.root / "nope" / "s.json"], "does not exist"),
        Case("sync-json-under-a-file", ["sync", w.vis, w.ir, "--json", w.afile / "s.json"], ""),
        Case("sync-json-empty-name", ["sync", w.vis, w.ir, "--json", ""], "empty"),
        Case("sync-plot-and-json-one-path", ["sync", w.vis, w.ir, "--json", w.out / "a.png", "--plot", w.out / "a.png"],
             "the same file"),
        Case("sync-max-offset-1e308", ["sync", w.vis, w.ir, "--max-offset-s", "1e308"], "--max-offset-s"),
        Case("sync-max-offset-two-days", ["sync", w.vis, w.ir, "--max-offset-s", "172800"], "--max-offset-s"),
        Case("sync-max-offset-zero", ["sync", w.vis, w.ir, "--max-offset-s", "0"], "--max-offset-s"),
        Case("sync-max-offset-negative", ["sync", w.vis, w.ir, "--max-offset-s", "-3"], "--max-offset-s"),
        Case("sync-calibration-missing", ["sync", w.vis, w.ir, "--calibration", w.root / "nope.json"], ""),
        Case("sync-calibration-not-json", ["sync", w.vis, w.ir, "--calibration", w.afile], ""),
        Case("sync-calibration-a-folder", ["sync", w.vis, w.ir, "--calibration", w.adir], ""),
        Case("sync-min-overlap-zero", ["sync", w.vis, w.ir, "--min-overlap-s", "0"], "--min-overlap-s"),
        Case("sync-min-overlap-negative", ["sync", w.vis, w.ir, "--min-overlap-s", "-1"], "--min-overlap-s"),
        Case("sync-cut-fps-1e9", ["sync", w.vis, w.ir, *cut, "--fps", "1e9"], "--fps"),
        Case("sync-cut-fps-above-the-files", ["sync", w.vis, w.ir, *cut, "--fps", "60"], "--fps"),
        Case("sync-cut-length-1e12", ["sync", w.vis, w.ir, *cut[:3], "--length-s", "1e12", *cut[5:]], "--length-s"),
        Case("sync-cut-start-beyond", ["sync", w.vis, w.ir, *cut[:1], "--start-s", "99", *cut[3:]], "--start-s"),
        Case("sync-cut-missing-out-ir", ["sync", w.vis, w.ir, *cut[:-2]], "--out-ir"),
        Case("sync-cut-outputs-one-path", ["sync", w.vis, w.ir, *cut[:-1], w.out / "v.mp4"], "the same file"),
        Case("sync-cut-out-ir-is-input", ["sync", w.vis, w.ir, *cut[:-1], w.ir], "is the input"),
        Case("sync-cut-out-visible-bad-suffix", ["sync", w.vis, w.ir, *cut[:5], "--out-visible", w.out / "v.gif",
                                                  *cut[7:]], "suffix '.gif'"),
        Case("sync-cut-out-visible-no-suffix", ["sync", w.vis, w.ir, *cut[:5], "--out-visible", w.out / "v",
                                                 *cut[7:]], "no suffix"),
        Case("sync-cut-out-exists", ["sync", w.vis, w.ir, *cut[:5], "--out-visible", w.root / "ir5.mkv", *cut[7:]],
             "exists"),
        Case("sync-cut-option-without-cut", ["sync", w.vis, w.ir, "--out-visible", w.out / "v.mp4"], "only with --cut"),
        Case("sync-fps-without-cut", ["sync", w.vis, w.ir, "--fps", "5"], "only with --cut"),
        Case("sync-unknown-option", ["sync", w.vis, w.ir, "--offset", "3"], "unrecognized"),
        Case("sync-missing-ir", ["sync", w.vis], "required"),
    ]
    cases += _paths("sync-visible", lambda p: ["sync", p, w.ir], w)
    cases += _paths("sync-ir", lambda p: ["sync", w.vis, p], w)
    cases.append(Case("sync-json-non-utf8", ["sync", w.vis, w.ir, "--json", w.out / (NON_UTF8 + ".json")], "not UTF-8",
                      subprocess=True))
    return cases


def _cut_argv(w: WS, *extra, offset=("--offset-s", "0.2")) -> list:
    return ["cut", w.vis, w.ir, *offset, "--start-s", "0.5", "--length-s", "1", "--out-visible", w.out / "v.mp4",
            "--out-ir", w.out / "i.mkv", *extra]


def _replace(argv: list, option: str, value) -> list:
    argv = list(argv)
    i = argv.index(option)
    argv[i + 1] = value
    return argv


@command("cut", base=lambda w: _cut_argv(w))
def _cut(w: WS) -> list[Case]:
    base = _cut_argv(w)
    cases = [
        Case("cut-both-outputs-one-path", _replace(base, "--out-ir", w.out / "v.mp4"), "the same file"),
        Case("cut-out-visible-is-input", _replace(base, "--out-visible", w.vis), "is the input"),
        Case("cut-out-ir-is-input", _replace(base, "--out-ir", w.ir), "is the input"),
        Case("cut-out-ir-bad-suffix", _replace(base, "--out-ir", w.out / "i.part-2658"), "suffix '.part-2658'"),
        Case("cut-out-ir-no-suffix", _replace(base, "--out-ir", w.out / "ir"), "no suffix"),
        Case("cut-out-visible-folder", _replace(base, "--out-visible", w.adir), "is a folder"),
        Case("cut-out-in-missing-folder", _replace(base, "--out-visible", w.root / "nope" / "v.mp4"), "does not exist"),
        Case("cut-out-empty-name", _replace(base, "--out-visible", ""), "empty"),
        Case("cut-out-exists", _replace(base, "--out-visible", w.root / "ir5.mkv"), "exists"),
        Case("cut-length-1e12", _replace(base, "--length-s", "1e12"), "--length-s"),
        Case("cut-length-beyond-recording", _replace(base, "--length-s", "30"), "--length-s"),
        Case("cut-length-zero", _replace(base, "--length-s", "0"), "--length-s"),
        Case("cut-length-below-a-frame", _replace(base, "--length-s", "0.01"), "less than one frame"),
        Case("cut-start-negative", _replace(base, "--start-s", "-1"), "--start-s"),
        Case("cut-start-beyond", _replace(base, "--start-s", "99"), "--start-s"),
        Case("cut-start-plus-length-beyond", _replace(base, "--start-s", "3.5"), "recording has frames"),
        Case("cut-fps-1e9", base + ["--fps", "1e9"], "--fps"),
        Case("cut-fps-above-the-files", base + ["--fps", "11"], "--fps"),
        Case("cut-offset-1e300", _replace(base, "--offset-s", "1e300"), "--offset-s"),
        Case("cut-offset-beyond", _replace(base, "--offset-s", "-50"), "--offset-s"),
        Case("cut-ir-fps-1e-300", base + ["--ir-fps", "1e-300"], "--ir-fps"),
        Case("cut-ir-fps-1e300", base + ["--ir-fps", "1e300"], "--ir-fps"),
        Case("cut-ir-fps-100x", base + ["--ir-fps", "1000"], "--ir-fps"),
        Case("cut-offset-and-sync", base + ["--sync", w.root / "sync.json"], "not allowed with"),
        Case("cut-no-offset", ["cut", w.vis, w.ir, "--start-s", "0", "--length-s", "1", "--out-visible", w.out / "v.mp4",
                               "--out-ir", w.out / "i.mkv"], "required"),
        Case("cut-sync-missing", _cut_argv(w, offset=("--sync", w.root / "nope.json")), "not found"),
        Case("cut-sync-folder", _cut_argv(w, offset=("--sync", w.adir)), "folder"),
        Case("cut-sync-empty-file", _cut_argv(w, offset=("--sync", w.root / "empty.csv")), "not valid JSON"),
        Case("cut-sync-nested-deep", _cut_argv(w, offset=("--sync", w.root / "deep.json")), "nested"),
        Case("cut-out-is-the-sync-file", _replace(_cut_argv(w, offset=("--sync", w.root / "sync.json")), "--out-visible",
                                                  w.root / "sync.json"), "is the input"),
    ]
    for name in ("other-format", "not-an-object", "truncated"):
        cases.append(Case(f"cut-sync-{name}", _cut_argv(w, offset=("--sync", w.root / "sync" / f"{name}.json")), "sync"))
    for field_ in ("offset_s", "ir_fps_measured"):
        for label in BAD_NUMBERS:
            if field_ == "offset_s" and label in ("negative", "zero", "tiny"):
                continue  # offsets may be 0 or negative (the IR started first)
            cases.append(Case(f"cut-sync-{field_}-{label}",
                              _cut_argv(w, offset=("--sync", w.root / "sync" / f"{field_}-{label}.json")), field_))
    cases += _paths("cut-visible", lambda p: ["cut", p, *_cut_argv(w)[2:]], w)
    cases += _paths("cut-ir", lambda p: ["cut", w.vis, p, *_cut_argv(w)[3:]], w)
    cases.append(Case("cut-out-non-utf8", _replace(base, "--out-ir", w.out / (NON_UTF8 + ".mkv")), "not UTF-8",
                      subprocess=True))
    return cases


def _points_argv(w: WS, points, *extra, out=None) -> list:
    return ["calibrate", "--from-points", points, "--visible-size", "64x48", "--ir-size", "32x24", "--out",
            w.out / "c.json" if out is None else out, *extra]


def _similarity_argv(w: WS, value="2,1,2", *extra, out=None) -> list:
    return ["calibrate", "--from-similarity", value, "--visible-size", "64x48", "--ir-size", "32x24", "--out",
            w.out / "c.json" if out is None else out, *extra]


@command("calibrate", base=lambda w: _points_argv(w, w.root / "points.csv"))
def _calibrate(w: WS) -> list[Case]:
    pts = w.root / "points.csv"
    cases = [
        Case("points-out-is-the-points-csv", _points_argv(w, pts, out=pts), "is the input"),
        Case("points-3-wild-of-7", _points_argv(w, w.root / "points" / "3-wild-of-7.csv"), "only 4 of 7"),
        Case("points-1-wild-of-5", _points_argv(w, w.root / "points" / "1-wild-of-5.csv"), "only 4 of 5"),
        Case("points-3-rows", _points_argv(w, w.root / "points" / "3-rows.csv"), "at least 4"),
        Case("points-on-a-line", _points_argv(w, w.root / "points" / "on-a-line.csv"), "one line"),
        Case("points-empty-file", _points_argv(w, w.root / "empty.csv"), "not a readable CSV"),
        Case("points-latin1", _points_argv(w, w.root / "latin1.txt"), ""),
        Case("points-folder", _points_argv(w, w.adir), "folder"),
        Case("points-missing", _points_argv(w, w.root / "nope.csv"), "not found"),
        Case("points-non-utf8-name", _points_argv(w, w.root / (NON_UTF8 + ".mp4")), "not UTF-8", subprocess=True),
        Case("points-out-folder", _points_argv(w, pts, out=w.adir), "is a folder"),
        Case("points-out-missing-folder", _points_argv(w, pts, out=w.root / "nope" / "c.json"), "does not exist"),
        Case("points-out-empty", _points_argv(w, pts, out=""), "empty"),
        Case("points-ransac-1e300", _points_argv(w, pts, "--ransac-px", "1e300"), "--ransac-px"),
        Case("points-ransac-zero", _points_argv(w, pts, "--ransac-px", "0"), "--ransac-px"),
        Case("points-visible-size-0x0", _replace(_points_argv(w, pts), "--visible-size", "0x0"), "--visible-size"),
        Case("points-visible-size-huge", _replace(_points_argv(w, pts), "--visible-size", "99999999x2"), "--visible-size"),
        Case("points-ir-size-word", _replace(_points_argv(w, pts), "--ir-size", "big"), "--ir-size"),
        Case("points-without-sizes", ["calibrate", "--from-points", pts, "--out", w.out / "c.json"], "--visible-size"),
        Case("points-and-similarity", _points_argv(w, pts, "--from-similarity", "2,0,0"), "not both"),
        Case("points-with-rig-dir", ["calibrate", w.adir, *_points_argv(w, pts)[1:]], "RIG_DIR"),
        Case("similarity-1e300", _similarity_argv(w, "1e300,0,0"), "--from-similarity"),
        Case("similarity-tiny-scale", _similarity_argv(w, "1e-300,0,0"), "--from-similarity"),
        Case("similarity-zero-scale", _similarity_argv(w, "0,0,0"), "--from-similarity"),
        Case("similarity-negative-scale", _similarity_argv(w, "-2,0,0"), "--from-similarity"),
        Case("similarity-nan", _similarity_argv(w, "nan,0,0"), "--from-similarity"),
        Case("similarity-dx-inf", _similarity_argv(w, "2,inf,0"), "--from-similarity"),
        Case("similarity-dx-1e300", _similarity_argv(w, "2,1e300,0"), "--from-similarity"),
        Case("similarity-two-values", _similarity_argv(w, "2,0"), "--from-similarity"),
        Case("similarity-words", _similarity_argv(w, "a,b,c"), "--from-similarity"),
        Case("similarity-out-folder", _similarity_argv(w, out=w.adir), "is a folder"),
        Case("calibrate-no-rig-dir", ["calibrate", "--out", w.out / "c.json"], "RIG_DIR"),
        Case("calibrate-rig-dir-missing", ["calibrate", w.root / "nope", "--out", w.out / "c.json"], ""),
        Case("calibrate-rig-dir-a-file", ["calibrate", w.afile, "--out", w.out / "c.json"], ""),
        Case("calibrate-rig-dir-empty", ["calibrate", w.adir, "--out", w.out / "c.json"], ""),
        Case("calibrate-workers-zero", ["calibrate", w.adir, "--out", w.out / "c.json", "--workers", "0"], "--workers"),
        Case("calibrate-workers-negative", ["calibrate", w.adir, "--out", w.out / "c.json", "--workers", "-2"],
             "--workers"),
        Case("calibrate-workers-word", ["calibrate", w.adir, "--out", w.out / "c.json", "--workers", "all"],
             "--workers"),
        Case("calibrate-workers-fraction", ["calibrate", w.adir, "--out", w.out / "c.json", "--workers", "1.5"],
             "--workers"),
        Case("calibrate-rig-image-non-utf8", ["calibrate", w.root / "rig-non-utf8", "--out", w.out / "c.json"],
             "not UTF-8", subprocess=True),
    ]
    for col in ("visible_x", "visible_y", "ir_x", "ir_y"):
        for label in ("nan", "inf", "word", "empty", "huge", "missing"):
            expect = "missing columns" if label == "missing" else "far outside" if label == "huge" else col
            cases.append(Case(f"points-{col}-{label}", _points_argv(w, w.root / "points" / f"{col}-{label}.csv"),
                              expect))
    return cases


@command("annotate", base=lambda w: ["annotate", w.set, "v1"])
def _annotate(w: WS) -> list[Case]:
    cases = [Case(f"annotate-targets-{name}", ["annotate", w.root / "sets" / f"targets-{name}", "v1"], "")
             for name in (*TARGET_EDITS, "empty-file", "latin1")]
    cases += [
        Case("annotate-video-id-unknown", ["annotate", w.set, "v9"], "v9"),
        Case("annotate-set-missing", ["annotate", w.root / "nope", "v1"], ""),
        Case("annotate-set-a-file", ["annotate", w.afile, "v1"], ""),
        Case("annotate-size-tiny", ["annotate", w.set, "v1", "--size", "10x10"], "--size"),
        Case("annotate-size-word", ["annotate", w.set, "v1", "--size", "big"], "--size"),
        Case("annotate-manifest-nested-deep", ["annotate", w.root / "sets" / "manifest-nested-deep", "v1"], "nested"),
        Case("annotate-video-garbage", ["annotate", w.root / "sets" / "video-garbage", "v1"], ""),
        Case("annotate-video-non-utf8", ["annotate", w.root / "sets" / "video-non-utf8-name", "v1"], "",
             subprocess=True),
        Case("annotate-calibration-W-nan", ["annotate", w.root / "sets" / "calibration-W-nan", "v1"], ""),
        Case("annotate-protocol-missing", ["annotate", w.set, "v1", "--protocol", w.root / "nope.toml"], "nope.toml"),
    ]
    return cases


@command("check", base=lambda w: ["check", w.set, "--quiet"], listing=True)
def _check(w: WS) -> list[Case]:
    names = [*(f"targets-{n}" for n in (*TARGET_EDITS, "empty-file", "latin1")),
             *(f"manifest-{n}" for n in (*MANIFEST_EDITS, "nested-deep", "empty")), "video-garbage",
             *(f"calibration-{n}" for n in ("W-nan", "W-huge", "W-singular", "K-negative", "size-string"))]
    cases = [Case(f"check-{n}", ["check", w.root / "sets" / n, "--quiet"], "", subprocess=n == "manifest-visible-non-utf8")
             for n in names]
    cases += [Case("check-video-non-utf8-name", ["check", w.root / "sets" / "video-non-utf8-name", "--quiet"], "",
                   subprocess=True),
              Case("check-record-a-broken-set", ["check", w.root / "sets" / "manifest-fps-nan", "--record"], ""),
              Case("check-record-bad-targets", ["check", w.root / "sets" / "targets-width-inf", "--record", "--quiet"],
                   ""),
              Case("check-set-missing", ["check", w.root / "nope"], ""),
              Case("check-set-a-file", ["check", w.afile], ""),
              Case("check-protocol-missing", ["check", w.set, "--quiet", "--protocol", w.root / "nope.toml"], ""),
              Case("check-protocol-not-toml", ["check", w.set, "--quiet", "--protocol", w.afile], "")]
    return cases


def _fuse_argv(w: WS, *extra, out=None, calibration=None, visible=None, ir=None) -> list:
    return ["fuse", "--visible", visible or w.vis, "--ir", ir or w.ir, "--calibration",
            calibration or w.set / "calibration.json", "--out", out or w.out / "f.mp4", *extra]


@command("fuse", base=lambda w: _fuse_argv(w))
def _fuse(w: WS) -> list[Case]:
    cases = [
        Case("fuse-out-is-visible", _fuse_argv(w, out=w.vis), "is the input"),
        Case("fuse-out-is-calibration", _fuse_argv(w, out=w.set / "calibration.json"), ""),
        Case("fuse-out-bad-suffix", _fuse_argv(w, out=w.out / "f.gif"), ""),
        Case("fuse-out-folder", _fuse_argv(w, out=w.adir), ""),
        Case("fuse-squares-zero", _fuse_argv(w, "--mode", "checkerboard", "--squares", "0"), "--squares"),
        Case("fuse-squares-negative", _fuse_argv(w, "--mode", "checkerboard", "--squares", "-3"), "--squares"),
        Case("fuse-ir-other-rate", _fuse_argv(w, ir=w.root / "ir5.mkv"), ""),
        Case("fuse-calibration-deep", _fuse_argv(w, calibration=w.root / "deep.json"), "nested"),
        Case("fuse-calibration-folder", _fuse_argv(w, calibration=w.adir), "folder"),
        Case("fuse-undistort-calibration-K-negative",
             _fuse_argv(w, "--undistort", calibration=w.root / "sets" / "calibration-K-negative" / "calibration.json"), ""),
        Case("fuse-mode-unknown", _fuse_argv(w, "--mode", "blend"), "--mode"),
        Case("fuse-set-video-non-utf8", ["fuse", w.root / "sets" / "video-non-utf8-name", "v1", "--out",
                                         w.out / "f.mp4"], "", subprocess=True),
    ]
    for opt, values in (("--threshold", ("nan", "inf", "-1", "256", "p101", "scene:nan", "word", "")),
                        ("--alpha", ("nan", "inf", "-0.1", "1.5", "word", "")),
                        ("--hue", ("nan", "inf", "-1", "361", "word", "")),
                        ("--flicker", ("nan,1", "1,inf", "-1,1", "0,0", "1", "1e300,1", "word")),
                        ("--ir-gain", ("nan,1", "5,1", "1,inf", "word", "1"))):
        for v in values:
            cases.append(Case(f"fuse{opt}-{v or 'empty'}", _fuse_argv(w, opt, v), opt))
    for n in ("W-nan", "W-huge", "W-singular", "K-negative", "size-string"):
        cases.append(Case(f"fuse-calibration-{n}", _fuse_argv(w, calibration=w.root / "sets" / f"calibration-{n}" /
                                                             "calibration.json"), ""))
    cases += _paths("fuse-visible", lambda p: _fuse_argv(w, visible=p), w)
    cases += [c if c.id != "fuse-ir-a-folder" else Case(c.id, c.argv, "holds no PNG or TIFF frames")
              for c in _paths("fuse-ir", lambda p: _fuse_argv(w, ir=p), w)]  # an IR folder holds 16-bit frames
    return cases


def _power_argv(w: WS, *extra) -> list:
    return ["power", "--runs", "8", "--reps", "10", "--jobs", "1", "--out", w.out / "pw", *extra]


@command("power", base=lambda w: _power_argv(w))
def _power(w: WS) -> list[Case]:
    base = _power_argv(w)
    cases = [
        Case("power-runs-4-4000000", _replace(base, "--runs", "4-4000000:4"), "--runs"),
        Case("power-runs-1e12", _replace(base, "--runs", "8-1000000000000"), "--runs"),
        Case("power-runs-huge-list-of-sizes", _replace(base, "--runs", "4-4000:4"), "--runs"),
        Case("power-runs-backwards", _replace(base, "--runs", "64-8"), "--runs"),
        Case("power-runs-step-0", _replace(base, "--runs", "8-64:0"), "--runs"),
        Case("power-runs-3", _replace(base, "--runs", "3"), "--runs"),
        Case("power-runs-odd", _replace(base, "--runs", "9"), "--runs"),
        Case("power-runs-3-unbalanced", _replace(base, "--runs", "3") + ["--allow-unbalanced"], "--runs"),
        Case("power-runs-twice", _replace(base, "--runs", "8,8"), "--runs"),
        Case("power-runs-word", _replace(base, "--runs", "many"), "--runs"),
        Case("power-reps-1e12", _replace(base, "--reps", "1000000000000"), "would take about"),
        Case("power-reps-days", ["power", "--runs", "8-64:4", "--reps", "2000000", "--out", w.out / "pw"], "would take"),
        Case("power-reps-zero", _replace(base, "--reps", "0"), "--reps"),
        Case("power-effect-1e300", base + ["--effect", "false_positives=1e300"], "--effect"),
        Case("power-effect-zero", base + ["--effect", "false_positives=0"], "--effect"),
        Case("power-effect-nan", base + ["--effect", "false_positives=nan"], "--effect"),
        Case("power-effect-unknown", base + ["--effect", "hits=2"], "--effect"),
        Case("power-effect-no-ratio", base + ["--effect", "false_positives"], "--effect"),
        Case("power-effect-twice", base + ["--effect", "false_positives=2", "--effect", "false_positives=3"], "twice"),
        Case("power-effect-level-unknown", base + ["--effect", "false_positives:visibl=2"], "'visibl'"),
        Case("power-effect-level-reference", base + ["--effect", "false_positives:combined=2"], "reference"),
        Case("power-effect-level-twice",
             base + ["--effect", "false_positives=2", "--effect", "false_positives:side_by_side=3"], "twice"),
        Case("power-first-run-1e20", base + ["--first-run", "100000000000000000000"], "--first-run"),
        Case("power-first-run-float", base + ["--first-run", "1e20"], "--first-run"),
        Case("power-alpha-1", base + ["--alpha", "1"], "--alpha"),
        Case("power-alpha-zero", base + ["--alpha", "0"], "--alpha"),
        Case("power-target-2", base + ["--target", "2"], "--target"),
        Case("power-duration-1e300", base + ["--duration-s", "1e300"], "--duration-s"),
        Case("power-duration-1", base + ["--duration-s", "1"], "--duration-s"),
        Case("power-response-unknown", base + ["--response", "smiles"], "--response"),
        Case("power-jobs-and-scheduler", base + ["--scheduler", "tcp://127.0.0.1:1"], "--jobs and --scheduler"),
        Case("power-scheduler-http", _power_argv(w)[:5] + ["--out", w.out / "pw", "--scheduler", "http://example.org"],
             "--scheduler"),
        Case("power-scheduler-word", _power_argv(w)[:5] + ["--out", w.out / "pw", "--scheduler", "my cluster"],
             "--scheduler"),
        Case("power-out-a-file", _replace(base, "--out", w.afile), "--out"),
        Case("power-out-under-a-file", _replace(base, "--out", w.afile / "pw"), "--out"),
        Case("power-out-empty", _replace(base, "--out", ""), "--out"),
        Case("power-params-missing", base + ["--params", w.root / "nope.toml"], "not found"),
        Case("power-params-folder", base + ["--params", w.adir], "folder"),
        Case("power-params-non-utf8-name", base + ["--params", w.root / (NON_UTF8 + ".toml")], "not UTF-8",
             subprocess=True),
        Case("power-set-missing", base + ["--set", w.root / "nope"], ""),
        Case("power-set-broken", base + ["--set", w.root / "sets" / "manifest-fps-nan"], ""),
    ]
    for name in PARAMS:
        cases.append(Case(f"power-params-{name}", base + ["--params", w.root / "params" / f"{name}.toml"], ""))
    cases += [Case("power-protocol-missing", base + ["--protocol", w.root / "nope.toml"], ""),
              Case("power-protocol-not-toml", base + ["--protocol", w.afile], ""),
              Case("power-protocol-a-folder", base + ["--protocol", w.adir], "")]
    return cases


# the commands the issue did not name: a base line (for the generated number cases) and their path cases

@command("rig render", base=lambda w: ["rig", "render", w.out / "rig", "--pairs", "1"])
def _rig_render(w: WS) -> list[Case]:
    return [Case("rig-render-onto-a-file", ["rig", "render", w.afile, "--pairs", "1"], "is a file"),
            Case("rig-render-supersample-word", ["rig", "render", w.out / "rig", "--supersample", "a,b"], "--supersample"),
            Case("rig-render-distance-backwards", ["rig", "render", w.out / "rig", "--distance-m", "3,1"], "--distance-m"),
            Case("rig-render-corner-frac-2", ["rig", "render", w.out / "rig", "--corner-frac", "2"], "--corner-frac")]


@command("synth", base=lambda w: ["synth", w.out / "set", "--duration-s", "3"])
def _synth(w: WS) -> list[Case]:
    return [Case("synth-onto-a-file", ["synth", w.afile], "is a file"),
            Case("synth-onto-a-set", ["synth", w.set], "already holds files"),
            Case("synth-workers-zero", ["synth", w.out / "set", "--workers", "0"], "--workers"),
            Case("synth-calibration-folder", ["synth", w.out / "set", "--calibration", w.adir], "")]


@command("schedule", base=lambda w: ["schedule", "--run", "1", "--set", w.set])
def _schedule(w: WS) -> list[Case]:
    return [Case("schedule-run-negative", ["schedule", "--run", "-1", "--set", w.set], "--run"),
            Case("schedule-run-word", ["schedule", "--run", "one", "--set", w.set], "--run"),
            Case("schedule-set-missing", ["schedule", "--run", "1", "--set", w.root / "nope"], "")]


def _run_argv(w: WS, *extra) -> list:
    return ["run", "--run", "3", "--set", w.set, "--sessions", w.out / "s", "--agent", "oracle", "--clock", "virtual",
            "--audio", "none", *extra]


@command("run", base=_run_argv)
def _run(w: WS) -> list[Case]:
    return [Case("run-sessions-a-file", _replace(_run_argv(w), "--sessions", w.afile), ""),
            Case("run-set-missing", _replace(_run_argv(w), "--set", w.root / "nope"), ""),
            Case("run-set-broken-manifest", _replace(_run_argv(w), "--set", w.root / "sets" / "manifest-fps-nan"), ""),
            Case("run-window-tiny", _run_argv(w, "--window", "10x10"), "--window")]


@command("simulate", base=lambda w: ["simulate", "--runs", "1-2", "--set", w.set, "--sessions", w.out / "s"])
def _simulate(w: WS) -> list[Case]:
    base = ["simulate", "--runs", "1-2", "--set", w.set, "--sessions", w.out / "s"]
    return [Case("simulate-runs-backwards", _replace(base, "--runs", "5-2"), "--runs"),
            Case("simulate-runs-word", _replace(base, "--runs", "all"), "--runs"),
            Case("simulate-sessions-a-file", _replace(base, "--sessions", w.afile), ""),
            Case("simulate-params-latin1", base + ["--params", w.root / "params" / "latin1.toml"], "")]


@command("analyze", base=lambda w: ["analyze", w.out / "sessions", "--set", w.set, "--out", w.out / "rep"])
def _analyze(w: WS) -> list[Case]:
    return [Case("analyze-sessions-missing", ["analyze", w.root / "nope", "--set", w.set, "--out", w.out / "rep"], ""),
            Case("analyze-out-a-file", ["analyze", w.adir, "--set", w.set, "--out", w.afile], "")]


@command("demo", base=lambda w: ["demo", "--out", w.out / "demo"])
def _demo(w: WS) -> list[Case]:
    return [Case("demo-out-a-file", ["demo", "--out", w.afile], "is a file")]


def _live_argv(w: WS, *extra) -> list:
    return ["live", "--visible", w.vis, "--ir", w.ir, "--calibration", w.set / "calibration.json",
            "--duration-s", "1", *extra]


@command("live", base=_live_argv)
def _live(w: WS) -> list[Case]:
    return [Case("live-visible-missing", _replace(_live_argv(w), "--visible", w.root / "nope.mp4"), ""),
            Case("live-ir-garbage", _replace(_live_argv(w), "--ir", w.root / "garbage.mp4"), ""),
            Case("live-calibration-missing", _replace(_live_argv(w), "--calibration", w.root / "nope.json"), ""),
            Case("live-calibration-a-folder", _replace(_live_argv(w), "--calibration", w.adir), ""),
            Case("live-stats-is-an-input", _live_argv(w, "--stats", w.vis), ""),
            Case("live-stats-a-folder", _live_argv(w, "--stats", w.adir), ""),
            Case("live-stats-not-json", _live_argv(w, "--stats", w.out / "stats.txt"), "--stats"),
            Case("live-stats-is-the-calibration", _live_argv(w, "--stats", w.set / "calibration.json"), "--stats"),
            Case("live-record-onto-a-file", _live_argv(w, "--record", w.afile), ""),
            Case("live-window-tiny", _live_argv(w, "--window-size", "10x10"), "--window-size"),
            Case("live-mode-unknown", _live_argv(w, "--mode", "fused"), "--mode"),
            Case("live-squares-zero", _live_argv(w, "--squares", "0"), "--squares")]


@command("protocol init", base=lambda w: ["protocol", "init", w.out / "p.toml", "--from", "thesis2009"])
def _protocol_init(w: WS) -> list[Case]:
    return [Case("protocol-init-onto-a-file", ["protocol", "init", w.afile, "--from", "thesis2009"], ""),
            Case("protocol-init-onto-a-folder", ["protocol", "init", w.adir, "--from", "thesis2009"], ""),
            Case("protocol-init-unknown-preset", ["protocol", "init", w.out / "p.toml", "--from", "thesis2099"], "")]


#: Protocols whose screens, targets or keys are bad (``protocol check`` refuses each naming the field):
#: name -> (the preset's text, its replacement; the field the error names).
SCREEN_PROTOCOL_EDITS = {
    "key-two-kinds": (('keys = ["x", "/"]', 'keys = ["x", "z"]'), "targets[1].keys[1]"),
    "key-in-abort-chord": (('keys = ["z"]', 'keys = ["q"]'), "targets[0].keys[0]"),
    "duplicate-item-key": (('key = "3"\ntype = "choice"', 'key = "2"\ntype = "choice"'), "screens.pre_training.items[2].key"),
    "unknown-item-type": (('key = "5"\ntype = "free_text"', 'key = "5"\ntype = "essay"'), "screens.followup.items[4].type"),
    "missing-consent-text": (('text = "Before you start the user study, you need', 'txt = "Before you start the user study, you need'),
                             "screens.consent.txt"),
}


def _bad_screen_protocols(root: Path) -> None:
    from wisar_common.formats.protocol import PRESETS

    text = PRESETS["thesis2009"].read_text(encoding="utf-8")
    for name, ((old, new), _) in SCREEN_PROTOCOL_EDITS.items():
        assert old in text, name
        (root / f"protocol-{name}.toml").write_text(text.replace(old, new, 1), encoding="utf-8")


@command("protocol check", base=lambda w: ["protocol", "check", w.root / "nope.toml"])
def _protocol_check(w: WS) -> list[Case]:
    return [*(Case(f"protocol-check-{name}", ["protocol", "check", w.root / f"protocol-{name}.toml"], field)
              for name, (_, field) in SCREEN_PROTOCOL_EDITS.items()),
            Case("protocol-check-missing", ["protocol", "check", w.root / "nope.toml"], ""),
            Case("protocol-check-not-toml", ["protocol", "check", w.afile], ""),
            Case("protocol-check-latin1", ["protocol", "check", w.root / "latin1.txt"], ""),
            Case("protocol-check-a-folder", ["protocol", "check", w.adir], ""),
            Case("protocol-check-order-unknown", ["protocol", "check", w.root / "order-sorted.toml"], "design.order"),
            Case("protocol-check-training-too-few-trials", ["protocol", "check", w.root / "training-trials-1.toml"],
                 "training.trials")]


@command("protocol show", base=lambda w: ["protocol", "show", w.root / "nope.toml"])
def _protocol_show(w: WS) -> list[Case]:
    return [Case("protocol-show-missing", ["protocol", "show", w.root / "nope.toml"], ""),
            Case("protocol-show-deep", ["protocol", "show", w.root / "deep.json"], "")]


@command("status", base=lambda w: ["status", w.adir])
def _status(w: WS) -> list[Case]:
    return [Case("status-sessions-missing", ["status", w.root / "nope"], ""),
            Case("status-sessions-a-file", ["status", w.afile], ""),
            Case("status-protocol-missing", ["status", w.adir, "--protocol", w.root / "nope.toml"], "")]


def all_cases(w: WS) -> list[tuple[str, Case]]:
    """(command, case) for every hand-written case of every registered command."""
    return [(name, c) for name, cmd in REGISTRY.items() for c in cmd.cases(w)]


def number_cases(w: WS, parser) -> list[tuple[str, Case]]:
    """Generated: every number option of every registered command given each of :data:`NOT_NUMBERS`."""
    out = []
    for name, cmd in REGISTRY.items():
        sub = subparser(parser, name)
        for action in sub._actions:
            if not action.option_strings or not _takes_a_number(action):
                continue
            opt = action.option_strings[-1]
            base = [a for a in cmd.base(w)]
            for label, value in NOT_NUMBERS.items():
                argv = _replace(base, opt, value) if opt in base else base + [opt, value]
                out.append((name, Case(f"{name.replace(' ', '-')}{opt}-{label}", argv, opt)))
    return out


def _takes_a_number(action) -> bool:
    if action.type is None or action.nargs == 0:
        return False
    for probe in ("2", "1"):
        try:
            v = action.type(probe)
        except Exception:
            continue
        return isinstance(v, (int, float)) and not isinstance(v, bool)
    return False


def subparser(parser, name: str):
    """The argparse parser of ``wisar NAME`` ("rig render" for a nested one)."""
    p = parser
    for word in name.split():
        sub = next(a for a in p._actions if a.__class__.__name__ == "_SubParsersAction")
        p = sub.choices[word]
    return p


def leaf_commands(parser, prefix: str = "") -> list[str]:
    """Every runnable sub-command of ``parser``: "sync", "rig render", ..."""
    out = []
    for a in parser._actions:
        if a.__class__.__name__ == "_SubParsersAction":
            for word, p in a.choices.items():
                inner = leaf_commands(p, f"{prefix}{word} ")
                out.extend(inner or [f"{prefix}{word}"])
    return out
