"""The shared output helper (wisar_common/outputs.py), the set identity, and write failures injected in-process.

The oracle for "same file" is the file system itself: hard links and
symlinks made with ``os.link`` / ``os.symlink``; for the errno texts, the
``errno`` module's names.
"""

from __future__ import annotations

import errno
import json
import os
import shutil
from pathlib import Path

import pytest

from wisar_common.errors import InputError
from wisar_common.outputs import write_json_atomic
from wisar_common.outputs import atomic_file, os_error, refuse_inputs, same_file, staged_dir
from study.datalog import clear_failed_start
from wisar_common.formats.session import CsvLog, run_folder_state


def test_same_file_sees_hard_links_and_symlinks_but_not_copies(tmp_path):
    a = tmp_path / "a.mp4"
    a.write_bytes(b"video")
    os.link(a, tmp_path / "hard.mp4")
    os.symlink(a, tmp_path / "soft.mp4")
    shutil.copyfile(a, tmp_path / "copy.mp4")
    assert same_file(a, tmp_path / "hard.mp4")
    assert same_file(a, tmp_path / "soft.mp4")
    assert same_file(a, tmp_path / "sub" / ".." / "a.mp4")
    assert not same_file(a, tmp_path / "copy.mp4")
    assert not same_file(a, tmp_path / "missing.mp4")
    with pytest.raises(InputError, match="link to the same file"):
        refuse_inputs(tmp_path / "hard.mp4", [None, a])


def test_atomic_file_keeps_the_old_file_when_the_writer_fails_and_leaves_no_temporary(tmp_path):
    out = tmp_path / "out.txt"
    out.write_text("old")
    with pytest.raises(RuntimeError):
        with atomic_file(out) as tmp:
            tmp.write_text("half")
            raise RuntimeError("the writer died")
    assert out.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.txt"]
    with atomic_file(out) as tmp:
        assert tmp.parent == tmp_path and tmp.suffix == ".txt"  # same folder (atomic rename), same suffix (codec)
        tmp.write_text("new")
    assert out.read_text() == "new"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.txt"]


def test_atomic_file_refuses_an_input_and_a_folder_before_writing(tmp_path):
    inp = tmp_path / "in.mp4"
    inp.write_bytes(b"x")
    with pytest.raises(InputError, match="is the input"):
        with atomic_file(inp, inputs=[inp]):
            pytest.fail("must not get here")
    with pytest.raises(InputError, match="is a folder"):
        with atomic_file(tmp_path):
            pytest.fail("must not get here")
    with pytest.raises(InputError, match="does not exist"):
        with atomic_file(tmp_path / "nope" / "x.mp4"):
            pytest.fail("must not get here")
    assert inp.read_bytes() == b"x"


def test_staged_dir_moves_a_complete_folder_in_and_leaves_nothing_when_it_fails(tmp_path):
    out = tmp_path / "a" / "b" / "out"
    with pytest.raises(ValueError):
        with staged_dir(out) as stage:
            (stage / "x.png").write_bytes(b"1")
            raise ValueError("render failed")
    assert list(tmp_path.iterdir()) == []  # neither the folder nor the parents it created
    with staged_dir(out) as stage:
        (stage / "x.png").write_bytes(b"1")
    assert [p.name for p in out.iterdir()] == ["x.png"]
    with pytest.raises(InputError, match="already holds files"):
        with staged_dir(out):
            pytest.fail("must not get here")
    # replace_files: each file replaced, other files kept
    (out / "keep.txt").write_text("mine")
    with staged_dir(out, replace_files=True) as stage:
        (stage / "x.png").write_bytes(b"2")
    assert (out / "x.png").read_bytes() == b"2" and (out / "keep.txt").read_text() == "mine"
    assert sorted(p.name for p in out.parent.iterdir()) == ["out"]


@pytest.mark.parametrize("code, verb, words", [(errno.EROFS, "write", "read-only"),
                                               (errno.ENOSPC, "write", "disk is full"),
                                               (errno.ENOTDIR, "use", "not a folder"),
                                               (errno.EACCES, "use", "permission denied")])
def test_os_error_is_one_line_naming_path_what_happened_errno_and_what_to_do(code, verb, words):
    msg = str(os_error(OSError(code, os.strerror(code), "/x/y"), "/x/y"))
    assert msg.startswith(f"/x/y: cannot {verb} it: ") and words in msg
    assert f"({errno.errorcode[code]})" in msg and "; " in msg and "\n" not in msg


def test_write_json_atomic_on_a_failing_disk_leaves_the_old_file_and_no_temporary(tmp_path, monkeypatch):
    path = tmp_path / "session.json"
    write_json_atomic(path, {"status": "running"})

    def full(fd):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(os, "fsync", full)
    with pytest.raises(OSError):
        write_json_atomic(path, {"status": "interrupted"})
    monkeypatch.undo()
    assert json.loads(path.read_text()) == {"status": "running"}
    assert [p.name for p in tmp_path.iterdir()] == ["session.json"]


def test_csvlog_cuts_a_row_that_went_out_only_in_part(tmp_path, monkeypatch):
    import wisar_common.formats.session as dl

    log = CsvLog(tmp_path / "r.csv", ("a", "b"))
    log.write({"a": 1, "b": 2})
    real_write = os.write

    def half(fd, data):  # the disk fills up in the middle of a row
        real_write(fd, data[: len(data) // 2])
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(dl.os, "write", half)
    with pytest.raises(OSError):
        log.write({"a": 333333, "b": 444444})
    monkeypatch.undo()
    log.write({"a": 5, "b": 6})
    log.close()
    assert (tmp_path / "r.csv").read_text() == "a,b\n1,2\n5,6\n"


def test_run_folder_states_and_clearing_a_failed_start(tmp_path):
    f = tmp_path / "run-0042"
    assert run_folder_state(f) == "absent"
    f.mkdir()
    (f / ".lock").write_text("")
    (f / "events.csv").write_bytes(b"")
    (f / "schedule.json").write_text("{}")
    assert run_folder_state(f) == "restartable"
    (f / "responses.csv").write_text("run,phase\n1,study\n")
    assert run_folder_state(f) == "resumable"
    with pytest.raises(InputError, match="recorded session data"):
        clear_failed_start(f)
    (f / "responses.csv").unlink()
    (f / "notes.txt").write_text("the experimenter's own file")
    with pytest.raises(InputError, match="did not write"):
        clear_failed_start(f)
    (f / "notes.txt").unlink()
    assert sorted(clear_failed_start(f)) == [".lock", "events.csv", "schedule.json"]
    (f / "session.json").write_text('{"format": "wisar-session/1", "sta')  # damaged: no longer wedges the run
    assert run_folder_state(f) == "restartable"


# ------------------------------------------------------------------------------ injected failure in a session


@pytest.fixture(scope="module")
def stim(short_synth_set):
    return short_synth_set


def test_a_write_failure_mid_session_stops_it_interrupted_and_resume_completes(stim, tmp_path, monkeypatch):
    """No root needed: the questionnaire log fails with ENOSPC at its 4th row, as a full disk would."""
    from study.agents import OracleAgent
    from study.session import SessionConfig, run_session
    from tests.helpers.files import rows

    cfg = SessionConfig(run=3, set_path=stim, sessions_dir=tmp_path / "s", audio="none", clock="virtual",
                        window_size=(320, 240), check_set=False)
    real = CsvLog.write
    count = {"n": 0}

    def failing(self, row):
        if self.path.name == "questionnaire.csv":
            count["n"] += 1
            if count["n"] == 4:
                raise OSError(errno.ENOSPC, "No space left on device", str(self.path))
        return real(self, row)

    monkeypatch.setattr(CsvLog, "write", failing)
    with pytest.raises(InputError, match="the disk is full") as info:
        run_session(cfg, agent=OracleAgent(), draw_videos=False)  # undrawn: the same files (tests/test_frame_cache.py)
    assert "stopped as interrupted" in str(info.value) and "--resume" in str(info.value)
    folder = tmp_path / "s" / "run-0003"
    assert json.loads((folder / "session.json").read_text())["status"] == "interrupted"
    kept = rows(folder / "questionnaire.csv")
    assert len(kept) == 3
    assert not (folder / ".reserve").exists()
    monkeypatch.undo()
    from dataclasses import replace

    run_session(replace(cfg, resume=True), agent=OracleAgent(), draw_videos=False)
    d = json.loads((folder / "session.json").read_text())
    assert d["status"] == "completed" and d["resumes"][0]["previous_status"] == "interrupted"
    after = rows(folder / "questionnaire.csv")
    assert after[:3] == kept
    keys = [(r["form"], r["item"]) for r in after]
    assert len(keys) == len(set(keys))  # nothing asked twice


def test_set_identity_is_cached_by_size_and_mtime_and_sees_a_changed_video(stim, tmp_path, monkeypatch):
    from stimuli.stimulus_set import identity as si, load_set

    s = tmp_path / "set"
    shutil.copytree(stim, s)
    sset = load_set(s)
    first = si.set_identity(sset)
    assert (s / si.CACHE_NAME).is_file()
    assert set(first["files"]) >= {"manifest.json", "calibration.json", "videos/v1_visible.mp4",
                                   "targets/v1_targets.csv"}
    import hashlib

    assert first["files"]["videos/v2_ir.mp4"] == hashlib.sha256((s / "videos/v2_ir.mp4").read_bytes()).hexdigest()
    calls = []
    monkeypatch.setattr(si, "sha256_file", lambda p: calls.append(p) or "x")
    assert si.set_identity(sset) == first and calls == []  # nothing re-read: sizes and mtimes match
    monkeypatch.undo()
    shutil.copyfile(s / "videos/v3_visible.mp4", s / "videos/v2_visible.mp4")
    diff = si.compare_identity(first, sset)
    assert "videos/v2_visible.mp4 changed" in diff and "v3" not in diff


def test_check_written_refuses_a_truncated_video_and_accepts_a_whole_one(tmp_path):
    import numpy as np

    from stimuli.video import VideoWriter, check_written

    path = tmp_path / "v.mp4"
    with VideoWriter(path, fps=30, size=(64, 48)) as w:
        for i in range(20):
            w.write(np.full((48, 64, 3), i * 10, np.uint8))
    w.verify()
    check_written(path, 20)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])  # what a disk that filled up leaves
    with pytest.raises(OSError, match="cannot be read back") as info:
        check_written(path, 20)
    assert info.value.filename == str(path)


def test_set_identity_covers_each_frame_of_an_ir_frame_folder(tmp_path):
    """A 16-bit IR folder is content frame by frame: one changed frame is named, not the folder."""
    from types import SimpleNamespace

    from stimuli.stimulus_set import compare_identity, set_files, set_identity

    root = tmp_path / "set"
    (root / "v1_ir").mkdir(parents=True)
    for k in range(3):
        (root / "v1_ir" / f"frame_{k:06d}.png").write_bytes(bytes([k]) * 10)
    for name in ("manifest.json", "calibration.json", "v1_visible.mp4", "v1_targets.csv"):
        (root / name).write_text(name)
    video = SimpleNamespace(visible=root / "v1_visible.mp4", ir=root / "v1_ir", targets=root / "v1_targets.csv")
    sset = SimpleNamespace(root=root, manifest_path=root / "manifest.json", calibration=root / "calibration.json",
                           videos=[video])
    assert sorted(k for k in set_files(sset) if k.startswith("v1_ir/")) == [
        f"v1_ir/frame_{k:06d}.png" for k in range(3)]
    before = set_identity(sset)
    (root / "v1_ir" / "frame_000001.png").write_bytes(b"changed")
    diff = compare_identity(before, sset)
    assert "v1_ir/frame_000001.png changed" in diff and "frame_000000" not in diff


def test_check_output_file_refuses_what_atomic_file_would_before_any_work(tmp_path):
    from wisar_common.outputs import check_output_file

    inp = tmp_path / "in.mp4"
    inp.write_bytes(b"x")
    with pytest.raises(InputError, match="an empty file name"):
        check_output_file("", option="--json")
    with pytest.raises(InputError, match="is the input"):
        check_output_file(inp, inputs=[inp], option="--json")
    with pytest.raises(InputError, match=r"suffix '\.txt'; the plot can be written as \.png, \.pdf"):
        check_output_file(tmp_path / "x.txt", suffixes=(".png", ".pdf"), what="plot", option="--plot")
    with pytest.raises(InputError, match="no suffix"):
        check_output_file(tmp_path / "x", suffixes=(".png",), option="--plot")
    with pytest.raises(InputError, match="not UTF-8"):
        check_output_file(tmp_path / os.fsdecode(b"caf\xe9.json"), option="--json")
    assert check_output_file(tmp_path / "ok.PNG", suffixes=(".png",)) == tmp_path / "ok.PNG"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in.mp4"]  # nothing written, not even a probe


def test_distinct_outputs_refuses_one_path_named_by_two_options(tmp_path):
    from wisar_common.outputs import distinct_outputs

    distinct_outputs([("--json", tmp_path / "a.json"), ("--plot", tmp_path / "a.png"), ("--x", None)])
    with pytest.raises(InputError, match="--json .*a.png and --plot .*a.png: the same file"):
        distinct_outputs([("--json", tmp_path / "a.png"), ("--plot", tmp_path / "sub" / ".." / "a.png")])


def test_os_error_names_the_users_path_not_the_hidden_temporary_beside_it(tmp_path):
    out = tmp_path / "cut.mkv"
    exc = OSError(errno.ENOSPC, "No space left on device", str(tmp_path / ".cut.tmp-12-abcd.mkv"))
    msg = str(os_error(exc, out))
    assert msg.startswith(f"{out}: cannot write it: the disk is full (ENOSPC)") and ".tmp-" not in msg
    other = OSError(errno.EACCES, "Permission denied", "/etc/other")
    assert "[/etc/other]" in str(os_error(other, out))  # a file that is not ours is still named


def test_finite_field_names_nan_infinity_and_the_range():
    from wisar_common.inputs import finite_field

    kw = dict(name="ir_fps_measured", source="s.json", lo=0.0, hi=1e4, lo_open=True, what="frames per second")
    assert finite_field(9.5, **kw) == 9.5
    for value, text in ((float("nan"), "is NaN"), (float("inf"), "is infinite"), (1e5, "outside the sensible"),
                        (0, "outside the sensible"), ("12", "got '12'"), (None, "got None"), (True, "got True")):
        with pytest.raises(InputError, match=text):
            finite_field(value, **kw)


def test_a_name_that_is_not_utf8_is_refused_before_opencv_sees_it(tmp_path):
    from stimuli.video import open_capture
    from wisar_common.inputs import opencv_path, path_text_problem

    name = tmp_path / os.fsdecode(b"caf\xe9.mp4")
    name.write_bytes(b"x")  # OpenCV 5.1 crashes the process (segmentation fault) on this name
    assert "not UTF-8" in path_text_problem(name) and path_text_problem(tmp_path / "café.mp4") == ""
    with pytest.raises(InputError, match=r"caf\\xe9\.mp4: cannot open this video: the name has bytes"):
        opencv_path(name, what="video")
    with pytest.raises(InputError, match="not UTF-8"):
        open_capture(name)
    with pytest.raises(InputError, match="is a folder, not a video file"):
        open_capture(tmp_path)
