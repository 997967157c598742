"""The shared helpers: durable JSON, format/version refusal, hashes, progress."""

import hashlib
import io
import json

import numpy as np
import pytest

from wisar_common.errors import InputError
from wisar_common.progress import progress
from wisar_common.inputs import read_versioned_json, sha256_file
from wisar_common.outputs import write_json_atomic


def test_atomic_json_round_trips_numpy_values_and_leaves_no_temp_file(tmp_path):
    path = tmp_path / "x.json"
    write_json_atomic(path, {"format": "t/1", "a": np.arange(3), "b": np.float64(2.5)})
    assert json.loads(path.read_text()) == {"format": "t/1", "a": [0, 1, 2], "b": 2.5}
    assert [p.name for p in tmp_path.iterdir()] == ["x.json"]


def test_atomic_json_replaces_the_old_file(tmp_path):
    path = tmp_path / "x.json"
    write_json_atomic(path, {"v": 1})
    write_json_atomic(path, {"v": 2})
    assert json.loads(path.read_text()) == {"v": 2}


def test_versioned_json_refuses_another_version_naming_file_and_fix(tmp_path):
    path = tmp_path / "c.json"
    path.write_text(json.dumps({"format": "wisar-calibration/2"}))
    with pytest.raises(InputError, match=r"c\.json.*'wisar-calibration/2'.*expected 'wisar-calibration/1'.*regenerate"):
        read_versioned_json(path, "wisar-calibration/1")


def test_versioned_json_refuses_missing_and_broken_files(tmp_path):
    with pytest.raises(InputError, match="file not found"):
        read_versioned_json(tmp_path / "none.json", "f/1")
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(InputError, match="not valid JSON"):
        read_versioned_json(bad, "f/1")
    lst = tmp_path / "list.json"
    lst.write_text("[1, 2]")
    with pytest.raises(InputError, match="expected a JSON object"):
        read_versioned_json(lst, "f/1")


def test_sha256_matches_hashlib(tmp_path):
    path = tmp_path / "blob"
    data = bytes(range(256)) * 5000
    path.write_bytes(data)
    assert sha256_file(path, chunk_bytes=1000) == hashlib.sha256(data).hexdigest()


def test_progress_yields_every_item_and_reports_the_total():
    out = io.StringIO()
    assert list(progress(range(5), desc="work", stream=out)) == [0, 1, 2, 3, 4]
    text = out.getvalue()
    assert "work" in text and "5/5" in text
