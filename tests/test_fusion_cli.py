"""`wisar fuse` on tiny lossless videos written in a temporary folder."""

import json

import cv2
import numpy as np
import pytest

from wisar_common.formats.calibration import Calibration, CameraCalibration, save_calibration
from stimuli.fusion import Flicker, FramePipeline, PaintedTally
from stimuli.video import VideoWriter, iter_frames
from wisar.cli import main

FPS = 10.0


def small_calibration(scale: float = 0.1) -> Calibration:
    """The synthetic mount's cameras scaled down to 64x48 visible and 32x24 IR."""
    from stimuli.synthetic.mount import DEFAULT_MOUNT as M

    def cam(c, size):
        K = c.K.copy()
        K[:2] *= scale
        K[0, 2] = (c.K[0, 2] + 0.5) * scale - 0.5
        K[1, 2] = (c.K[1, 2] + 0.5) * scale - 0.5
        return CameraCalibration(size, K, c.dist, 0.0)

    vis, ir = cam(M.visible, (64, 48)), cam(M.ir, (32, 24))
    W = vis.K @ M.R_ir_to_visible @ np.linalg.inv(ir.K)
    return Calibration(visible=vis, ir=ir, R_ir_to_visible=M.R_ir_to_visible, W_ir_to_visible=W / W[2, 2])


def write_video(path, frames, *, is_color=True):
    h, w = frames[0].shape[:2]
    with VideoWriter(path, fps=FPS, size=(w, h), is_color=is_color) as wr:
        for f in frames:
            wr.write(f)


@pytest.fixture()
def pair(tmp_path):
    rng = np.random.default_rng(0)
    vis = [rng.integers(0, 256, (48, 64, 3), dtype=np.uint8) for _ in range(6)]
    ir = []
    for _ in range(6):
        f = rng.integers(0, 140, (24, 32), dtype=np.uint8)
        f[5:12, 8:20] = rng.integers(160, 256, (7, 12))
        ir.append(f)
    write_video(tmp_path / "vis.mkv", vis)
    write_video(tmp_path / "ir.mkv", ir, is_color=False)
    save_calibration(small_calibration(), tmp_path / "calibration.json")
    return tmp_path, vis, ir


def run(capsys, *argv):
    rc = main(["fuse", *map(str, argv)])
    out, err = capsys.readouterr()
    return rc, out, err


def explicit(tmp, out, *extra):
    return ("--visible", tmp / "vis.mkv", "--ir", tmp / "ir.mkv", "--calibration", tmp / "calibration.json",
            "--out", out, *extra)


def test_fuse_writes_the_pipelines_fused_frames_and_reports_fps(pair, capsys):
    tmp, vis, ir = pair
    rc, out, err = run(capsys, *explicit(tmp, tmp / "fused.mkv", "--alpha", "0.3", "--hue", "120"))
    assert rc == 0, err
    assert "6 frames 64x48" in out and "frames/s" in out
    p = FramePipeline(small_calibration(), alpha=0.3, hue_deg=120)
    got = list(iter_frames(tmp / "fused.mkv"))
    assert len(got) == 6
    for g, v, i in zip(got, vis, ir):
        assert np.array_equal(g, p.fused(v, i))
    assert any(not np.array_equal(g, v) for g, v in zip(got, vis))   # the overlay is there


def test_fuse_flicker_leaves_the_off_frames_plain(pair, capsys):
    tmp, vis, ir = pair
    rc, _, err = run(capsys, *explicit(tmp, tmp / "flicker.mkv", "--flicker", "0.2,0.1"))
    assert rc == 0, err
    p = FramePipeline(small_calibration())
    f = Flicker(0.2, 0.1)
    got = list(iter_frames(tmp / "flicker.mkv"))
    assert [f.frame_shows_overlay(n, FPS) for n in range(6)] == [True, True, False, True, True, False]
    for n, (g, v, i) in enumerate(zip(got, vis, ir)):
        assert np.array_equal(g, p.fused(v, i) if f.frame_shows_overlay(n, FPS) else v)


@pytest.mark.parametrize("threshold", ["scene", "scene:4:3"])
def test_fuse_with_the_scene_threshold_computes_its_statistics_once_a_frame(pair, capsys, monkeypatch, threshold):
    # wisar fuse tallies what the threshold paints and fuses each frame: one computation of the rule a
    # frame (it was two: painted() and then fused()), the same frames and the same tally as apart
    import stimuli.fusion.equations as equations
    import stimuli.fusion.pipeline as pipeline_module

    tmp, vis, ir = pair
    calls = []
    real = equations._scene_level
    monkeypatch.setattr(equations, "_scene_level", lambda *a, **k: calls.append(1) or real(*a, **k))
    real_stats = pipeline_module.frame_statistics
    monkeypatch.setattr(pipeline_module, "frame_statistics", lambda ir: calls.append(2) or real_stats(ir))
    rc, out, err = run(capsys, *explicit(tmp, tmp / "scene.mkv", "--threshold", threshold, "--flicker", "0.2,0.1"))
    assert rc == 0, err
    assert calls.count(1) == 6 and calls.count(2) == (6 if threshold == "scene:4:3" else 0)
    p = FramePipeline(small_calibration(), threshold=threshold)
    f = Flicker(0.2, 0.1)
    tally = PaintedTally()
    for n, (g, v, i) in enumerate(zip(iter_frames(tmp / "scene.mkv"), vis, ir)):
        tally.add(*p.painted(i))
        if f.frame_shows_overlay(n, FPS):
            assert np.array_equal(g, p.fused(v, i))
        else:  # no overlay: the frame as shown, and the window moves on
            assert np.array_equal(g, p.shown_visible(v))
            p.advance(i)
    assert f"threshold: {tally.summary()}" in out


def test_fuse_side_by_side_and_checkerboard_modes(pair, capsys):
    tmp, vis, ir = pair
    p = FramePipeline(small_calibration())
    assert run(capsys, *explicit(tmp, tmp / "sbs.mkv", "--mode", "side_by_side"))[0] == 0
    sbs = list(iter_frames(tmp / "sbs.mkv"))
    assert sbs[0].shape == (48, 128, 3) and np.array_equal(sbs[2], p.side_by_side(vis[2], ir[2]))
    assert run(capsys, *explicit(tmp, tmp / "board.mkv", "--mode", "checkerboard", "--squares", "4"))[0] == 0
    board = list(iter_frames(tmp / "board.mkv"))
    assert np.array_equal(board[1], p.checkerboard(vis[1], ir[1], squares=4))


def test_fuse_reads_a_stimulus_set(pair, capsys):
    tmp, vis, ir = pair
    (tmp / "t1_targets.csv").write_text("target_id,kind,variant,detectable_in,frame,x,y,w,h\n")
    manifest = {"format": "wisar-stimuli/1", "name": "tiny", "calibration": "calibration.json",
                "videos": [{"id": "t1", "role": "training", "number": None, "visible": "vis.mkv", "ir": "ir.mkv",
                            "fps": FPS, "frames": 6, "targets": "t1_targets.csv"}]}
    (tmp / "manifest.json").write_text(json.dumps(manifest))
    # a version 1 set has the thesis' flicker (0.5 s on / 0.5 s off); --flicker off overrides it
    rc, _, err = run(capsys, tmp, "t1", "--out", tmp / "from_set.mkv", "--threshold", "p90", "--flicker", "off")
    assert rc == 0, err
    p = FramePipeline(small_calibration(), threshold="p90")
    got = list(iter_frames(tmp / "from_set.mkv"))
    assert all(np.array_equal(g, p.fused(v, i)) for g, v, i in zip(got, vis, ir))
    rc, _, err = run(capsys, tmp, "nope", "--out", tmp / "x.mkv")
    assert rc == 2 and "no video with id 'nope'" in err


def one_line_error(rc, err, *needles):
    assert rc == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("wisar fuse: error:"), err
    for n in needles:
        assert n in lines[0], lines[0]


def test_fuse_refuses_videos_of_different_lengths_and_leaves_no_output(pair, capsys):
    tmp, vis, ir = pair
    write_video(tmp / "ir5.mkv", ir[:5], is_color=False)
    rc, _, err = run(capsys, "--visible", tmp / "vis.mkv", "--ir", tmp / "ir5.mkv", "--calibration",
                     tmp / "calibration.json", "--out", tmp / "o.mkv")
    one_line_error(rc, err, "6 frames", "5", "equal frame counts")
    assert not list(tmp.glob("*o.*"))


def test_fuse_refuses_frames_that_do_not_fit_the_calibration(pair, capsys):
    tmp, vis, ir = pair
    write_video(tmp / "ir_big.mkv", [cv2.resize(f, (40, 30)) for f in ir], is_color=False)
    rc, _, err = run(capsys, "--visible", tmp / "vis.mkv", "--ir", tmp / "ir_big.mkv", "--calibration",
                     tmp / "calibration.json", "--out", tmp / "o.mkv")
    one_line_error(rc, err, "40x30", "32x24")


@pytest.mark.parametrize("change,needles", [
    ({"--visible": "missing.mkv"}, ["missing.mkv", "not found"]),
    ({"--calibration": "bad.json"}, ["bad.json", "format"]),
    ({"--threshold": "p200"}, ["--threshold", "'p200'"]),
    ({"--alpha": "1.5"}, ["--alpha", "'1.5'"]),
    ({"--hue": "x"}, ["--hue", "'x'"]),
    ({"--flicker": "0.5"}, ["--flicker", "ON_S,OFF_S"]),
    ({"--out": "o.mov"}, ["'.mov'", ".mkv"]),
])
def test_fuse_bad_input_exits_2_with_one_clear_line(pair, capsys, change, needles):
    tmp, _, _ = pair
    (tmp / "bad.json").write_text('{"format": "something-else/1"}')
    (tmp / "garbage.mkv").write_text("not a video")
    opts = {"--visible": tmp / "vis.mkv", "--ir": tmp / "ir.mkv", "--calibration": tmp / "calibration.json",
            "--out": tmp / "o.mkv"}
    for k, v in change.items():
        opts[k] = v if k in ("--threshold", "--alpha", "--hue", "--flicker") else tmp / v
    argv = [x for kv in opts.items() for x in kv]
    rc, _, err = run(capsys, *argv)
    one_line_error(rc, err, *needles)


def test_fuse_unreadable_video_and_mixed_forms_exit_2(pair, capsys):
    tmp, _, _ = pair
    (tmp / "garbage.mkv").write_bytes(b"not a video at all" * 10)
    rc, _, err = run(capsys, "--visible", tmp / "garbage.mkv", "--ir", tmp / "ir.mkv", "--calibration",
                     tmp / "calibration.json", "--out", tmp / "o.mkv")
    one_line_error(rc, err, "garbage.mkv")
    rc, _, err = run(capsys, tmp, "t1", "--visible", tmp / "vis.mkv", "--out", tmp / "o.mkv")
    one_line_error(rc, err, "not both")
    rc, _, err = run(capsys, "--visible", tmp / "vis.mkv", "--out", tmp / "o.mkv")
    one_line_error(rc, err, "missing --ir, --calibration")
