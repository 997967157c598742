"""Bad input to ``wisar calibrate`` / ``wisar rig render``: exit 2, one line naming the file, no output."""

import shutil

import pytest

from wisar.cli import main


@pytest.fixture(scope="module")
def rig(rig_set):
    return rig_set(pairs=8, seed=21)[0]


def _copy_pairs(src, dst, names):
    dst.mkdir()
    for n in names:
        for cam in ("visible", "ir"):
            shutil.copy(src / f"{n}_{cam}.png", dst / f"{n}_{cam}.png")
    return dst


def _run(capsys, args):
    code = main(args)
    err = capsys.readouterr().err.strip().splitlines()
    return code, [line for line in err if "error" in line]


def test_empty_folder_exits_2_without_writing(tmp_path, capsys):
    (tmp_path / "rig").mkdir()
    out = tmp_path / "calibration.json"
    code, err = _run(capsys, ["calibrate", str(tmp_path / "rig"), "--out", str(out)])
    assert code == 2 and len(err) == 1 and "no rig image pairs" in err[0] and str(tmp_path / "rig") in err[0]
    assert not out.exists()


def test_unmatched_file_is_named(rig, tmp_path, capsys):
    d = _copy_pairs(rig, tmp_path / "rig", ["pair00", "pair01", "pair02"])
    shutil.copy(rig / "pair03_visible.png", d / "pair03_visible.png")
    out = tmp_path / "calibration.json"
    code, err = _run(capsys, ["calibrate", str(d), "--out", str(out)])
    assert code == 2 and "pair03_visible.png" in err[0] and "pair03_ir.png" in err[0]
    assert not out.exists()


def test_unreadable_image_is_named(rig, tmp_path, capsys):
    d = _copy_pairs(rig, tmp_path / "rig", ["pair00", "pair01", "pair02"])
    (d / "pair01_ir.png").write_bytes(b"not a png")
    out = tmp_path / "calibration.json"
    code, err = _run(capsys, ["calibrate", str(d), "--out", str(out)])
    assert code == 2 and "pair01_ir.png" in err[0] and "unreadable" in err[0]
    assert not out.exists()


def test_fewer_than_three_pairs_exits_2(rig, tmp_path, capsys):
    d = _copy_pairs(rig, tmp_path / "rig", ["pair00", "pair01"])
    out = tmp_path / "calibration.json"
    code, err = _run(capsys, ["calibrate", str(d), "--out", str(out)])
    assert code == 2 and "only 2 usable rig pairs" in err[0]
    assert not out.exists()


def test_wrong_rows_and_cols_suggests_the_right_ones(rig, tmp_path, capsys):
    out = tmp_path / "calibration.json"
    code, err = _run(capsys, ["calibrate", str(rig), "--out", str(out), "--rows", "6", "--cols", "9"])
    assert code == 2 and "--rows 7 --cols 9" in err[0]
    assert not out.exists()


def test_unknown_exclude_name_exits_2(rig, tmp_path, capsys):
    out = tmp_path / "calibration.json"
    code, err = _run(capsys, ["calibrate", str(rig), "--out", str(out), "--exclude", "pair99"])
    assert code == 2 and "pair99" in err[0]
    assert not out.exists()


def test_rig_render_rejects_a_too_small_rig_spec(tmp_path, capsys):
    code, err = _run(capsys, ["rig", "render", str(tmp_path / "x"), "--pairs", "1", "--rows", "2"])
    assert code == 2 and "--rows" in err[0]


@pytest.mark.slow
def test_rig_render_writes_pairs_and_truth(tmp_path, capsys):
    code = main(["rig", "render", str(tmp_path / "r"), "--pairs", "1", "--seed", "3"])
    assert code == 0
    assert (tmp_path / "r" / "pair00_visible.png").is_file() and (tmp_path / "r" / "truth.json").is_file()
