"""Bad input and failing disks, from the outside: every writing command, as a user runs it.

Each row of :data:`CASES` is one case: how to prepare it, the command line,
and a piece of the one error line it must print. Every case must

- exit with status 2,
- print no traceback, and exactly one error line (the last line of stderr),
  and nothing from FFmpeg,
- leave the workspace as it was: no new file or folder (no temporary file,
  no empty output folder), no file changed.

To add a case, add a row: ``Case(id, argv, expect, setup=...)``, where
``argv`` and ``setup`` take the workspace (:class:`WS`). Cases that need a
read-only or a full disk use a small tmpfs and run only as root (CI runs as
root); elsewhere they are skipped.

A case runs ``wisar.cli.main`` in the test's process with file descriptors 1
and 2 caught (tests/helpers/promise_runner.py ``run_case``: FFmpeg's own output
is caught too, a traceback is reported as one), about 2 CPU-s cheaper than a
process of its own each. The cases marked ``process`` run as real ``python -m
wisar.cli`` processes instead: at least one per command, so that the exit
status of the real entry point is proved for each, and the decoding of damaged
videos, which could crash a process. The tests after the table run ``check``,
``analyze``, the rig check and the resumed or cleared ``wisar run`` sessions
in-process the same way (tests/helpers/env.py ``wisar_in_process``), except the
still image named .mp4 and the full disk, which run as processes.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
import pytest

from tests.helpers.env import headless_env, wisar_in_process

def _probe_mount() -> bool:
    """Whether this process may mount a tmpfs (root with CAP_SYS_ADMIN, as in CI): tried once, for real."""
    import tempfile

    if not (hasattr(os, "geteuid") and os.geteuid() == 0 and shutil.which("mount") and shutil.which("umount")):
        return False
    d = tempfile.mkdtemp(prefix="wisar-mount-probe-")
    try:
        ok = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=16k", "tmpfs", d], capture_output=True).returncode == 0
        if ok:
            subprocess.run(["umount", d], check=False)
        return ok
    finally:
        os.rmdir(d)


CAN_MOUNT = _probe_mount()


@dataclass
class WS:
    """The shared workspace: a set, a finished session, a rig folder, a read-only folder."""

    root: Path
    set: Path
    sessions: Path
    rig: Path
    ro: Path | None  # a read-only tmpfs (None when not root)
    full: Path | None = None  # a 40 KB tmpfs: full after a few frames of video (None when not root)

    def p(self, *parts: str) -> Path:
        return self.root.joinpath(*parts)


@dataclass(frozen=True)
class Case:
    id: str
    argv: Callable[[WS], list]
    expect: str
    setup: Callable[[WS], None] | None = None
    needs_mount: bool = False
    absent: str = ""  # text that must not appear on stderr (e.g. a misleading old message)
    process: bool = False  # run as a real `python -m wisar.cli` process, not in the test's process


def wisar(*args, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "wisar.cli", *map(str, args)], env=headless_env(),
                          capture_output=True, text=True, timeout=timeout)


def _mount_tmpfs(path: Path, *, size: str, ro: bool = False) -> None:
    path.mkdir(parents=True, exist_ok=True)
    subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}" + (",ro" if ro else ""), "tmpfs", str(path)],
                   check=True)


def _umount(path: Path) -> None:
    subprocess.run(["umount", str(path)], check=False)


def _video(path: Path, *, frames: int, fps: float, size: tuple[int, int]) -> Path:
    import cv2

    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, size)
    for i in range(frames):
        w.write(np.full((size[1], size[0], 3), (i * 7) % 255, np.uint8))
    w.release()
    return path


@pytest.fixture(scope="module")
def ws(tmp_path_factory, short_synth_set):
    from stimuli.stimulus_set import load_set, record_identity
    from stimuli.synthetic.rig import render_rig_set
    from study.agents import OracleAgent
    from study.session import SessionConfig, run_session

    root = tmp_path_factory.mktemp("bad-input")
    sset = root / "set"
    shutil.copytree(short_synth_set, sset)
    record_identity(load_set(sset))
    sessions = root / "sessions"
    run_session(SessionConfig(run=1, set_path=sset, sessions_dir=sessions, audio="none", clock="virtual",
                              window_size=(320, 240), check_set=False), agent=OracleAgent(),
                draw_videos=False)  # nobody sees it: the same session files (tests/test_frame_cache.py)
    rig = root / "rig"
    render_rig_set(rig, pairs=2, seed=1)
    cal = load_set(sset)
    v1 = cal.video("v1")
    import cv2

    # inputs for the fuse cases: a 15 fps IR of the same size and length, a PNG named .mp4, a truncated mp4
    cap = cv2.VideoCapture(str(v1.ir))
    ir_size = (int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)))
    cap.release()
    _video(root / "ir15.mp4", frames=v1.frames, fps=v1.fps / 2, size=ir_size)
    cv2.imwrite(str(root / "still.png"), np.zeros((480, 640, 3), np.uint8))
    os.replace(root / "still.png", root / "still.mp4")
    data = v1.visible.read_bytes()
    (root / "truncated.mp4").write_bytes(data[: len(data) // 2])
    (root / "afile").write_text("not a folder\n")
    (root / "emptyfile").write_bytes(b"")
    ro = full = None
    if CAN_MOUNT:
        ro, full = root / "ro", root / "full"
        _mount_tmpfs(ro, size="1m", ro=True)
        _mount_tmpfs(full, size="40k")
    try:
        yield WS(root=root, set=sset, sessions=sessions, rig=rig, ro=ro, full=full)
    finally:
        for m in (ro, full):
            if m is not None:
                _umount(m)


def _v(w: WS, name: str) -> Path:
    """A video file of the workspace's set."""
    return w.set / "videos" / name


def _fuse_files(w: WS, visible=None, ir=None) -> list:
    return ["--visible", visible or _v(w, "v1_visible.mp4"), "--ir", ir or _v(w, "v1_ir.mp4"),
            "--calibration", w.set / "calibration.json"]


def _hardlink_ir(w: WS) -> None:
    link = w.p("ir_link.mp4")
    if not link.exists():
        os.link(_v(w, "v1_ir.mp4"), link)


CASES = [
    # -- fuse ------------------------------------------------------------------------------------------
    Case("fuse-out-is-visible-input", lambda w: ["fuse", *_fuse_files(w), "--out", _v(w, "v1_visible.mp4")],
         "is the input"),
    Case("fuse-out-is-ir-input-in-set", lambda w: ["fuse", w.set, "v1", "--out", _v(w, "v1_ir.mp4")],
         "is the input"),
    Case("fuse-out-is-another-video-of-the-set",
         lambda w: ["fuse", w.set, "v1", "--out", _v(w, "v2_visible.mp4")], "is the input"),
    Case("fuse-out-is-hard-link-of-input", lambda w: ["fuse", *_fuse_files(w), "--out", w.p("ir_link.mp4")],
         "link to the same file", setup=_hardlink_ir),
    Case("fuse-out-read-only-folder", lambda w: ["fuse", *_fuse_files(w), "--out", w.ro / "f.mp4"],
         "read-only", needs_mount=True, absent="another suffix"),
    Case("fuse-onto-a-full-disk", lambda w: ["fuse", *_fuse_files(w), "--out", w.full / "f.mp4"],
         "the disk is full", needs_mount=True),
    Case("fuse-30fps-with-15fps", lambda w: ["fuse", *_fuse_files(w, ir=w.p("ir15.mp4")), "--out", w.p("o.mp4")],
         "runs at 30 fps but"),
    Case("fuse-png-named-mp4", lambda w: ["fuse", *_fuse_files(w, visible=w.p("still.mp4")), "--out", w.p("o.mp4")],
         "is a PNG image", absent="-9223372036854775808", process=True),
    Case("fuse-truncated-mp4",
         lambda w: ["fuse", *_fuse_files(w, visible=w.p("truncated.mp4")), "--out", w.p("o.mp4")],
         "damaged", absent="moov atom not found", process=True),
    # -- run -------------------------------------------------------------------------------------------
    Case("run-sessions-is-a-file", lambda w: ["run", "--run", 5, "--set", w.set, "--sessions", w.p("afile"),
                                              "--agent", "oracle", "--clock", "virtual", "--audio", "none"],
         "is a file", process=True),
    Case("run-sessions-under-a-file", lambda w: ["run", "--run", 5, "--set", w.set, "--sessions", w.p("afile", "s"),
                                                 "--agent", "oracle", "--clock", "virtual", "--audio", "none"],
         "is a file"),
    Case("run-sessions-read-only", lambda w: ["run", "--run", 5, "--set", w.set, "--sessions", w.ro / "s",
                                              "--agent", "oracle", "--clock", "virtual", "--audio", "none"],
         "read-only", needs_mount=True),
    Case("run-negative-virtual-rate", lambda w: ["run", "--run", 5, "--set", w.set, "--agent", "oracle", "--clock",
                                                 "virtual", "--virtual-real-s-per-s", "-1"],
         "expected seconds"),
    Case("run-virtual-rate-with-real-clock", lambda w: ["run", "--run", 5, "--set", w.set,
                                                        "--virtual-real-s-per-s", "0.3"],
         "only applies with --clock virtual"),
    Case("run-check-with-run", lambda w: ["run", "--check", "--run", 3], "drop --run"),
    Case("run-check-with-agent", lambda w: ["run", "--check", "--agent", "oracle"], "drop --agent"),
    Case("run-existing-session-without-resume", lambda w: ["run", "--run", 1, "--set", w.set, "--sessions",
                                                           w.sessions, "--agent", "oracle", "--clock", "virtual",
                                                           "--audio", "none"],
         "already has a session folder"),
    # -- simulate --------------------------------------------------------------------------------------
    Case("simulate-sessions-is-a-file", lambda w: ["simulate", "--runs", "2-3", "--set", w.set, "--sessions",
                                                   w.p("afile")],
         "is a file", process=True),
    Case("simulate-sessions-read-only", lambda w: ["simulate", "--runs", "2-3", "--set", w.set, "--sessions",
                                                   w.ro / "s"],
         "read-only", needs_mount=True),
    # -- demo ------------------------------------------------------------------------------------------
    Case("demo-out-is-a-file", lambda w: ["demo", "--out", w.p("afile")], "is a file", absent="not empty",
         process=True),
    # -- analyze ---------------------------------------------------------------------------------------
    Case("analyze-out-is-a-file", lambda w: ["analyze", w.sessions, "--set", w.set, "--out", w.p("afile")],
         "is a file", process=True),
    Case("analyze-out-under-a-file", lambda w: ["analyze", w.sessions, "--set", w.set, "--out", w.p("afile", "r")],
         "is a file"),
    Case("analyze-out-read-only", lambda w: ["analyze", w.sessions, "--set", w.set, "--out", w.ro / "rep"],
         "read-only", needs_mount=True),
    Case("analyze-out-is-the-sessions-folder", lambda w: ["analyze", w.sessions, "--set", w.set, "--out",
                                                          w.sessions],
         "is the input"),
    # -- synth -----------------------------------------------------------------------------------------
    Case("synth-onto-empty-file", lambda w: ["synth", w.p("emptyfile"), "--duration-s", 3],
         "is a file", absent="not empty", process=True),
    Case("synth-onto-a-full-disk", lambda w: ["synth", w.full / "newset", "--duration-s", 3, "--workers", 1,
                                              "--calibration", w.set / "calibration.json"],
         "the disk is full", needs_mount=True),
    Case("synth-read-only", lambda w: ["synth", w.ro / "newset", "--duration-s", 3], "read-only", needs_mount=True),
    # -- rig render, calibrate -------------------------------------------------------------------------
    Case("rig-render-bad-rows-leaves-no-folder", lambda w: ["rig", "render", w.p("newrig"), "--pairs", 1,
                                                            "--rows", 100, "--cols", 100],
         ""),
    Case("rig-render-over-existing-rig", lambda w: ["rig", "render", w.rig, "--pairs", 1], "already holds files",
         process=True),
    Case("calibrate-out-read-only", lambda w: ["calibrate", w.rig, "--out", w.ro / "c.json"], "read-only",
         needs_mount=True),
    Case("calibrate-out-is-a-rig-image", lambda w: ["calibrate", w.rig, "--out", w.rig / "pair00_visible.png"],
         "is the input", process=True),
    Case("calibrate-report-read-only", lambda w: ["calibrate", w.rig, "--out", w.p("c.json"), "--report",
                                                  w.ro / "report"], "read-only", needs_mount=True),
]


def _snapshot(root: Path) -> dict:
    out = {}
    for dirpath, dirnames, filenames in os.walk(root):
        for name in dirnames + filenames:
            p = Path(dirpath) / name
            st = p.lstat()
            out[str(p.relative_to(root))] = (p.is_dir(), st.st_size if not p.is_dir() else 0, st.st_mtime_ns
                                             if not p.is_dir() else 0)
    return out


def assert_one_error_line(proc: subprocess.CompletedProcess, expect: str, *, absent: str = "") -> str:
    err = proc.stderr
    assert "Traceback" not in err, err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert lines, f"no message on stderr; stdout: {proc.stdout}"
    errors = [ln for ln in lines if "error" in ln.lower()]
    assert len(errors) == 1 and errors[0] == lines[-1], err
    assert "moov atom not found" not in err and not any(ln.startswith("[") for ln in lines), err  # nothing from FFmpeg
    assert expect in lines[-1], lines[-1]
    if absent:
        assert absent not in err, err
    return lines[-1]


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_bad_input_exits_2_with_one_line_and_leaves_nothing_behind(ws, case):
    if case.needs_mount and ws.ro is None:
        pytest.skip("needs root to mount a read-only tmpfs")
    if case.setup is not None:
        case.setup(ws)
    before = _snapshot(ws.root)
    proc = wisar(*case.argv(ws)) if case.process else wisar_in_process(*case.argv(ws), cwd=ws.root)
    assert proc.returncode == 2, (proc.returncode, proc.stderr)
    assert_one_error_line(proc, case.expect, absent=case.absent)
    after = _snapshot(ws.root)
    assert after == before, {"new": sorted(set(after) - set(before)), "gone": sorted(set(before) - set(after)),
                             "changed": sorted(k for k in before if k in after and before[k] != after[k])}


# ------------------------------------------------------------------------------------------------ check


def _broken_set(ws: WS, tmp_path: Path, edit: Callable[[Path], None]) -> Path:
    s = tmp_path / "set"
    shutil.copytree(ws.set, s)
    edit(s)
    return s


def _manifest(s: Path) -> dict:
    return json.loads((s / "manifest.json").read_text())


def _write_manifest(s: Path, m: dict) -> None:
    (s / "manifest.json").write_text(json.dumps(m, indent=2))


def test_check_refuses_manifest_paths_that_leave_the_set(ws, tmp_path):
    def edit(s):
        m = _manifest(s)
        m["videos"][0]["targets"] = "../../../etc/hostname"
        m["videos"][1]["visible"] = "/etc/hostname"
        _write_manifest(s, m)

    s = _broken_set(ws, tmp_path, edit)
    proc = wisar_in_process("check", s, "--quiet")
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert "leads outside the set folder" in proc.stderr
    assert "absolute path '/etc/hostname'" in proc.stderr


def test_check_negative_frames_says_positive_not_0_to_minus_6(ws, tmp_path):
    def edit(s):
        m = _manifest(s)
        m["videos"][0]["frames"] = -5
        _write_manifest(s, m)

    proc = wisar_in_process("check", _broken_set(ws, tmp_path, edit), "--quiet")
    assert proc.returncode == 2
    assert "must be a positive integer, got -5" in proc.stderr
    assert "0 to -6" not in proc.stderr


def test_check_reports_every_bad_calibration_field_not_only_the_first(ws, tmp_path):
    def edit(s):
        c = json.loads((s / "calibration.json").read_text())
        c["ir"]["K"] = [[-1, 0, 0], [0, 1, 0], [0, 0, 1]]
        c["W_ir_to_visible"][0][0] = float("nan")
        (s / "calibration.json").write_text(json.dumps(c).replace("NaN", "NaN"))

    proc = wisar_in_process("check", _broken_set(ws, tmp_path, edit), "--quiet")
    assert proc.returncode == 2, proc.stderr
    assert "field 'ir.K'" in proc.stderr and "field 'W_ir_to_visible'" in proc.stderr, proc.stderr


def test_check_names_a_video_whose_content_changed_since_it_was_recorded(ws, tmp_path):
    def edit(s):
        # decodes fine, same size and frame count: only the content hash can tell
        shutil.copyfile(s / "videos" / "v3_visible.mp4", s / "videos" / "v2_visible.mp4")

    s = _broken_set(ws, tmp_path, edit)
    proc = wisar_in_process("check", s, "--quiet")
    assert proc.returncode == 2, proc.stderr
    assert "videos/v2_visible.mp4 changed" in proc.stderr
    ok = wisar_in_process("check", s, "--quiet", "--record")
    assert ok.returncode == 0, ok.stderr


def test_check_warns_about_one_target_id_in_two_videos(ws, tmp_path):
    import pandas as pd

    def edit(s):
        m = _manifest(s)
        a, b = m["videos"][0]["targets"], m["videos"][1]["targets"]
        ta, tb = pd.read_csv(s / a, dtype=str), pd.read_csv(s / b, dtype=str)
        tb.loc[tb["target_id"] == tb["target_id"].iloc[0], "target_id"] = ta["target_id"].iloc[0]
        tb.to_csv(s / b, index=False)

    s = _broken_set(ws, tmp_path, edit)
    wisar_in_process("check", s, "--quiet", "--record")
    proc = wisar_in_process("check", s, "--quiet")
    assert "warning:" in proc.stderr and "is used in videos" in proc.stderr, proc.stderr


# ------------------------------------------------------------------------------------------------ run


def _run_args(ws: WS, run: int, sessions: Path, *extra, set_path=None) -> list:
    return ["run", "--run", run, "--set", set_path or ws.set, "--sessions", sessions, "--agent", "oracle",
            "--clock", "virtual", "--audio", "none", "--window", "320x240", *extra]


def test_resume_against_a_set_with_the_same_manifest_but_other_targets_is_refused(ws, tmp_path):
    sessions = tmp_path / "sessions"
    shutil.copytree(ws.sessions / "run-0001", sessions / "run-0001")
    sj = sessions / "run-0001" / "session.json"
    d = json.loads(sj.read_text())
    d["status"] = "interrupted"
    sj.write_text(json.dumps(d))

    def edit(s):
        t = s / "targets" / "v1_targets.csv"
        lines = t.read_text().splitlines()
        t.write_text("\n".join(lines[:-1]) + "\n")  # one row fewer; manifest.json untouched

    other = _broken_set(ws, tmp_path, edit)
    from stimuli.stimulus_set import load_set, record_identity

    record_identity(load_set(other))  # a set of its own, checked and recorded: only the session can tell
    assert (other / "manifest.json").read_bytes() == (ws.set / "manifest.json").read_bytes()
    proc = wisar_in_process(*_run_args(ws, 1, sessions, "--resume", set_path=other))
    assert proc.returncode == 2
    line = assert_one_error_line(proc, "not the stimulus set")
    assert "targets/v1_targets.csv changed" in line


def test_a_wedged_run_folder_without_session_json_is_cleared_and_run(ws, tmp_path):
    sessions = tmp_path / "sessions"
    folder = sessions / "run-0042"
    folder.mkdir(parents=True)
    shutil.copyfile(ws.sessions / "run-0001" / "schedule.json", folder / "schedule.json")
    (folder / ".lock").write_text("")
    (folder / "events.csv").write_bytes(b"")
    proc = wisar_in_process(*_run_args(ws, 42, sessions, "--resume"))
    assert proc.returncode == 0, proc.stderr
    assert "starting run 42 afresh" in proc.stderr
    assert json.loads((folder / "session.json").read_text())["status"] == "completed"


def test_a_run_folder_that_lost_its_session_json_is_resumed(ws, tmp_path):
    sessions = tmp_path / "sessions"
    shutil.copytree(ws.sessions / "run-0001", sessions / "run-0001")
    (sessions / "run-0001" / "session.json").write_text('{"format": "wisar-session/1", "run": 1, "sta')
    proc = wisar_in_process(*_run_args(ws, 1, sessions))
    assert proc.returncode == 0, proc.stderr
    assert "rebuilding session.json" in proc.stderr
    assert (sessions / "run-0001" / "session.json.damaged").is_file()
    d = json.loads((sessions / "run-0001" / "session.json").read_text())
    assert d["status"] == "completed" and d["rebuilt"]


@pytest.mark.skipif(not CAN_MOUNT, reason="needs root to mount a small tmpfs")
def test_a_full_disk_stops_the_session_as_interrupted_and_resume_completes_once_there_is_room(ws, tmp_path):
    from tests.helpers.files import rows

    disk = tmp_path / "disk"
    # room to start (schedule.json and session.json carry the protocol text, some 23 kB each, and the
    # runner holds a reserve of one more session.json); full during training
    _mount_tmpfs(disk, size="160k")
    try:
        sessions = disk / "sessions"
        proc = wisar(*_run_args(ws, 7, sessions))
        assert proc.returncode == 2, proc.stderr
        line = assert_one_error_line(proc, "the disk is full")
        assert "--resume" in line
        folder = sessions / "run-0007"
        assert not [p.name for p in folder.iterdir() if ".tmp-" in p.name]
        assert json.loads((folder / "session.json").read_text())["status"] == "interrupted"
        assert "stopped as interrupted" in line
        for name in ("events.csv", "responses.csv", "questionnaire.csv"):
            if (folder / name).exists():
                text = (folder / name).read_text()
                assert text == "" or text.endswith("\n"), f"{name} keeps half a row"
        kept = {name: rows(folder / name) for name in ("responses.csv", "questionnaire.csv")
                if (folder / name).exists() and (folder / name).stat().st_size}
        subprocess.run(["mount", "-o", "remount,size=64m", str(disk)], check=True)
        # the resume in-process (~1.5 CPU-s of imports fewer): the full disk's exit status is the real process' above
        again = wisar_in_process(*_run_args(ws, 7, sessions, "--resume"))
        assert again.returncode == 0, again.stderr
        assert json.loads((folder / "session.json").read_text())["status"] == "completed"
        for name, before in kept.items():
            assert rows(folder / name)[:len(before)] == before  # every row written before the full disk kept
        done = rows(folder / "responses.csv")
        assert len({(r["phase"], r["trial"], r["pass"]) for r in done}) == len(done)  # nothing duplicated
    finally:
        _umount(disk)


def test_rig_check_with_audio_none_is_not_ok(ws):
    proc = wisar_in_process("run", "--check", "--set", ws.set, "--audio", "none", "--check-seconds", "0.5",
                            "--window", "320x240")
    assert proc.returncode == 1, proc.stderr
    report = json.loads(proc.stdout)
    assert report["ok"] is False and "tones" in report["not_checked"][0]


# ------------------------------------------------------------------------------------------------ analyze


def test_analyze_skips_unusable_sessions_with_their_reason_and_strict_stops(ws, tmp_path):
    import pandas as pd

    sessions = tmp_path / "sessions"
    shutil.copytree(ws.sessions, sessions)
    (sessions / "run-0002").mkdir()  # an empty run folder
    shutil.copytree(sessions / "run-0001", sessions / "run-0003")
    sj = sessions / "run-0003" / "session.json"
    sj.write_text(sj.read_text()[:40])  # truncated session.json
    shutil.copytree(sessions / "run-0001", sessions / "run-0004")
    (sessions / "run-0004" / "events.csv").unlink()
    out = tmp_path / "report"
    proc = wisar_in_process("analyze", sessions, "--set", ws.set, "--out", out)
    assert proc.returncode == 0, proc.stderr
    for folder, why in (("run-0002", "empty folder"), ("run-0003", "not valid JSON"),
                        ("run-0004", "events.csv: file not found")):
        assert f"skipped {folder}: " in proc.stderr and why in proc.stderr, proc.stderr
    table = pd.read_csv(out / "sessions.csv", keep_default_na=False)
    assert list(table.loc[table["used"], "folder"]) == ["run-0001"]
    assert all(table.loc[~table["used"], "reason"].str.startswith("skipped: "))
    assert "empty folder" in (out / "report.md").read_text()
    strict = wisar_in_process("analyze", sessions, "--set", ws.set, "--out", tmp_path / "r2", "--strict")
    assert strict.returncode == 2
    assert_one_error_line(strict, "--strict")
    assert not (tmp_path / "r2").exists()


def test_analyze_refuses_a_session_whose_stimuli_changed_naming_the_file(ws, tmp_path):
    def edit(s):
        t = s / "targets" / "v1_targets.csv"
        lines = t.read_text().splitlines()
        t.write_text("\n".join(lines[:-1]) + "\n")

    other = _broken_set(ws, tmp_path, edit)
    proc = wisar_in_process("analyze", ws.sessions, "--set", other, "--out", tmp_path / "rep")
    assert proc.returncode == 2
    line = assert_one_error_line(proc, "targets/v1_targets.csv changed")
    assert "no session can be used" in line
    assert not (tmp_path / "rep").exists()


def test_a_torn_last_responses_row_is_reported_not_scored_as_blank_answers(ws, tmp_path):
    import pandas as pd

    sessions = tmp_path / "sessions"
    shutil.copytree(ws.sessions, sessions)
    resp = sessions / "run-0001" / "responses.csv"
    lines = resp.read_text().splitlines()
    last = lines[-1].split(",")
    torn_trial = last[2]
    resp.write_text("\n".join(lines[:-1] + [",".join(last[:-3])]) + "\n")
    out = tmp_path / "report"
    proc = wisar_in_process("analyze", sessions, "--set", ws.set, "--out", out)
    assert proc.returncode == 0, proc.stderr
    assert f"line {len(lines)} is torn" in proc.stderr and f"study trial {torn_trial}" in proc.stderr
    table = pd.read_csv(out / "sessions.csv", keep_default_na=False)
    assert "torn" in table.loc[0, "reason"]
    assert "is torn" in (out / "report.md").read_text()


def test_check_reports_every_bad_value_of_a_targets_file(ws, tmp_path):
    import pandas as pd

    def edit(s):
        t = s / "targets" / "v1_targets.csv"
        df = pd.read_csv(t, dtype=str)
        df.loc[0, "kind"] = "dog"
        df.loc[len(df) - 1, "kind"] = "cat"
        df.loc[1, "w"] = "wide"
        df.to_csv(t, index=False)

    proc = wisar_in_process("check", _broken_set(ws, tmp_path, edit), "--quiet")
    assert proc.returncode == 2
    kind = [ln for ln in proc.stderr.splitlines() if "field 'kind'" in ln]
    assert len(kind) == 1 and "'cat'" in kind[0] and "'dog'" in kind[0] and "2 rows" in kind[0], proc.stderr
    assert "field 'w'" in proc.stderr and "'wide'" in proc.stderr



def test_check_names_a_still_image_renamed_mp4_and_suggests_no_frame_count(ws, tmp_path):
    def edit(s):
        shutil.copyfile(ws.p("still.mp4"), s / "videos" / "v4_visible.mp4")

    s = _broken_set(ws, tmp_path, edit)
    proc = wisar("check", s, "--quiet")
    assert proc.returncode == 2
    line = [ln for ln in proc.stderr.splitlines() if "v4_visible.mp4" in ln and "videos[3]" in ln]
    assert line and "is a PNG image, not a video" in line[0], proc.stderr
    assert "set 'frames' to 1" not in proc.stderr and "-9223372036854775808" not in proc.stderr
