"""IR input as cameras give it: 16-bit folders and FFV1 gray16 video, the gain, counts -> degrees C,
palette refusal, and bad IR input from a subprocess (exit 2, one line naming the file and the fix,
nothing written).

Outside oracles: numpy for the gain formula and np.polyfit for the linear fit, OpenCV's own
cv2.applyColorMap for palette frames, the real frames of ../shared/real/stills/flirpy.
"""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import cv2
import numpy as np
import pytest

from tests.helpers.env import wisar_in_process
from tests.helpers.real import real_path
from stimuli.calibration.factory import calibration_from_similarity
from wisar_common.formats.calibration import save_calibration
from wisar_common.errors import InputError
from stimuli.fusion import FramePipeline
from stimuli.ir_input import (IrGain, IrInput, LinearCelsius, frame_files, ir_source_info, iter_ir_frames,
                              palette_problem)

def _data() -> Path:
    return real_path("stills", "flirpy")
FPS = 10.0


def duo() -> np.ndarray:
    return cv2.imread(str(_data() / "duo_pro_r_raw.png"), cv2.IMREAD_UNCHANGED)


def write_folder(folder: Path, frames, suffix=".png", start=0) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    for i, f in enumerate(frames):
        assert cv2.imwrite(str(folder / f"ir_{start + i:06d}{suffix}"), f)
    return folder


def wisar(*args, cwd=None) -> subprocess.CompletedProcess:
    """``wisar ARGS`` in this process (tests/helpers/env.py ``wisar_in_process``): what these commands make of
    the set's settings is the point, not the process (tests/test_bad_input.py runs each command as a real one)."""
    return wisar_in_process(*args, cwd=cwd)


def assert_one_line_exit_2(res, *needles):
    assert res.returncode == 2, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1, res.stderr
    assert "Traceback" not in res.stderr
    for n in needles:
        assert n in lines[0], lines[0]


# ----------------------------------------------------------------------- gain

def test_fixed_gain_is_the_documented_formula():
    counts = duo()
    lo, hi = 2630.0, 2730.0
    got = IrGain("fixed", counts=(lo, hi)).to_grey(counts)
    expected = np.clip(np.rint((counts.astype(np.float64) - lo) * 255 / (hi - lo)), 0, 255).astype(np.uint8)
    assert np.array_equal(got, expected)


def test_auto_gain_uses_the_frames_percentiles():
    counts = duo()
    gain = IrGain("auto", percentiles=(1, 99))
    lo, hi = np.percentile(counts, [1, 99], method="inverted_cdf")
    assert gain.range_of(counts) == (float(lo), float(hi))
    assert IrGain("auto", percentiles=(0, 100)).range_of(counts) == (float(counts.min()), float(counts.max()))
    g = gain.to_grey(counts)
    assert (g == 0).mean() >= 0.005 and (g == 255).mean() >= 0.005


def test_linear_fit_is_least_squares_and_says_so():
    lin = LinearCelsius(counts=(2650, 2700, 2730), celsius=(21.0, 22.1, 22.9))
    slope, offset = np.polyfit([2650, 2700, 2730], [21.0, 22.1, 22.9], 1)
    assert lin.line == pytest.approx((slope, offset))
    assert lin.counts_of(float(lin.celsius_of(2711.0))) == pytest.approx(2711.0)
    assert "linear fit over 3 reference points" in IrInput(bits=16, gain=IrGain("auto"), linear=lin).describe()
    with pytest.raises(ValueError, match="at least two"):
        LinearCelsius(counts=(1, 1), celsius=(2, 3))


def test_manifest_form_round_trips_and_names_the_bad_field():
    d = {"bits": 16, "gain": {"mode": "fixed", "counts": [2600, 2750]},
         "planck": {"R1": 364058, "B": 1428, "F": 1, "O": -228, "R2": 1}}
    assert IrInput.from_dict(d).to_dict() == {**d, "gain": {"mode": "fixed", "counts": [2600.0, 2750.0]}}
    with pytest.raises(ValueError, match="field 'ir_input'.*lo < hi"):
        IrInput.from_dict({"bits": 16, "gain": {"mode": "fixed", "counts": [5, 5]}}, source="m.json")
    with pytest.raises(ValueError, match="needs a 'gain'"):
        IrInput.from_dict({"bits": 16})


# ------------------------------------------------------------------- reading

def test_a_16_bit_folder_reads_in_frame_order(tmp_path):
    base = duo()
    frames = [(base + np.uint16(10 * i)) for i in range(3)]
    folder = write_folder(tmp_path / "ir", frames, suffix=".tiff", start=5)
    info = ir_source_info(folder)
    assert (info.frames, info.size, info.bits, info.folder) == (3, (640, 512), 16, True)
    got = list(iter_ir_frames(folder))
    assert all(np.array_equal(g, f) for g, f in zip(got, frames))


def test_a_gray16_ffv1_video_decodes_as_16_bit_counts(tmp_path):
    path = tmp_path / "ir16.mkv"
    base = duo()
    w = cv2.VideoWriter(str(path), cv2.CAP_FFMPEG, cv2.VideoWriter_fourcc(*"FFV1"), FPS, (640, 512),
                        [cv2.VIDEOWRITER_PROP_DEPTH, cv2.CV_16U, cv2.VIDEOWRITER_PROP_IS_COLOR, 0])
    assert w.isOpened()
    for i in range(3):
        w.write(base + np.uint16(i))
    w.release()
    info = ir_source_info(path)
    assert info.bits == 16 and info.size == (640, 512)
    got = list(iter_ir_frames(path))
    assert len(got) == 3 and got[2].dtype == np.uint16
    assert np.array_equal(got[2], base + np.uint16(2))  # lossless


@pytest.mark.parametrize("case", ["gap", "mixed_size", "no_number"])
def test_bad_frame_folders_are_refused_naming_the_file(tmp_path, case):
    base = duo()
    folder = tmp_path / "ir"
    if case == "gap":
        write_folder(folder, [base, base])
        write_folder(folder, [base], start=3)
        with pytest.raises(InputError, match="gaps .*missing 2"):
            frame_files(folder)
    elif case == "mixed_size":
        write_folder(folder, [base, base[:100]])
        with pytest.raises(InputError, match="ir_000001.png: frame is 640x100"):
            list(iter_ir_frames(folder))
    else:
        write_folder(folder, [base])
        cv2.imwrite(str(folder / "extra.png"), base)
        with pytest.raises(InputError, match="extra.png: frame file name has no frame number"):
            frame_files(folder)


# ------------------------------------------------------------------ palettes

@pytest.mark.parametrize("cmap", ["JET", "INFERNO", "HOT", "RAINBOW", "BONE"])
def test_palette_frames_are_refused_and_grey_ones_pass(cmap):
    grey = cv2.imread(str(_data() / "baboons_aerial.jpg"), cv2.IMREAD_GRAYSCALE)
    coloured = cv2.applyColorMap(grey, getattr(cv2, f"COLORMAP_{cmap}"))
    msg = palette_problem(coloured, "ir.mp4")
    assert msg is not None and msg.startswith("ir.mp4: the IR frames are colour") and "export" in msg
    assert palette_problem(cv2.cvtColor(grey, cv2.COLOR_GRAY2BGR), "ir.mp4") is None


def test_grey_ir_through_a_lossy_mp4_is_not_taken_for_a_palette(tmp_path):
    grey = cv2.imread(str(_data() / "baboons_aerial.jpg"), cv2.IMREAD_GRAYSCALE)
    path = tmp_path / "g.mp4"
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), FPS, (640, 512), True)
    w.write(cv2.cvtColor(grey, cv2.COLOR_GRAY2BGR))
    w.release()
    frame = next(iter_ir_frames(path))
    assert frame.ndim == 3 and palette_problem(frame, path) is None


# ------------------------------------------------------- the pipeline, 16-bit

@pytest.mark.slow
def test_pipeline_fuses_16_bit_counts_like_their_8_bit_gain():
    counts = duo()
    ir_input = IrInput(bits=16, gain=IrGain("fixed", counts=(2650, 2730)))
    cal = calibration_from_similarity(2.0, 3.0, -2.0, visible_size=(1280, 1024), ir_size=(640, 512))
    vis = np.full((1024, 1280, 3), 90, np.uint8)
    p16 = FramePipeline(cal, threshold=200, ir_input=ir_input)
    p8 = FramePipeline(cal, threshold=200)
    assert np.array_equal(p16.fused(vis, counts), p8.fused(vis, ir_input.to_grey(counts)))
    with pytest.raises(ValueError, match="16-bit"):
        p8.fused(vis, counts)


# ------------------------------------------------ bad input from the outside

def _pair_set(tmp_path: Path, ir_frames, *, ir_input=None, fmt="wisar-stimuli/2") -> Path:
    """A one-video set: 8-bit visible mkv, IR as a folder of frames (or a video when given a Path)."""
    root = tmp_path / "set"
    root.mkdir()
    n = 6
    cal = calibration_from_similarity(1.0, 0.0, 0.0, visible_size=(640, 512), ir_size=(640, 512))
    save_calibration(cal, root / "calibration.json")
    w = cv2.VideoWriter(str(root / "vis.mkv"), cv2.VideoWriter_fourcc(*"FFV1"), FPS, (640, 512), True)
    for _ in range(n):
        w.write(np.full((512, 640, 3), 80, np.uint8))
    w.release()
    if isinstance(ir_frames, Path):
        ir_rel = ir_frames.name
    else:
        write_folder(root / "ir", ir_frames)
        ir_rel = "ir"
    (root / "t.csv").write_text("target_id,kind,variant,detectable_in,frame,x,y,w,h\n")
    manifest = {"format": fmt, "name": "real", "calibration": "calibration.json",
                "videos": [{"id": "t1", "role": "training", "number": None, "visible": "vis.mkv", "ir": ir_rel,
                            "fps": FPS, "frames": n, "targets": "t.csv"}]}
    if ir_input is not None:
        manifest["ir_input"] = ir_input
    (root / "manifest.json").write_text(json.dumps(manifest))
    return root


GAIN16 = {"bits": 16, "gain": {"mode": "auto", "percentiles": [1, 99]}}


@pytest.mark.slow
def test_wisar_fuse_writes_a_fused_video_from_a_16_bit_folder(tmp_path):
    base = duo()
    root = _pair_set(tmp_path, [base] * 6, ir_input=GAIN16)
    out = tmp_path / "fused.mkv"
    res = wisar("fuse", root, "t1", "--out", out, "--threshold", "scene", "--flicker", "off")
    assert res.returncode == 0, res.stderr
    assert "16-bit IR, automatic gain per frame" in res.stdout and "threshold scene:4:1" in res.stdout
    got = list(cv2.VideoCapture(str(out)).read() for _ in range(1))[0][1]
    assert got.shape == (512, 640, 3)


@pytest.mark.slow
def test_wisar_fuse_refuses_a_folder_with_a_gap_and_writes_nothing(tmp_path):
    base = duo()
    root = _pair_set(tmp_path, [base] * 5, ir_input=GAIN16)
    write_folder(root / "ir", [base], start=7)
    out = tmp_path / "fused.mkv"
    res = wisar("fuse", root, "t1", "--out", out)
    assert_one_line_exit_2(res, str(root / "ir"), "gaps", "re-export")
    assert not out.exists() and not any(p.name.startswith(".fused") for p in tmp_path.iterdir())


@pytest.mark.slow
def test_wisar_fuse_refuses_a_folder_of_mixed_sizes_and_writes_nothing(tmp_path):
    base = duo()
    frames = [base] * 5 + [cv2.resize(base, (320, 256))]
    root = _pair_set(tmp_path, frames, ir_input=GAIN16)
    out = tmp_path / "fused.mkv"
    res = wisar("fuse", root, "t1", "--out", out)
    assert_one_line_exit_2(res, "ir_000005.png", "320x256 16-bit", "one size")
    assert not out.exists() and not any(p.name.startswith(".fused") for p in tmp_path.iterdir())


@pytest.mark.slow
def test_wisar_fuse_and_check_refuse_palette_ir_with_a_how_to_line(tmp_path):
    grey = cv2.resize(cv2.imread(str(_data() / "baboons_aerial.jpg"), cv2.IMREAD_GRAYSCALE), (640, 512))
    coloured = cv2.applyColorMap(grey, cv2.COLORMAP_INFERNO)
    tmp_root = tmp_path / "src"
    tmp_root.mkdir()
    path = tmp_root / "ir_palette.mkv"
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"FFV1"), FPS, (640, 512), True)
    for _ in range(6):
        w.write(coloured)
    w.release()
    root = _pair_set(tmp_path, path, fmt="wisar-stimuli/1")
    os.replace(path, root / path.name)
    out = tmp_path / "fused.mkv"
    res = wisar("fuse", root, "t1", "--out", out)
    assert_one_line_exit_2(res, str(root / "ir_palette.mkv"), "palette", "White hot", "RawThermalImage")
    assert not out.exists()
    res = wisar("check", root, "--quiet")
    assert res.returncode == 2 and "palette" in res.stderr and "ir_palette.mkv" in res.stderr


@pytest.mark.slow
def test_wisar_check_passes_a_16_bit_set_and_flags_a_wrong_bit_depth(tmp_path):
    base = duo()
    root = _pair_set(tmp_path, [base] * 6, ir_input=GAIN16)
    res = wisar("check", root, "--quiet")
    # the only problems of this one-video set are the missing study videos and the 0.6 s tone task
    assert "bits" not in res.stderr and "palette" not in res.stderr, res.stderr
    m = json.loads((root / "manifest.json").read_text())
    del m["ir_input"]
    (root / "manifest.json").write_text(json.dumps(m))
    res = wisar("check", root, "--quiet")
    assert res.returncode == 2 and "holds 16-bit frames but the manifest's ir_input says 8 bits" in res.stderr
