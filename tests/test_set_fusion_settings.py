"""Fusion settings belong to the stimulus set (``wisar-stimuli/2``): read, checked, used by
``wisar fuse`` and ``wisar run`` unless overridden, named in the report; ``wisar check`` applies
what ``wisar run`` requires; video writers never change a frame size silently.

Outside oracles: the FramePipeline itself for expected frames (the CLI must produce exactly
what the library does with the set's settings), the thesis' numbers (150, 0.5, 300, 0.5 s / 0.5 s).
"""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from stimuli.calibration.factory import calibration_from_similarity
from wisar_common.formats.calibration import load_calibration, save_calibration
from wisar_common.errors import InputError
from stimuli.fusion import THESIS_FUSION, FramePipeline, FusionSettings
from stimuli.stimulus_set import load_set, parse_manifest
from stimuli.video import VideoWriter, iter_frames
from tests.helpers.env import wisar_in_process

FPS = 10.0
SIZE = (64, 48)


def wisar(*args, cwd=None) -> subprocess.CompletedProcess:
    """``wisar ARGS`` in this process (tests/helpers/env.py ``wisar_in_process``): what these commands make of
    the set's settings is the point, not the process (tests/test_bad_input.py runs each command as a real one)."""
    return wisar_in_process(*args, cwd=cwd)


def frames(n: int, seed: int):
    rng = np.random.default_rng(seed)
    vis = [rng.integers(0, 256, (SIZE[1], SIZE[0], 3), dtype=np.uint8) for _ in range(n)]
    ir = [rng.integers(0, 256, (SIZE[1], SIZE[0]), dtype=np.uint8) for _ in range(n)]
    return vis, ir


def make_set(root: Path, *, n_frames: int = 6, fusion=None, fmt="wisar-stimuli/2", study=False):
    """A set of one training video (and 8 study videos if ``study``), lossless FFV1, identity calibration."""
    root.mkdir(parents=True)
    save_calibration(calibration_from_similarity(1.0, 0.0, 0.0, visible_size=SIZE, ir_size=SIZE),
                     root / "calibration.json")
    vis, ir = frames(n_frames, 1)
    for name, seq, colour in (("vis.mkv", vis, True), ("ir.mkv", ir, False)):
        with VideoWriter(root / name, fps=FPS, size=SIZE, is_color=colour) as w:
            for f in seq:
                w.write(f)
    (root / "t.csv").write_text("target_id,kind,variant,detectable_in,frame,x,y,w,h\n")
    entry = {"visible": "vis.mkv", "ir": "ir.mkv", "fps": FPS, "frames": n_frames, "targets": "t.csv"}
    videos = [{"id": "t1", "role": "training", "number": None, **entry}]
    if study:
        videos += [{"id": f"v{k}", "role": "study", "number": k, **entry} for k in range(1, 9)]
    manifest = {"format": fmt, "name": "tiny", "calibration": "calibration.json", "videos": videos}
    if fusion is not None:
        manifest["fusion"] = fusion
    (root / "manifest.json").write_text(json.dumps(manifest))
    return root, vis, ir


# ------------------------------------------------------------------ the manifest

def test_a_version_1_set_reads_with_the_thesis_values(tmp_path):
    root, _, _ = make_set(tmp_path / "s", fmt="wisar-stimuli/1")
    sset = load_set(root)
    assert sset.format == "wisar-stimuli/1" and sset.fusion is None
    assert sset.fusion_settings() == THESIS_FUSION
    assert THESIS_FUSION.to_dict() == {"threshold": 150, "alpha": 0.5, "hue_deg": 300.0,
                                       "flicker_on_s": 0.5, "flicker_off_s": 0.5}
    assert sset.ir_input_settings().bits == 8


def test_a_version_2_set_carries_its_settings_and_missing_fields_are_the_thesis(tmp_path):
    root, _, _ = make_set(tmp_path / "s", fusion={"threshold": "scene:4:15", "alpha": 0.6})
    got = load_set(root).fusion_settings()
    assert got == FusionSettings(threshold="scene:4:15", alpha=0.6)
    assert (got.hue_deg, got.flicker_on_s, got.flicker_off_s) == (300.0, 0.5, 0.5)


@pytest.mark.parametrize("fusion, field, words", [
    ({"alpha": 1.5}, "fusion.alpha", "0-1"),
    ({"threshold": "hot"}, "fusion.threshold", "scene"),
    ({"flicker_on_s": 0}, "fusion.flicker_on_s", "> 0"),
    ({"opacity": 0.5}, "fusion", "unknown keys"),
])
def test_bad_fusion_fields_are_named(tmp_path, fusion, field, words):
    root, _, _ = make_set(tmp_path / "s", fusion=fusion)
    _, problems = parse_manifest(root)
    assert any(f"field '{field}'" in p and words in p for p in problems), problems
    with pytest.raises(InputError, match=field.replace(".", r"\.")):
        load_set(root)


def test_fusion_in_a_version_1_manifest_asks_for_version_2(tmp_path):
    root, _, _ = make_set(tmp_path / "s", fusion={"alpha": 0.4}, fmt="wisar-stimuli/1")
    _, problems = parse_manifest(root)
    assert any("wisar-stimuli/2" in p and "'fusion'" in p for p in problems), problems


def test_session_config_overrides_the_sets_settings(tmp_path):
    from study.session import SessionConfig

    root, _, _ = make_set(tmp_path / "s", fusion={"threshold": 90, "flicker_off_s": 0.25})
    sset = load_set(root)
    assert SessionConfig(run=1, set_path=root).fusion_settings(sset) == FusionSettings(threshold=90,
                                                                                      flicker_off_s=0.25)
    got = SessionConfig(run=1, set_path=root, threshold="p99", alpha=0.3).fusion_settings(sset)
    assert got == FusionSettings(threshold="p99", alpha=0.3, flicker_off_s=0.25)


# ---------------------------------------------------------------------- wisar fuse

@pytest.mark.slow
def test_wisar_fuse_uses_the_sets_threshold_and_flicker(tmp_path):
    root, vis, ir = make_set(tmp_path / "s", fusion={"threshold": 100, "alpha": 0.7, "hue_deg": 120,
                                                      "flicker_on_s": 0.2, "flicker_off_s": 0.2})
    out = tmp_path / "f.mkv"
    res = wisar("fuse", root, "t1", "--out", out)
    assert res.returncode == 0, res.stderr
    assert "threshold 100, alpha 0.7, hue 120 deg, flicker 0.2 s on / 0.2 s off (the set's)" in res.stdout
    pipe = FramePipeline(load_calibration(root / "calibration.json"), threshold=100, alpha=0.7, hue_deg=120)
    got = list(iter_frames(out))
    for i, (g, v, r) in enumerate(zip(got, vis, ir)):
        on = (i // 2) % 2 == 0  # 0.2 s at 10 fps: frames 0-1 on, 2-3 off, 4-5 on
        assert np.array_equal(g, pipe.fused(v, r) if on else v), i
    # an option overrides the set's value
    res = wisar("fuse", root, "t1", "--out", out, "--threshold", "200", "--flicker", "off")
    assert res.returncode == 0, res.stderr
    pipe200 = pipe.replace(threshold=200)
    assert all(np.array_equal(g, pipe200.fused(v, r)) for g, v, r in zip(iter_frames(out), vis, ir))


# -------------------------------------------------------- wisar check = wisar run

@pytest.mark.slow
def test_wisar_check_refuses_videos_too_short_for_the_tone_task_as_wisar_run_does(tmp_path):
    root, _, _ = make_set(tmp_path / "s", n_frames=12, study=True)  # 1.2 s videos
    res = wisar("check", root, "--quiet")
    assert res.returncode == 2
    assert "too short for the tone task" in res.stderr and "videos[0] (t1).frames" in res.stderr
    from wisar_common.formats.schedule import tone_task_problem

    assert tone_task_problem("t1", 1.2) is not None and tone_task_problem("t1", 3.0) is None
    res = wisar("run", "--run", "1", "--set", root, "--agent", "oracle", "--clock", "virtual", "--audio", "none",
                "--sessions", tmp_path / "sessions")
    assert res.returncode == 2 and "too short for the tone task" in res.stderr
    assert not (tmp_path / "sessions").exists() or not any((tmp_path / "sessions").iterdir())


@pytest.mark.slow
def test_wisar_run_refuses_a_bad_threshold_option_in_one_line(tmp_path):
    root, _, _ = make_set(tmp_path / "s", n_frames=40, study=True)
    res = wisar("run", "--run", "1", "--set", root, "--threshold", "hot", "--sessions", tmp_path / "sessions")
    assert res.returncode == 2 and len(res.stderr.strip().splitlines()) == 1
    assert "--threshold" in res.stderr and "'hot'" in res.stderr


# ---------------------------------------------------------------- the report

def test_report_names_the_sets_settings_and_sessions_that_differ(tmp_path):
    from analysis.report import fusion_settings_note

    root, _, _ = make_set(tmp_path / "s", fusion={"threshold": "scene:4:15"})
    sessions = tmp_path / "sessions"
    for name, fusion in (("run-0001", {**THESIS_FUSION.to_dict(), "threshold": "scene:4:15"}),
                         ("run-0002", {**THESIS_FUSION.to_dict(), "threshold": 150})):
        (sessions / name).mkdir(parents=True)
        (sessions / name / "session.json").write_text(json.dumps({"fusion": fusion}))
    df = pd.DataFrame({"folder": ["run-0001", "run-0002"], "used": [True, True]})
    note = fusion_settings_note(df, load_set(root), sessions)
    assert "Combined display: threshold scene:4:15, alpha 0.5, hue 300 deg, flicker 0.5 s on / 0.5 s off" in note
    assert "run-0002 (threshold 150" in note and "run-0001" not in note


# ------------------------------------------------------------- odd frame sizes

def test_video_writer_refuses_an_odd_size_or_pads_it_and_says_so(tmp_path):
    frame = np.random.default_rng(2).integers(0, 256, (1009 // 8, 1343 // 8, 3), dtype=np.uint8)  # 167x126
    h, w = frame.shape[:2]
    with pytest.raises(InputError, match=f"{w}x{h} pixels cannot be stored.*even size"):
        VideoWriter(tmp_path / "a.mkv", fps=FPS, size=(w, h))
    assert not (tmp_path / "a.mkv").exists()
    with VideoWriter(tmp_path / "b.mkv", fps=FPS, size=(w, h), pad_odd=True) as vw:
        assert vw.stored_size == (w + 1, h) and "padded" in vw.padding_note
        vw.write(frame)
    got = next(iter_frames(tmp_path / "b.mkv"))
    assert got.shape == (h, w + 1, 3)
    assert np.array_equal(got[:, :w], frame) and not got[:, w:].any()


# ----------------------------------------------- a session on 16-bit IR frames

@pytest.mark.slow
def test_a_session_runs_on_a_16_bit_frame_folder_set_and_records_its_settings(tmp_path):
    """The study shows 16-bit IR through the set's gain, with the set's threshold; session.json says so."""
    from study.agents import OracleAgent
    from study.session import SessionConfig, run_session

    root = tmp_path / "set"
    root.mkdir()
    save_calibration(calibration_from_similarity(1.0, 0.0, 0.0, visible_size=SIZE, ir_size=SIZE),
                     root / "calibration.json")
    n = 30  # 3 s at 10 fps: long enough for the tone task
    rng = np.random.default_rng(4)
    with VideoWriter(root / "vis.mkv", fps=FPS, size=SIZE) as w:
        for _ in range(n):
            w.write(rng.integers(0, 256, (SIZE[1], SIZE[0], 3), dtype=np.uint8))
    (root / "ir").mkdir()
    for i in range(n):
        counts = (2600 + rng.integers(0, 100, (SIZE[1], SIZE[0]))).astype(np.uint16)
        assert cv2_imwrite(root / "ir" / f"ir_{i:06d}.png", counts)
    (root / "t.csv").write_text("target_id,kind,variant,detectable_in,frame,x,y,w,h\n")
    entry = {"visible": "vis.mkv", "ir": "ir", "fps": FPS, "frames": n, "targets": "t.csv"}
    videos = [{"id": "t1", "role": "training", "number": None, **entry}]
    videos += [{"id": f"v{k}", "role": "study", "number": k, **entry} for k in range(1, 9)]
    manifest = {"format": "wisar-stimuli/2", "name": "raw16", "calibration": "calibration.json", "videos": videos,
                "fusion": {"threshold": "scene:4:15", "flicker_off_s": 0.0},
                "ir_input": {"bits": 16, "gain": {"mode": "fixed", "counts": [2600, 2700]}}}
    (root / "manifest.json").write_text(json.dumps(manifest))
    assert wisar("check", root, "--quiet").returncode == 0
    folder = run_session(SessionConfig(run=2, set_path=root, sessions_dir=tmp_path / "sessions", audio="none",
                                       clock="virtual", window_size=(320, 240)), agent=OracleAgent())
    s = json.loads((folder / "session.json").read_text())
    assert s["status"] == "completed"
    assert s["fusion"]["threshold"] == "scene:4:15" and s["fusion"]["flicker_off_s"] == 0.0
    assert s["ir_input"] == {"bits": 16, "gain": {"mode": "fixed", "counts": [2600.0, 2700.0]}}
    assert "fixed gain 2600-2700 counts" in s["ir_input_description"]


def cv2_imwrite(path: Path, img: np.ndarray) -> bool:
    import cv2

    return bool(cv2.imwrite(str(path), img))


@pytest.mark.slow
def test_wisar_fuse_pads_an_odd_output_size_and_says_so(tmp_path):
    """Side by side of a 64x48 visible and a 63x48 IR frame is 127x48: stored as 128x48, padded in black.

    (The odd-sized IR input is a folder of 8-bit PNG frames: OpenCV's writers cannot store it as a video.)
    """
    save_calibration(calibration_from_similarity(1.0, 0.0, 0.0, visible_size=SIZE, ir_size=(63, 48)),
                     tmp_path / "cal.json")
    vis, ir = frames(3, 5)
    ir = [np.ascontiguousarray(f[:, :63]) for f in ir]
    with VideoWriter(tmp_path / "v.mkv", fps=FPS, size=SIZE) as w:
        for f in vis:
            w.write(f)
    (tmp_path / "ir").mkdir()
    for k, f in enumerate(ir):
        assert cv2_imwrite(tmp_path / "ir" / f"ir_{k:03d}.png", f)
    out = tmp_path / "sbs.mkv"
    res = wisar("fuse", "--visible", tmp_path / "v.mkv", "--ir", tmp_path / "ir", "--calibration",
                tmp_path / "cal.json", "--mode", "side_by_side", "--out", out)
    assert res.returncode == 0, res.stderr
    assert "frames of 127x48 padded with black at the right/bottom to 128x48" in res.stdout
    assert "3 frames 128x48" in res.stdout
    pipe = FramePipeline(load_calibration(tmp_path / "cal.json"))
    got = next(iter_frames(out))
    assert got.shape == (48, 128, 3)
    assert np.array_equal(got[:, :127], pipe.side_by_side(vis[0], ir[0])) and not got[:, 127:].any()
