"""``wisar calibrate --from-points`` / ``--from-similarity``: calibration without a rig.

Outside oracles: a known homography (synthetic ground truth) applied with
``cv2.perspectiveTransform``, ``cv2.getPerspectiveTransform`` for the
4-point case, and the fusion pipeline's own ``ir_coordinates`` to check that
the written calibration.json maps pixels as the similarity says.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from stimuli.calibration.factory import calibration_from_similarity, fit_points
from wisar_common.formats.calibration import load_calibration
from wisar_common.errors import InputError
from stimuli.fusion import FramePipeline
from tests.helpers.env import wisar_in_process

TRUE_W = np.array([[1.98, 0.03, 12.0], [-0.02, 2.01, -7.5], [1.0e-5, -2.0e-5, 1.0]])


def wisar(*args) -> subprocess.CompletedProcess:
    env = dict(os.environ, SDL_VIDEODRIVER="dummy", SDL_AUDIODRIVER="dummy")
    return subprocess.run([sys.executable, "-m", "wisar.cli", *map(str, args)], capture_output=True, text=True,
                          env=env, timeout=120)


def points_csv(path: Path, ir: np.ndarray, vis: np.ndarray, names=None) -> Path:
    lines = ["name,visible_x,visible_y,ir_x,ir_y"]
    for i, ((vx, vy), (ix, iy)) in enumerate(zip(vis, ir)):
        lines.append(f"{names[i] if names else f'p{i}'},{vx:.4f},{vy:.4f},{ix:.4f},{iy:.4f}")
    path.write_text("\n".join(lines) + "\n")
    return path


def true_pairs(n: int, seed: int = 0, noise_px: float = 0.3):
    rng = np.random.default_rng(seed)
    ir = np.column_stack([rng.uniform(10, 630, n), rng.uniform(10, 500, n)])
    vis = cv2.perspectiveTransform(ir.reshape(-1, 1, 2), TRUE_W).reshape(-1, 2)
    return ir, vis + rng.normal(0, noise_px, vis.shape)


def test_points_recover_a_known_homography_and_name_the_outliers():
    ir, vis = true_pairs(20)
    vis[3] += (40, -25)   # two mismatched pairs
    vis[11] += (-15, 30)
    names = tuple(f"p{i}" for i in range(20))
    fit = fit_points(vis, ir, names)
    assert list(np.flatnonzero(~fit.inliers)) == [3, 11]
    assert fit.rms_px < 0.6  # the 0.3 px noise
    probe = np.array([[0.0, 0.0], [639.0, 511.0], [320.0, 256.0]]).reshape(-1, 1, 2)
    err = cv2.perspectiveTransform(probe, fit.W) - cv2.perspectiveTransform(probe, TRUE_W)
    assert np.abs(err).max() < 1.0
    assert "p3 (" in fit.summary() and "p11 (" in fit.summary()


def test_a_fit_through_4_of_7_points_is_refused_naming_the_3_that_disagree():
    # any 4 pairs fit a homography exactly: RANSAC's "4 inliers, residual 0.00 px" proves nothing about the rest
    ir, vis = true_pairs(7, seed=5)
    vis[[1, 3, 5]] = vis[[1, 3, 5]][::-1] + (80, -60)  # three wrong matches among four good ones
    with pytest.raises(InputError) as info:
        fit_points(vis, ir, tuple(f"p{i}" for i in range(7)))
    msg = str(info.value)
    # any 4 of the 7 fit exactly, so RANSAC cannot tell the good four from another four: the message names the
    # three that disagree with the fit it found, and the fit is refused either way
    named = [i for i in range(7) if f"p{i} (" in msg]
    assert "only 4 of 7" in msg and len(named) == 3, msg
    vis6, ir6 = np.delete(vis, [1, 3], axis=0), np.delete(ir, [1, 3], axis=0)  # 4 of 5 agree: still only 4
    with pytest.raises(InputError, match="only 4 of 5"):
        fit_points(vis6, ir6, tuple(f"q{i}" for i in range(5)))


def test_four_points_give_opencvs_exact_homography():
    ir = np.array([[10, 10], [600, 20], [620, 500], [15, 490]], float)
    vis = cv2.perspectiveTransform(ir.reshape(-1, 1, 2), TRUE_W).reshape(-1, 2)
    fit = fit_points(vis, ir, tuple("abcd"))
    expected = cv2.getPerspectiveTransform(ir.astype(np.float32), vis.astype(np.float32))
    assert np.allclose(fit.W, expected / expected[2, 2], atol=1e-6)
    assert fit.residuals_px.max() < 1e-3  # exact up to the solver's precision


def test_similarity_calibration_maps_pixels_as_documented():
    cal = calibration_from_similarity(2.5, -98.0, -64.0, visible_size=(1280, 1024), ir_size=(320, 240))
    pipe = FramePipeline(cal)
    vis_pts = np.array([[639.5 - 98, 511.5 - 64], [639.5 - 98 + 2.5 * 100, 511.5 - 64 - 2.5 * 50]])
    ir = pipe.ir_coordinates(vis_pts)
    assert np.allclose(ir, [[159.5, 119.5], [259.5, 69.5]], atol=1e-6)
    assert cal.extra["made_by"]["method"] == "similarity"


@pytest.mark.slow
def test_wisar_calibrate_from_points_writes_a_calibration_recording_how(tmp_path):
    ir, vis = true_pairs(12, seed=3)
    vis[5] += (30, 30)
    csv = points_csv(tmp_path / "points.csv", ir, vis)
    out = tmp_path / "calibration.json"
    res = wisar("calibrate", "--from-points", csv, "--visible-size", "1280x1024", "--ir-size", "640x512",
                "--out", out)
    assert res.returncode == 0, res.stderr
    assert "residual RMS" in res.stdout and "outliers (left out): p5" in res.stdout
    cal = load_calibration(out)
    made = json.loads(out.read_text())["made_by"]
    assert made["method"] == "points" and made["pairs"] == 12 and made["inliers"] == 11
    assert made["outliers"][0]["name"] == "p5"
    assert cal.visible.image_size == (1280, 1024) and cal.ir.image_size == (640, 512)


@pytest.mark.slow
@pytest.mark.parametrize("case", ["three_pairs", "collinear", "three_of_four_collinear", "scale_zero",
                                  "scale_negative", "missing_sizes"])
def test_bad_calibration_input_exits_2_with_one_line_and_writes_nothing(tmp_path, case):
    out = tmp_path / "calibration.json"
    sizes = ["--visible-size", "1280x1024", "--ir-size", "640x512"]
    if case == "three_pairs":
        ir, vis = true_pairs(3)
        csv = points_csv(tmp_path / "p.csv", ir, vis)
        args, needles = ["--from-points", csv, *sizes], [str(csv), "at least 4"]
    elif case == "collinear":
        ir = np.column_stack([np.linspace(0, 600, 6), np.linspace(0, 400, 6)])
        vis = cv2.perspectiveTransform(ir.reshape(-1, 1, 2), TRUE_W).reshape(-1, 2)
        csv = points_csv(tmp_path / "p.csv", ir, vis)
        args, needles = ["--from-points", csv, *sizes], [str(csv), "one line", "add points"]
    elif case == "three_of_four_collinear":
        ir = np.array([[0, 0], [100, 100], [200, 200], [0, 300]], float)
        vis = cv2.perspectiveTransform(ir.reshape(-1, 1, 2), TRUE_W).reshape(-1, 2)
        csv = points_csv(tmp_path / "p.csv", ir, vis)
        args, needles = ["--from-points", csv, *sizes], [str(csv), "three of the four"]
    elif case == "scale_zero":
        args, needles = ["--from-similarity", "0,1,2", *sizes], ["SCALE must be > 0", "--from-similarity"]
    elif case == "scale_negative":
        args, needles = ["--from-similarity=-1.5,0,0", *sizes], ["SCALE must be > 0"]
    else:
        args, needles = ["--from-similarity", "2,0,0"], ["--visible-size", "--ir-size"]
    # one refusal by a real process (its exit status and its one line on stderr), the others by the same
    # command line in this process (tests/helpers/env.py wisar_in_process: fds 1 and 2 caught), 0.7 CPU-s less each
    run = wisar if case == "three_pairs" else wisar_in_process
    res = run("calibrate", *args, "--out", out)
    assert res.returncode == 2, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in res.stderr, res.stderr
    for n in needles:
        assert n in lines[0], lines[0]
    assert not out.exists() and [p.name for p in tmp_path.iterdir() if p.name != "p.csv"] == []


def test_fit_refuses_coincident_points():
    ir = np.array([[5.0, 5.0]] * 5)
    with pytest.raises(InputError, match="one line"):
        fit_points(ir * 2, ir, tuple("abcde"))
