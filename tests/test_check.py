"""``wisar check``: a good set passes; each kind of broken set is reported naming the file and the field,
and all problems come at once."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pandas as pd
import pytest

from stimuli.check import Problem, check_set
from stimuli.video import VideoWriter
from wisar.cli import main


@pytest.fixture()
def good_set(tmp_path, short_synth_set):
    root = tmp_path / "set"
    shutil.copytree(short_synth_set, root)
    return root


def _manifest(root):
    return json.loads((root / "manifest.json").read_text())


def _write_manifest(root, data):
    (root / "manifest.json").write_text(json.dumps(data))


def _entry(data, vid):
    i = next(k for k, v in enumerate(data["videos"]) if v["id"] == vid)
    return i, data["videos"][i]


def _forty_frame_ir(path):
    """Replace the IR video at ``path`` with one of 40 flat frames (its pair has more)."""
    path.unlink()
    with VideoWriter(path, fps=30.0, size=(320, 240), is_color=False) as w:
        for _ in range(40):
            w.write(np.full((240, 320), 80, np.uint8))


def _only(problems, *, file_end, field_part):
    hits = [p for p in problems if p.file.endswith(file_end) and field_part in p.field]
    assert hits, f"no problem on {file_end} / {field_part} in {[str(p) for p in problems]}"
    return hits[0]


def test_good_set_passes_and_cli_exits_0(good_set, capsys):
    assert check_set(good_set) == []
    assert main(["check", str(good_set), "--quiet"]) == 0
    assert "usable" in capsys.readouterr().out


def test_deleted_video_is_reported_with_its_manifest_field(good_set):
    data = _manifest(good_set)
    i, v = _entry(data, "v3")
    (good_set / v["ir"]).unlink()
    p = _only(check_set(good_set), file_end="manifest.json", field_part=f"videos[{i}] (v3).ir")
    assert v["ir"] in p.message and "does not exist" in p.message


def test_wrong_frame_count_names_the_video_and_frames(good_set):
    data = _manifest(good_set)
    i, v = _entry(data, "v2")
    v["frames"] += 5
    _write_manifest(good_set, data)
    problems = check_set(good_set)
    p = _only(problems, file_end=v["visible"], field_part=f"videos[{i}] (v2).frames")
    assert f"declares {v['frames']} frames" in p.message and f"decodes {v['frames'] - 5}" in p.message
    _only(problems, file_end=v["ir"], field_part="(v2).frames")


def test_visible_and_ir_of_unequal_length_are_reported(good_set):
    data = _manifest(good_set)
    i, v = _entry(data, "t1")
    _forty_frame_ir(good_set / v["ir"])
    problems = check_set(good_set)
    p = _only(problems, file_end="manifest.json", field_part=f"videos[{i}] (t1).ir")
    assert "equal frame counts" in p.message and "40" in p.message


def test_duplicate_study_number_is_reported(good_set):
    data = _manifest(good_set)
    _, v = _entry(data, "v6")
    v["number"] = 2
    _write_manifest(good_set, data)
    problems = check_set(good_set)
    dup = _only(problems, file_end="manifest.json", field_part="videos")
    assert any("[2]" in p.message and "unique" in p.message for p in problems), [str(p) for p in problems]
    assert any("6" in p.message and "missing" in p.message for p in problems)
    assert isinstance(dup, Problem)


def test_target_outside_the_image_names_the_csv_and_the_box_columns(good_set):
    data = _manifest(good_set)
    _, v = _entry(data, "v1")
    path = good_set / v["targets"]
    df = pd.read_csv(path)
    df.loc[3, "x"] = 630.0  # 630 + w > 640
    df.to_csv(path, index=False)
    p = _only(check_set(good_set), file_end=v["targets"], field_part="x, y, w, h")
    assert "640x480" in p.message and "row 5" in p.message


def test_target_beyond_the_last_frame_is_reported(good_set):
    data = _manifest(good_set)
    _, v = _entry(data, "v7")
    path = good_set / v["targets"]
    df = pd.read_csv(path)
    df.loc[0, "frame"] = v["frames"] + 10
    df.to_csv(path, index=False)
    p = _only(check_set(good_set), file_end=v["targets"], field_part="frame")
    assert f"0 to {v['frames'] - 1}" in p.message


def test_bad_calibration_is_reported_with_its_field(good_set):
    cal = json.loads((good_set / "calibration.json").read_text())
    cal["W_ir_to_visible"] = [[1, 0, 0], [0, 1, 0], [0, 0, 0]]  # singular
    (good_set / "calibration.json").write_text(json.dumps(cal))
    p = _only(check_set(good_set), file_end="calibration.json", field_part="W_ir_to_visible")
    assert "invertible" in p.message


def test_calibration_size_mismatch_names_every_video_file(good_set):
    cal = json.loads((good_set / "calibration.json").read_text())
    cal["ir"]["image_size"] = [640, 512]
    (good_set / "calibration.json").write_text(json.dumps(cal))
    problems = check_set(good_set)
    ir_files = {p.file for p in problems if "640x512" in p.message}
    assert len(ir_files) == 10  # every IR video, each named
    assert all(f.endswith("_ir.mp4") for f in ir_files)
    assert all("320x240" in p.message for p in problems)


def test_missing_calibration_and_undecodable_video(good_set):
    data = _manifest(good_set)
    i, v = _entry(data, "v8")
    (good_set / "calibration.json").unlink()
    (good_set / v["visible"]).write_bytes(b"not a video at all" * 100)
    problems = check_set(good_set)
    _only(problems, file_end="manifest.json", field_part="calibration")
    p = _only(problems, file_end=v["visible"], field_part=f"videos[{i}] (v8).visible")
    assert "cannot open" in p.message or "decodes no frame" in p.message


def test_all_problems_are_reported_at_once_and_cli_exits_2(good_set, capsys):
    data = _manifest(good_set)
    _, v3 = _entry(data, "v3")
    (good_set / v3["visible"]).unlink()                    # a deleted file
    _entry(data, "v2")[1]["frames"] = 999                   # a wrong frame count
    _entry(data, "v6")[1]["number"] = 2                     # a duplicate number
    data["videos"] = [v for v in data["videos"] if v["role"] == "study"]  # no training video
    _write_manifest(good_set, data)
    path = good_set / _entry(data, "v1")[1]["targets"]
    df = pd.read_csv(path)
    df.loc[0, "y"] = -5.0                                   # a box outside the image
    df.to_csv(path, index=False)
    cal = json.loads((good_set / "calibration.json").read_text())
    cal["visible"]["image_size"] = [800, 600]               # a size mismatch
    (good_set / "calibration.json").write_text(json.dumps(cal))
    problems = check_set(good_set)
    text = "\n".join(str(p) for p in problems)
    for needle in ("does not exist", "999", "unique", "training", "inside the", "800x600"):
        assert needle in text, needle
    assert main(["check", str(good_set), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == len(problems) + 1  # one line per problem and a summary
    assert all(line.startswith("wisar check: ") for line in err)


def test_problem_prints_as_one_line_with_file_and_field():
    p = Problem("SET/manifest.json", "videos[0] (v1).fps", "must be a positive number, got 0")
    assert str(p) == "SET/manifest.json: field 'videos[0] (v1).fps' must be a positive number, got 0"
    assert "\n" not in str(p)


def test_check_prints_per_video_the_share_its_threshold_paints_and_warns_on_nothing(good_set, capsys):
    from stimuli.fusion import threshold_for_frame
    from stimuli.ir_input import iter_ir_frames
    from stimuli.stimulus_set import load_set

    data = _manifest(good_set)
    data.setdefault("fusion", {})["threshold"] = 160
    data["format"] = "wisar-stimuli/2"
    _write_manifest(good_set, data)
    assert main(["check", str(good_set), "--quiet", "--record"]) == 0  # the manifest changed on purpose
    out = capsys.readouterr().out
    sset = load_set(good_set)
    for v in sset.videos:  # the oracle: numpy's share of IR pixels above 160, frame by frame
        shares = [float((f > threshold_for_frame(f, 160)).mean()) for f in iter_ir_frames(v.ir)]
        assert f"{v.id}: threshold 160 paints {100 * np.mean(shares):.2f} % of the IR pixels on average " \
               f"(at most {100 * max(shares):.2f} %)" in out
    data["fusion"]["threshold"] = 255   # above every grey level: the combined display would show nothing
    _write_manifest(good_set, data)
    assert main(["check", str(good_set), "--quiet", "--record"]) == 0
    err = capsys.readouterr().err
    assert err.count("wisar check: warning: video ") == len(sset.videos)
    assert "the threshold paints nothing on any of the" in err


def test_a_process_decodes_a_videos_content_once_and_a_changed_file_again(good_set, tmp_path, monkeypatch):
    # the session's check before every session of a set: the second check (and that of a copy) decodes nothing
    # and finds what the first found; a video rewritten with other content is decoded again and its frames counted
    from stimuli import check
    from stimuli.stimulus_set import load_set

    calls = []
    real_file, real_ir = check._decode_file, check._decode_ir_source
    monkeypatch.setattr(check, "_decode_file", lambda p: calls.append(p.name) or real_file(p))
    monkeypatch.setattr(check, "_decode_ir_source", lambda p: calls.append(p.name) or real_ir(p))
    monkeypatch.setattr(check, "_DECODED", {})
    first = check_set(good_set)
    n_files = 2 * len(load_set(good_set).videos)
    assert first == [] and len(calls) >= n_files  # an IR video's decoder decodes it (its own call, and _decode_file)
    calls.clear()
    assert check_set(good_set) == first and calls == []
    copy = tmp_path / "copy"
    shutil.copytree(good_set, copy)
    assert check_set(copy) == [] and calls == []  # the same bytes under another name
    data = _manifest(copy)
    i, v = _entry(data, "t1")
    _forty_frame_ir(copy / v["ir"])
    p = _only(check_set(copy), file_end="manifest.json", field_part=f"videos[{i}] (t1).ir")
    assert "equal frame counts" in p.message and "40" in p.message
    assert calls == [v["ir"].rsplit("/", 1)[-1]] * 2  # that file alone, decoded again
    assert check_set(good_set) == []  # the original's content is still the original's result


def test_threshold_tallies_are_counted_once_per_ir_content_and_rule_and_each_caller_gets_its_own(good_set,
                                                                                               monkeypatch):
    from stimuli import check
    from stimuli.fusion import threshold_for_frame
    from stimuli.stimulus_set import load_set

    monkeypatch.setattr(check, "_DECODED", {})
    decoded = []
    import stimuli.ir_input as ir_input  # threshold_tallies imports iter_ir_frames from it where it is used

    real_iter = ir_input.iter_ir_frames
    monkeypatch.setattr(ir_input, "iter_ir_frames", lambda p, **kw: decoded.append(p) or real_iter(p, **kw))
    first = dict(check.threshold_tallies(good_set, threshold=160))
    sset = load_set(good_set)
    assert len(decoded) == len(sset.videos)
    for v in sset.videos:  # the oracle: numpy's share of the IR pixels above 160, frame by frame
        shares = [float((f > threshold_for_frame(f, 160)).mean()) for f in real_iter(v.ir)]
        assert first[v.id].frames == len(shares)
        assert first[v.id].mean_share == pytest.approx(np.mean(shares), abs=1e-12)
    first["v1"].add(1.0, 0, 0.0)  # a caller adding to its tally does not change the next caller's
    decoded.clear()
    again = dict(check.threshold_tallies(good_set, threshold=160))
    assert decoded == [] and again["v1"].frames == first["v1"].frames - 1
    other = dict(check.threshold_tallies(good_set, threshold=200))  # another rule: counted again
    assert len(decoded) == len(sset.videos) and other["v1"].mean_share < again["v1"].mean_share
