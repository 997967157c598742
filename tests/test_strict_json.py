"""Every JSON the project writes is strict JSON (RFC 8259): no NaN or Infinity, which other tools refuse.

The oracle is Python's own parser made strict: ``json.loads`` with a ``parse_constant`` that raises on the
three non-JSON constants ``NaN``, ``Infinity`` and ``-Infinity``.
"""

from __future__ import annotations

import ast
import json
import math
from pathlib import Path

import numpy as np
import pytest

from wisar_common.outputs import dump_json, json_ready, write_json_atomic

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("wisar", "wisar_common", "stimuli", "study", "analysis")


def strict_loads(text: str):
    def refuse(name):
        raise ValueError(f"not JSON: {name}")

    return json.loads(text, parse_constant=refuse)


def test_the_strict_parser_refuses_what_pythons_json_writes_for_nan():
    with pytest.raises(ValueError, match="NaN"):
        strict_loads(json.dumps({"rms_px": float("nan")}))


def test_non_finite_numbers_are_written_as_null_everywhere_in_the_tree(tmp_path):
    data = {"a": float("nan"), "b": [1.5, float("inf"), -float("inf")], "c": np.float64("nan"),
            "d": np.array([[1.0, np.nan], [np.inf, 2.0]]), "e": (np.int64(3), np.bool_(True)),
            "f": {"g": np.float32(0.5), "h": Path("x/y")}}
    path = tmp_path / "x.json"
    write_json_atomic(path, data)
    got = strict_loads(path.read_text())
    assert got == {"a": None, "b": [1.5, None, None], "c": None, "d": [[1.0, None], [None, 2.0]], "e": [3, True],
                   "f": {"g": 0.5, "h": "x/y"}}
    import io

    buf = io.StringIO()
    dump_json(data, buf)
    assert strict_loads(buf.getvalue()) == got
    with pytest.raises(TypeError, match="set"):
        json_ready({"s": {1, 2}})


@pytest.mark.slow  # a whole command
def test_a_calibration_from_similarity_is_strict_json_and_reads_back_not_estimated(tmp_path):
    """calibration.json of `wisar calibrate --from-similarity` held "rms_px": NaN (issue 24)."""
    from wisar.cli import main
    from wisar_common.formats.calibration import load_calibration

    out = tmp_path / "calibration.json"
    code = main(["calibrate", "--from-similarity", "0.5,10,-4", "--visible-size", "640x480", "--ir-size", "320x240",
                 "--out", str(out)])
    assert code == 0
    text = out.read_text()
    data = strict_loads(text)
    assert data["visible"]["rms_px"] is None and data["ir"]["rms_px"] is None  # not measured: null
    cal = load_calibration(out)
    assert math.isnan(cal.visible.rms_px) and math.isnan(cal.ir.rms_px)


@pytest.mark.slow  # a whole command
def test_the_rig_check_report_on_stdout_is_strict_json(capsys):
    from wisar.cli import main

    # 2 frames: the flip-interval SD is not measurable (NaN inside), the report must still be JSON
    main(["run", "--check", "--audio", "none", "--check-seconds", "0.07", "--window", "320x240"])
    report = strict_loads(capsys.readouterr().out)
    assert report["interval_sd_ms"] is None and report["ok"] is False


def _json_writes(tree: ast.AST):
    for node in ast.walk(tree):
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr in ("dump", "dumps") \
                and isinstance(node.func.value, ast.Name) and node.func.value.id == "json":
            yield node


def test_every_json_writer_of_the_package_goes_through_the_strict_writer():
    """json.dump / json.dumps only in wisar_common/outputs.py; elsewhere each call is strict (allow_nan=False)."""
    loose = []
    for pkg in PACKAGES:
        for path in sorted((REPO / pkg).rglob("*.py")):
            rel = path.relative_to(REPO).as_posix()
            if rel == "wisar_common/outputs.py":
                continue
            for call in _json_writes(ast.parse(path.read_text(encoding="utf-8"))):
                strict = any(k.arg == "allow_nan" and isinstance(k.value, ast.Constant) and k.value.value is False
                             for k in call.keywords)
                if not strict:
                    loose.append(f"{rel}:{call.lineno}")
    assert loose == [], f"use wisar_common.outputs.write_json_atomic / dump_json (or allow_nan=False): {loose}"


@pytest.mark.slow  # sync's signal processing
def test_a_message_about_a_limit_says_the_option_that_sets_it_not_the_code(tmp_path):
    """Issue 24: "(SyncConfig.min_overlap_s)" and "lower ToneConfig.count_min" named code the user cannot set."""
    from wisar_common.errors import InputError
    from wisar_common.formats.schedule import ToneConfig, tone_limits
    from stimuli.sync import MotionSignal, SyncConfig, estimate_offset

    with pytest.raises(InputError) as tone:
        tone_limits(1.0, ToneConfig(), video_id="v1")
    assert "Config" not in str(tone.value) and "use a video of at least" in str(tone.value)
    assert "[tones] count_min" in str(tone.value)  # the limit itself is the protocol's (issue 23), settable there
    rng = np.random.default_rng(0)
    motion = MotionSignal(shift_px=rng.normal(size=(90, 2)), response=np.ones(90), fps=30.0, size=(64, 48))
    with pytest.raises(InputError) as sync:  # 3 s of motion, below the 4 s sync needs (issue 25)
        estimate_offset(motion, motion, config=SyncConfig(min_overlap_s=10.0))
    assert "Config" not in str(sync.value) and "use longer recordings" in str(sync.value)
    from wisar.cli import main

    with pytest.raises(SystemExit) as help_exit:  # and the option exists
        main(["sync", "--help"])
    assert help_exit.value.code == 0
