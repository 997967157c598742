"""The calibration's per-pair work on several processes (stimuli/calibration/workers.py): the same
calibration.json, byte for byte, as the serial path, and the serial path's errors."""

from __future__ import annotations

import operator
import os
import shutil
import signal
import subprocess
import sys

import numpy as np
import pytest

from stimuli.calibration.pipeline import calibrate_folder
from stimuli.calibration.workers import PairWorkers
from tests.helpers.env import ctrl_c_as_in_a_terminal, headless_env
from wisar.cli import main
from wisar_common.errors import InputError


@pytest.fixture(scope="module")
def by_workers(rig_set, tmp_path_factory):
    """``wisar calibrate --workers N`` of the 8-pair set for N = 1, 2, 3: {N: (calibration.json bytes, the
    command's result)}, and what the commands printed."""
    import contextlib
    import io

    import stimuli.calibration.pipeline as pipeline

    folder, tmp = rig_set(pairs=8, seed=21)[0], tmp_path_factory.mktemp("workers")
    results, calibrate, printed = [], pipeline.calibrate_folder, io.StringIO()

    def keep(*args, **kwargs):  # the command's own result, as it returns
        results.append(calibrate(*args, **kwargs))
        return results[-1]

    made = {}
    with pytest.MonkeyPatch.context() as mp, contextlib.redirect_stdout(printed):
        mp.setattr(pipeline, "calibrate_folder", keep)
        for n in (1, 2, 3):  # 3: more processes than this machine's cores, pairs owned by slots 0, 1, 2
            out = tmp / f"cal_{n}.json"
            assert main(["calibrate", str(folder), "--out", str(out), "--workers", str(n)]) == 0
            made[n] = (out.read_bytes(), results[-1])
    return made, printed.getvalue()


def test_calibration_json_is_byte_identical_with_1_2_and_3_worker_processes(by_workers):
    made, summary = by_workers
    assert "8 used" in summary
    assert made[2][0] == made[1][0]
    assert made[3][0] == made[1][0]


def test_pair_workers_yield_in_task_order_and_raise_a_failed_task_at_its_turn():
    tasks = [(k, (float(k), float(4 - k))) for k in range(9)]  # task 4 divides by zero (slot 4 % 2 = 0, here)
    with PairWorkers(2) as pool:
        got = []
        with pytest.raises(ZeroDivisionError):
            for value in pool.map(operator.truediv, tasks):
                got.append(value)
        assert got == [k / (4 - k) for k in range(4)]
        # a helper's exception too (task 1 is slot 1's), and the pool still works afterwards
        with pytest.raises(ZeroDivisionError):
            list(pool.map(operator.truediv, [(0, (1.0, 1.0)), (1, (1.0, 0.0))]))
        assert list(pool.map(operator.mul, [(k, (k, 3)) for k in range(5)])) == [0, 3, 6, 9, 12]
    with pytest.raises(ValueError, match="at least 1"):
        PairWorkers(0)


def test_an_unreadable_image_of_a_pair_in_a_helper_process_gives_the_serial_error(rig_set, tmp_path):
    folder = tmp_path / "rig"
    shutil.copytree(rig_set(pairs=8, seed=21)[0], folder)
    bad = sorted(folder.glob("*_ir.png"))[3]  # pair 3: slot 1 of 2
    bad.write_bytes(b"not a png")
    errors = []
    for n in (1, 2):
        with pytest.raises(InputError) as info:
            calibrate_folder(folder, show_progress=False, workers=n)
        errors.append(str(info.value))
    assert errors[0] == errors[1]
    assert bad.name in errors[0] and "unreadable image" in errors[0]


@pytest.mark.parametrize("bad", [0, -1, 1.5, "2", True])
def test_calibrate_folder_refuses_a_worker_count_that_is_not_a_whole_number_from_1(tmp_path, bad):
    with pytest.raises(InputError, match="--workers"):
        calibrate_folder(tmp_path, show_progress=False, workers=bad)


def test_default_workers_calibrate_a_set_as_the_serial_path_does(rig_set, by_workers):
    folder = rig_set(pairs=8, seed=21)[0]
    a = by_workers[0][1][1].calibration  # the serial path: --workers 1
    b = calibrate_folder(folder, show_progress=False).calibration
    np.testing.assert_array_equal(a.W_ir_to_visible, b.W_ir_to_visible)
    assert a.extra == b.extra and a.pairs == b.pairs


def test_ctrl_c_during_a_parallel_calibration_exits_130_with_one_line_and_no_helper_traceback(rig_set, tmp_path):
    folder = rig_set(pairs=8, seed=21)[0]
    out = tmp_path / "cal.json"
    proc = subprocess.Popen([sys.executable, "-m", "wisar.cli", "calibrate", str(folder), "--out", str(out),
                             "--workers", "2"], env=headless_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True,
                            preexec_fn=ctrl_c_as_in_a_terminal)
    for line in proc.stderr:  # until the first rig-plane round starts: the helper runs its pairs' tasks
        if line.startswith("refining on the rig plane"):
            break
    os.killpg(proc.pid, signal.SIGINT)  # Ctrl-C reaches the whole process group, as from a terminal
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "Traceback" not in err, err
    assert err.strip().splitlines()[-1] == "wisar calibrate: interrupted"
    assert not out.exists()
