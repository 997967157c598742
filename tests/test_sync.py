"""wisar sync / wisar cut: offsets and frame rates recovered from rendered flyovers with known truth.

The oracle is the renderer (tests/helpers/footage.py): each camera's frame k is the
ground seen at a known true time, so the true offset (visible-clock time of
the IR's first frame) is the difference of the two start times.
"""

from __future__ import annotations

import functools
import json
import subprocess
import sys
import time

import cv2
import numpy as np
import pytest

from tests.helpers.footage import Camera, Flyover, Path2D, make_texture, write_video
from wisar_common.errors import InputError
from stimuli.sync import SyncConfig, cut_indices, estimate_offset, motion_signal


@pytest.fixture(scope="module")
def flyover():
    return Flyover(make_texture(seed=0), Path2D(seed=0))


def _pair(fv, fi, offset_s, *, ir_true_fps=None, vis_start=12.0):
    vis = Camera((640, 480), 1.0, 0.0, start_s=vis_start, fps=fv)
    ir = Camera((320, 240), 2.2, 3.0, start_s=vis_start + offset_s, fps=ir_true_fps or fi, ir=True)
    return vis, ir


@pytest.fixture(scope="module")
def visible_motion(flyover):
    """``get(fps, frames)``: the visible camera's motion signal over its first ``frames`` frames, rendered once per
    module (the pairs below share that camera, only the IR's start and rate differ; the render is deterministic)."""
    made = {}

    def get(fps, frames):
        if (fps, frames) not in made:
            vis, _ = _pair(fps, fps, 0.0)
            sig = motion_signal(flyover.frames(vis, frames), fps=fps)
            for a in (sig.shift_px, sig.response):
                a.setflags(write=False)  # shared: a test that changed it in place would fail, not spoil the next
            made[fps, frames] = sig
        return made[fps, frames]

    return get


@pytest.mark.slow
@pytest.mark.parametrize("fv, fi, offset_s", [(30, 30, 7.3), (30, 30, -10.0), (30, 9, -9.6), (30, 9, 10.0),
                                              (25, 30, 3.05), (25, 30, -0.41)])
def test_sync_finds_the_offset_within_one_frame_for_60_s_recordings(visible_motion, flyover, fv, fi, offset_s):
    _, ir = _pair(fv, fi, offset_s)
    sv = visible_motion(fv, 60 * fv)
    si = motion_signal(flyover.frames(ir, 60 * fi), fps=fi)
    t0 = time.perf_counter()
    r = estimate_offset(sv, si)
    elapsed = time.perf_counter() - t0
    frame_s = 1.0 / max(fv, fi)
    assert abs(r.offset_s - offset_s) < frame_s, (r.offset_s, offset_s)
    assert (r.visible_fps, r.ir_fps, r.ir_fps_measured) == (fv, fi, fi)  # no drift claimed where there is none
    assert r.score > 0.8 and r.peak_ratio > 1.5
    assert r.overlap_s == pytest.approx(60 - abs(offset_s), abs=0.2)
    print(f"{fv}/{fi} offset {offset_s:+.2f}: error {1000 * (r.offset_s - offset_s):+.1f} ms, "
          f"correlation {elapsed:.2f} s")


@pytest.mark.slow
def test_sync_measures_a_clock_that_runs_1000_ppm_fast(visible_motion, flyover):
    # the IR camera's container says 9 fps, its frames really come at 9.009 fps on the visible clock
    _, ir = _pair(30, 9, 2.0, ir_true_fps=9.009)
    r = estimate_offset(visible_motion(30, 1800),
                        motion_signal(flyover.frames(ir, 540), fps=9.0))
    assert r.ir_fps_measured == pytest.approx(9.009, abs=0.003)
    assert abs(r.offset_s - 2.0) < 1 / 30
    # the last IR frame's visible time, predicted within one visible frame
    assert abs(float(r.ir_time_to_visible(539)) - (2.0 + 539 / 9.009)) < 1 / 30


@pytest.mark.slow
def test_sync_refuses_a_camera_that_does_not_move():
    still = Flyover(make_texture(shape=(900, 1400), seed=2), Path2D(speed_px_s=0.0, wobble_px=0.0, wobble_deg=0.0,
                                                                     start=(700, 450)))
    vis, ir = _pair(30, 9, 1.0)
    with pytest.raises(InputError, match="no cue decides the offset"):
        estimate_offset(motion_signal(still.frames(vis, 600), fps=30), motion_signal(still.frames(ir, 180), fps=9))


@pytest.mark.slow
def test_sync_refuses_recordings_of_two_different_flights(visible_motion):
    other = Flyover(make_texture(seed=5), Path2D(seed=9))
    _, ir = _pair(30, 9, 0.0)
    with pytest.raises(InputError, match="no cue decides the offset|the cues disagree"):
        estimate_offset(visible_motion(30, 1800), motion_signal(other.frames(ir, 360), fps=9),
                        SyncConfig(max_offset_s=15))


def test_cut_indices_pick_the_frames_taken_nearest_each_output_frame():
    vis, ir = cut_indices(offset_s=2.0, visible_fps=30, ir_fps=9, start_s=3.0, frames=7, out_fps=30)
    assert vis.tolist() == [90, 91, 92, 93, 94, 95, 96]
    # output frame n at visible time 3 + n/30 -> IR time 1 + n/30 -> IR frame round(9 + 0.3 n)
    assert ir.tolist() == [int(np.floor(9 + 0.3 * n + 0.5)) for n in range(7)]


def _wisar(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "wisar.cli", *map(str, args)], capture_output=True, text=True,
                          cwd=cwd, timeout=300)


def _wisar_here(capsys, *args) -> subprocess.CompletedProcess:
    """``wisar ARGS`` called in this process (``wisar.cli.main``): its exit code and output, as :func:`_wisar`
    gives them for a real process (kept for one refusal, test_wisar_sync_refuses_a_static_pair_with_one_line)."""
    from wisar.cli import main

    capsys.readouterr()
    try:
        code = main([str(a) for a in args])
    except SystemExit as exc:  # argparse's refusals end the process with their code
        code = exc.code
    out = capsys.readouterr()
    return subprocess.CompletedProcess(["wisar", *map(str, args)], code, out.out, out.err)


@pytest.fixture(scope="module")
def recordings(tmp_path_factory, flyover):
    """25 s of visible (320x240 mp4, 30 fps) and IR (160x120 FFV1, 9 fps) with the IR starting 4.2 s later."""
    d = tmp_path_factory.mktemp("rec")
    vis = Camera((320, 240), 2.0, 0.0, start_s=12.0, fps=30)
    ir = Camera((160, 120), 4.4, 3.0, start_s=16.2, fps=9, ir=True)
    write_video(d / "raw_visible.mp4", flyover.frames(vis, 750), fps=30, size=vis.size)
    write_video(d / "raw_ir.mkv", flyover.frames(ir, 225), fps=9, size=ir.size, colour=False)
    return d, vis, ir


@pytest.mark.slow
def test_wisar_sync_then_cut_writes_an_aligned_pair_with_equal_frames_and_fps(recordings, capsys):
    d, vis, ir = recordings
    res = _wisar_here(capsys, "sync", d / "raw_visible.mp4", d / "raw_ir.mkv", "--json", d / "sync.json",
                      "--plot", d / "c.png")
    assert res.returncode == 0, res.stderr
    assert "offset: +4.2" in res.stdout and "confidence: " in res.stdout
    data = json.loads((d / "sync.json").read_text())
    assert data["format"] == "wisar-sync/1" and abs(data["offset_s"] - 4.2) < 1 / 30
    # the camera wobbles and the ground texture moves through every region: both motion cues decide, the
    # clearer peak is named, and global motion refines it when it is not the one named
    cues = {c["cue"]: c for c in data["cues"]}
    assert list(cues) == ["global motion", "local motion", "appearance"]
    assert cues["global motion"]["decided"] and cues["local motion"]["decided"]
    assert f"confidence: {data['cue']} decided" in res.stdout
    assert data["refined_by"] == ("" if data["cue"] == "global motion" else "global motion")
    png = cv2.imread(str(d / "c.png"))
    assert png is not None and png.shape[1] > 600
    res = _wisar_here(capsys, "cut", d / "raw_visible.mp4", d / "raw_ir.mkv", "--sync", d / "sync.json",
                      "--start-s", "5", "--length-s", "10", "--out-visible", d / "v1_visible.mp4",
                      "--out-ir", d / "v1_ir.mkv")
    assert res.returncode == 0, res.stderr
    from stimuli.video import count_frames, iter_frames, video_info

    assert count_frames(d / "v1_visible.mp4") == count_frames(d / "v1_ir.mkv") == 300
    assert video_info(d / "v1_visible.mp4").fps == video_info(d / "v1_ir.mkv").fps == 30
    # every cut IR frame is, bit for bit, the raw IR frame taken nearest its moment on the true clock
    raw_ir = list(iter_frames(d / "raw_ir.mkv", grey=True))
    _, truth_idx = cut_indices(offset_s=4.2, visible_fps=30, ir_fps=9, start_s=5, frames=300, out_fps=30)
    cut_ir = list(iter_frames(d / "v1_ir.mkv", grey=True))
    same = [np.array_equal(c, raw_ir[j]) for c, j in zip(cut_ir, truth_idx)]
    # an offset error e (< 1/30 s, checked above) moves an IR frame switch by one output frame at most,
    # so at most 9 of every 30 output frames can show the neighbouring IR frame
    assert np.mean(same) >= 0.7
    assert all(np.array_equal(c, raw_ir[j]) or np.array_equal(c, raw_ir[j - 1]) or np.array_equal(c, raw_ir[j + 1])
               for c, j in zip(cut_ir, truth_idx))
    assert not list(d.glob(".*part*"))


@pytest.mark.slow
def test_wisar_sync_cut_in_one_step_and_refusals_exit_2_with_one_line(recordings, tmp_path, capsys):
    d, _, _ = recordings
    res = _wisar_here(capsys, "sync", d / "raw_visible.mp4", d / "raw_ir.mkv", "--cut", "--start-s", "5",
                      "--length-s", "4", "--out-visible", tmp_path / "a.mkv", "--out-ir", tmp_path / "b.mkv")
    assert res.returncode == 0, res.stderr
    from stimuli.video import count_frames

    assert count_frames(tmp_path / "a.mkv") == count_frames(tmp_path / "b.mkv") == 120
    cases = [
        (("sync", d / "missing.mp4", d / "raw_ir.mkv"), "video file not found"),
        (("sync", d / "raw_visible.mp4", d / "raw_ir.mkv", "--cut"), "--cut needs --start-s"),
        (("cut", d / "raw_visible.mp4", d / "raw_ir.mkv", "--offset-s", "4.2", "--start-s", "20", "--length-s", "10",
          "--out-visible", tmp_path / "c.mp4", "--out-ir", tmp_path / "c.mkv"), "choose a start and length inside"),
        (("cut", d / "raw_visible.mp4", d / "raw_ir.mkv", "--offset-s", "4.2", "--start-s", "5", "--length-s", "1",
          "--out-visible", tmp_path / "a.mkv", "--out-ir", tmp_path / "d.mkv"), "exists"),
        (("cut", d / "raw_visible.mp4", d / "raw_ir.mkv", "--offset-s", "x", "--start-s", "5", "--length-s", "1",
          "--out-visible", tmp_path / "e.mp4", "--out-ir", tmp_path / "e.mkv"), "expected a number"),
        (("cut", d / "raw_visible.mp4", d / "raw_ir.mkv", "--offset-s", "4.2", "--start-s", "5", "--length-s", "1",
          "--out-visible", tmp_path / "no/f.mp4", "--out-ir", tmp_path / "f.mkv"), "does not exist"),
        (("cut", d / "raw_visible.mp4", d / "raw_ir.mkv", "--offset-s", "4.2", "--start-s", "5", "--length-s", "1",
          "--out-visible", tmp_path / "g.mov", "--out-ir", tmp_path / "g.mkv"), "suffix '.mov'"),
    ]
    for args, text in cases:
        res = _wisar_here(capsys, *args)
        assert res.returncode == 2, (args, res.stderr)
        lines = res.stderr.strip().splitlines()
        assert len(lines) == 1 and text in lines[0] and "Traceback" not in res.stderr, res.stderr
    assert not (tmp_path / "c.mp4").exists() and not (tmp_path / "e.mp4").exists()
    assert not (tmp_path / "g.mkv").exists() and not list(tmp_path.glob(".*part*"))


@pytest.mark.slow
def test_wisar_sync_refuses_a_static_pair_with_one_line(tmp_path):
    still = Flyover(make_texture(shape=(900, 1400), seed=2), Path2D(speed_px_s=0.0, wobble_px=0.0, wobble_deg=0.0,
                                                                     start=(700, 450)))
    vis = Camera((320, 240), 2.0, start_s=0, fps=30)
    ir = Camera((160, 120), 4.4, start_s=0, fps=9, ir=True)
    write_video(tmp_path / "v.mp4", still.frames(vis, 450), fps=30, size=vis.size)
    write_video(tmp_path / "i.mkv", still.frames(ir, 135), fps=9, size=ir.size, colour=False)
    res = _wisar("sync", tmp_path / "v.mp4", tmp_path / "i.mkv")
    assert res.returncode == 2
    assert len(res.stderr.strip().splitlines()) == 1 and "motion" in res.stderr


# ---------------------------------------------------------------------------------------------- every cue


def _cues(frames, cam_size, vis_size, fps, W=None, appearance=True):
    from stimuli.sync import grid_size, recording_cues, to_grid_matrix

    return recording_cues(frames, fps=fps, to_grid=to_grid_matrix(cam_size, vis_size, W), grid=grid_size(vis_size),
                          appearance=appearance)


def _W(vis: Camera, ir: Camera, path: Path2D) -> np.ndarray:
    """The true IR -> visible homography of two footage cameras on one path (the same at every moment)."""
    def m(cam):
        return np.vstack([cam.image_to_ground(path, 3.0), [0, 0, 1]])
    return np.linalg.inv(m(vis)) @ m(ir)


@pytest.fixture(scope="module")
def steady():
    """A survey flight at steady speed: no turns, no wobble (global motion is one constant)."""
    return Flyover(make_texture(seed=3), Path2D(speed_px_s=40.0, wobble_px=0.0, wobble_deg=0.0, seed=3))


@pytest.fixture(scope="module")
def steady_visible(steady):
    """(camera, cues without appearance, cues with it) of the steady flight's visible camera: 20 s from 5 s, made
    once per module (the cases below differ only in the IR's start and rate; the render is deterministic)."""
    vis = Camera((640, 480), 1.0, 0.0, start_s=5.0, fps=30)
    from dataclasses import replace

    from stimuli.sync import RecordingCues

    full = _cues(steady.frames(vis, 600), vis.size, vis.size, 30)
    # without appearance: the same motion and scene signals, the appearance left out (what
    # recording_cues(appearance=False) returns, without measuring the motion a second time)
    cues = RecordingCues(full.motion, replace(full.scene, appearance=None)), full
    for c in cues:  # shared: a test that changed them in place would fail, not spoil the next
        for part in (c.motion, c.scene):
            for value in vars(part).values() if part is not None else ():
                if isinstance(value, np.ndarray):
                    value.setflags(write=False)
    return (vis, *cues)


@pytest.mark.slow
@pytest.mark.parametrize("fi, offset_frames", [(30, 37), (30, -52), (9, 61)])
def test_a_steady_survey_flight_is_synchronised_by_appearance_with_the_calibration(steady, steady_visible, fi,
                                                                                  offset_frames):
    # the cuts of issue 25: 20 s at 30/30 fps shifted by +37 and -52 visible frames, and with the IR at 9 fps by +61
    offset_s = offset_frames / 30
    vis, vis_motion_only, vis_cues = steady_visible
    ir = Camera((320, 240), 2.2, 3.0, start_s=5.0 + offset_s, fps=fi, ir=True)
    irf = list(steady.frames(ir, 20 * fi))
    with pytest.raises(InputError, match="no cue decides the offset.*global motion: .*appearance: not tried"):
        estimate_offset(vis_motion_only, _cues(irf, ir.size, vis.size, fi, appearance=False))
    r = estimate_offset(vis_cues, _cues(irf, ir.size, vis.size, fi, _W(vis, ir, steady.path)))
    assert abs(r.offset_s - offset_s) < 1 / 30, (r.offset_s, offset_s)
    assert r.cue == "appearance"
    assert [c.name for c in r.cues] == ["global motion", "local motion", "appearance"]
    assert not r.cues[0].decided and r.cues[0].note  # motion alone cannot pick the offset of a steady flight


def _people(t: float, n: int = 4) -> np.ndarray:
    """Centres (x, y) in [0, 1]^2 of n people walking at true time t (smooth, different paths)."""
    k = np.arange(n)[:, None]
    phase = np.array([[0.3, 1.1]]) * (k + 1)
    return 0.5 + 0.35 * np.sin(2 * np.pi * (t / (5.0 + 1.7 * k) + phase)) * np.array([[1.0, 0.6]])


@functools.lru_cache(maxsize=None)
def _still_ground(size: tuple[int, int]) -> np.ndarray:
    """The still mount's fixed ground at ``size`` (w, h), made once (read-only: each frame draws on a copy)."""
    ground = cv2.resize(make_texture(shape=(240, 320), seed=7), size, interpolation=cv2.INTER_AREA)
    ground.setflags(write=False)
    return ground


def _still_frame(t: float, size, *, ir: bool, rng: np.random.Generator) -> np.ndarray:
    """A still mount's frame at true time t: fixed ground, the people as discs (bright in IR), sensor noise."""
    w, h = size
    ground = _still_ground((w, h))
    img = (255 - ground) // 2 + 20 if ir else ground.copy()
    for x, y in _people(t):
        cv2.circle(img, (int(x * w), int(y * h)), max(2, w // 40), 230 if ir else 40, -1)
    return cv2.add(img, rng.normal(0, 2, img.shape).astype(np.float32).clip(-6, 6).astype(np.int8), dtype=cv2.CV_8U)


@pytest.mark.slow
@pytest.mark.parametrize("fi, offset_s, length_s", [(30, 0.8, 8.0), (9, -1.3, 8.0), (30, 0.5, 4.5)])
def test_a_still_mount_with_people_walking_is_synchronised_by_local_motion(fi, offset_s, length_s):
    rng = np.random.default_rng(0)
    vis_size, ir_size = (320, 240), (160, 120)
    vf = [_still_frame(k / 30, vis_size, ir=False, rng=rng) for k in range(int(length_s * 30))]
    irf = [_still_frame(offset_s + j / fi, ir_size, ir=True, rng=rng) for j in range(int(length_s * fi))]
    r = estimate_offset(_cues(vf, vis_size, vis_size, 30, appearance=False),
                        _cues(irf, ir_size, vis_size, fi, appearance=False))
    assert abs(r.offset_s - offset_s) < 1 / 30, (r.offset_s, offset_s)
    assert r.cue == "local motion"


@pytest.mark.slow
def test_a_refusal_names_every_cue_tried_and_why():
    rng = np.random.default_rng(1)
    still = [_still_frame(0.0, (320, 240), ir=False, rng=rng) for _ in range(150)]  # nobody moves, nor the camera
    ir = [_still_frame(0.0, (160, 120), ir=True, rng=rng) for _ in range(150)]
    with pytest.raises(InputError) as exc:
        estimate_offset(_cues(still, (320, 240), (320, 240), 30, appearance=False),
                        _cues(ir, (160, 120), (320, 240), 30, appearance=False))
    msg = str(exc.value)
    assert msg.startswith("no cue decides the offset (global motion: ")
    assert "; local motion: " in msg and "; appearance: not tried (needs the calibration" in msg


def test_sync_refuses_recordings_shorter_than_4_s_naming_the_minimum():
    rng = np.random.default_rng(2)
    frames = [_still_frame(k / 30, (64, 48), ir=False, rng=rng) for k in range(100)]  # 3.3 s
    with pytest.raises(InputError, match=r"last 3\.3 s and 3\.3 s; sync needs at least 4 s of both"):
        estimate_offset(motion_signal(frames, fps=30), motion_signal(frames, fps=30))
