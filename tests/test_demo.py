"""``wisar demo`` end to end, reduced (4 runs, 3 s videos, 6 rig pairs), as CI runs it.

Outside oracles: the true synthetic mount (stimuli.synthetic.mount.DEFAULT_MOUNT)
for the calibration the demo made, hashlib for "the set carries that
calibration", the files the analysis wrote for what the demo printed.
"""

from __future__ import annotations

import hashlib
import json

import numpy as np
import pandas as pd
import pytest

from wisar_common.formats.calibration import load_calibration
from stimuli.synthetic.mount import DEFAULT_MOUNT
from tests.helpers.demo import REDUCED_RIG_PAIRS, REDUCED_RUNS
from tests.helpers.env import wisar_in_process


@pytest.fixture(scope="module")
def demo(reduced_demo):
    run = reduced_demo
    assert run.returncode == 0, run.stderr[-3000:]
    return run


def sha(path):
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_reduced_demo_makes_every_stage_under_one_folder(demo):
    out = demo.out
    assert len(list((out / "rig").glob("*_visible.png"))) == REDUCED_RIG_PAIRS
    assert len(list((out / "rig").glob("*_ir.png"))) == REDUCED_RIG_PAIRS
    manifest = json.loads((out / "set" / "manifest.json").read_text())
    assert len([v for v in manifest["videos"] if v["role"] == "study"]) == 8
    # the set carries the calibration made from the rig images, byte for byte
    assert sha(out / "set" / manifest["calibration"]) == sha(out / "calibration.json")
    folders = sorted((out / "sessions").glob("run-*"))
    assert [f.name for f in folders] == [f"run-{r:04d}" for r in range(1, REDUCED_RUNS + 1)]
    for f in folders:
        assert json.loads((f / "session.json").read_text())["status"] == "completed"
    for name in ("report.html", "report.md", "trials.csv", "lsmeans.csv", "anova.csv"):
        assert (out / "report" / name).is_file(), name


def test_demo_calibration_recovers_the_true_mount(demo):
    cal = load_calibration(demo.out / "calibration.json")
    W_true = DEFAULT_MOUNT.W_ir_to_visible
    # map the IR image corners through both homographies: the calibrated one lands within 1 visible pixel
    w, h = DEFAULT_MOUNT.ir.image_size
    corners = np.array([[0, 0, 1], [w - 1, 0, 1], [0, h - 1, 1], [w - 1, h - 1, 1]], float).T

    def apply(W):
        p = W @ corners
        return (p[:2] / p[2]).T

    assert np.max(np.linalg.norm(apply(cal.W_ir_to_visible) - apply(W_true), axis=1)) < 1.0


def test_demo_prints_the_report_path_and_the_display_ls_means_of_the_analysis(demo):
    out = demo.stdout
    assert f"Report: {demo.out / 'report' / 'report.html'}" in out
    ls = pd.read_csv(demo.out / "report" / "lsmeans.csv")
    # the printed main table holds the LS means the analysis wrote, for both responses and displays
    lines = {line.split("  ")[0]: line for line in out.splitlines()}
    for label, display in (("Combined", "combined"), ("Side-By-Side", "side_by_side")):
        line = lines[label]
        for response in ("false_positives", "miscounted_tones"):
            rows = ls[(ls["response"] == response) & (ls["spec"] == "display") & (ls["display"] == display)]
            value = rows["lsmean"].iloc[0]
            assert f"{value:.4f}" in line, (label, response, line)
    assert "p (display)" in out
    trials = pd.read_csv(demo.out / "report" / "trials.csv")
    assert len(trials) == REDUCED_RUNS * 8
    assert (trials.groupby(["display", "task"]).size() == REDUCED_RUNS * 2).all()


@pytest.mark.slow
def test_demo_refuses_a_non_empty_folder_with_one_line(tmp_path):
    (tmp_path / "keep.txt").write_text("data")
    # in-process (tests/test_bad_input.py runs the demo's refusal as a real process for the exit status)
    proc = wisar_in_process("demo", "--out", tmp_path, "--runs", "4", "--duration-s", "3", cwd=tmp_path)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "not empty" in lines[0] and str(tmp_path) in lines[0]
    assert (tmp_path / "keep.txt").read_text() == "data" and len(list(tmp_path.iterdir())) == 1


@pytest.mark.slow
@pytest.mark.parametrize("args, word", [(["--duration-s", "1"], "--duration-s"), (["--runs", "1"], "--runs")])
def test_demo_bad_options_exit_2_naming_the_option(tmp_path, args, word):
    proc = wisar_in_process("demo", "--out", tmp_path / "new", *args, cwd=tmp_path)
    assert proc.returncode == 2 and word in proc.stderr
    assert not (tmp_path / "new").exists()
