"""The contracts between stages: calibration.json, manifest.json, targets CSV, the mount truth, the session folder."""

import json
import re
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pytest

from wisar_common.formats.calibration import (Calibration, CameraCalibration, calibration_from_dict, load_calibration, save_calibration)
from wisar_common.errors import InputError
from wisar_common.formats.session import (CSV_FILES, EVENT_COLUMNS, EVENTS_CSV, OPTIONAL_SESSION_FIELDS,
                                          RESPONSE_COLUMNS, RESPONSES_CSV, SESSION_FIELDS, CsvLog, ResumeState,
                                          read_rows, read_table, trial_key)
from stimuli.stimulus_set import TARGET_COLUMNS, load_set, load_targets, parse_manifest
from stimuli.synthetic.mount import DEFAULT_MOUNT, rotation_from_euler_deg


def _truth_calibration() -> Calibration:
    m = DEFAULT_MOUNT
    return Calibration(
        visible=CameraCalibration(m.visible.image_size, m.visible.K, m.visible.dist, 0.05),
        ir=CameraCalibration(m.ir.image_size, m.ir.K, m.ir.dist, 0.07),
        R_ir_to_visible=m.R_ir_to_visible, W_ir_to_visible=m.W_ir_to_visible,
        rig={"rows": 7, "cols": 9, "spacing_m": 0.1}, pairs=[{"name": "p0", "used": True, "reason": ""}],
        extra={"rotation_spread_deg": 0.01})


def test_mount_W_maps_far_ir_pixels_onto_their_visible_pixels():
    # Oracle: project points 80 m away through both true cameras with OpenCV.
    m = DEFAULT_MOUNT
    rng = np.random.default_rng(0)
    pts_vis = np.c_[rng.uniform(-30, 30, 50), rng.uniform(-20, 20, 50), np.full(50, 1e5)]
    ir_px = cv2.projectPoints(m.visible_to_ir_points(pts_vis).reshape(-1, 1, 3), np.zeros(3), np.zeros(3),
                              m.ir.K, None)[0].reshape(-1, 2)
    vis_px = cv2.projectPoints(pts_vis.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), m.visible.K, None)[0].reshape(-1, 2)
    h = np.c_[ir_px, np.ones(50)] @ m.W_ir_to_visible.T
    np.testing.assert_allclose(h[:, :2] / h[:, 2:], vis_px, atol=1e-3)


def test_rotation_from_euler_is_a_proper_rotation_matching_rodrigues_for_one_axis():
    R = rotation_from_euler_deg(0, 0, 30)
    expected, _ = cv2.Rodrigues(np.array([0, 0, np.deg2rad(30)]))
    np.testing.assert_allclose(R, expected, atol=1e-12)
    R = rotation_from_euler_deg(3, -4, 5)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)


def test_calibration_round_trips_through_json_keeping_extra_fields(tmp_path):
    path = tmp_path / "calibration.json"
    save_calibration(_truth_calibration(), path)
    data = json.loads(path.read_text())
    assert data["format"] == "wisar-calibration/1" and data["rotation_spread_deg"] == 0.01
    back = load_calibration(path)
    np.testing.assert_allclose(back.W_ir_to_visible, DEFAULT_MOUNT.W_ir_to_visible)
    np.testing.assert_allclose(back.ir.dist, DEFAULT_MOUNT.ir.dist)
    assert back.visible.image_size == (640, 480) and back.pairs[0]["name"] == "p0"


@pytest.mark.parametrize("mutate, message", [
    (lambda d: d["visible"].pop("K"), r"'visible\.K': missing; expected a numeric array of shape \(3, 3\)"),
    (lambda d: d["ir"].__setitem__("image_size", [320]), r"'ir\.image_size' must be \[width, height\]"),
    (lambda d: d.__setitem__("R_ir_to_visible", np.diag([1, 1, -1]).tolist()), "not a proper rotation"),
    (lambda d: d.__setitem__("W_ir_to_visible", np.zeros((3, 3)).tolist()), "not invertible"),
    (lambda d: d["visible"].__setitem__("dist", [0.1, 0.2, 0.3]), r"'visible\.dist' must be OpenCV distortion"),
])
def test_bad_calibration_fields_are_named(mutate, message):
    data = _truth_calibration().to_dict()
    mutate(data)
    with pytest.raises(InputError, match=message):
        calibration_from_dict(data, source="cal.json")


def _write_set(root, videos):
    root.mkdir(exist_ok=True)
    (root / "manifest.json").write_text(json.dumps(
        {"format": "wisar-stimuli/1", "name": "t", "calibration": "calibration.json", "videos": videos}))


def _video(i, role="study"):
    return {"id": f"v{i}", "role": role, "number": i if role == "study" else None, "visible": f"v{i}_vis.mp4",
            "ir": f"v{i}_ir.mp4", "fps": 30.0, "frames": 90, "targets": f"v{i}.csv"}


def test_a_well_formed_manifest_loads_with_absolute_paths(tmp_path):
    _write_set(tmp_path / "s", [_video(i) for i in (2, 1)] + [_video(9, "training")])
    s = load_set(tmp_path / "s")
    assert [v.id for v in s.study_videos] == ["v1", "v2"]
    assert [v.id for v in s.training_videos] == ["v9"]
    assert s.video("v2").visible == (tmp_path / "s" / "v2_vis.mp4").resolve()
    assert s.video("v1").duration_s == pytest.approx(3.0)
    with pytest.raises(InputError, match="no video with id 'v7'"):
        s.video("v7")


def test_manifest_problems_are_all_listed_naming_the_field(tmp_path):
    bad = _video(1)
    bad.update(number=0, fps=-1)
    dup = _video(2)
    dup["id"] = "v1"
    _write_set(tmp_path / "s", [bad, dup, _video(3)])
    _, problems = parse_manifest(tmp_path / "s")
    text = "\n".join(problems)
    assert "videos[0] (v1).number' must be a whole number >= 1" in text and "Table 3.1), got 0" in text
    assert "videos[0] (v1).fps' must be a positive number" in text
    assert "videos[1].id' 'v1' is used twice" in text
    assert "at least one training video" in text
    with pytest.raises(InputError):
        load_set(tmp_path / "s")


def test_manifest_of_another_version_is_refused(tmp_path):
    (tmp_path / "manifest.json").write_text(json.dumps({"format": "wisar-stimuli/0"}))
    with pytest.raises(InputError, match="regenerate it with this version"):
        load_set(tmp_path)


def test_targets_csv_is_parsed_and_bad_values_name_row_and_column(tmp_path):
    good = tmp_path / "t.csv"
    good.write_text(",".join(TARGET_COLUMNS) + "\nP1,person,blanket,ir,12,100.5,80,14,30\n")
    df = load_targets(good)
    assert df.loc[0, "frame"] == 12 and df.loc[0, "x"] == 100.5 and df.loc[0, "kind"] == "person"
    bad = tmp_path / "b.csv"
    bad.write_text(",".join(TARGET_COLUMNS) + "\nP1,person,x,ir,1,1,1,1,1\nC1,square,x,both,2,1,1,1,1\n")
    with pytest.raises(InputError, match=r"row 3, column 'kind'.*'square'"):
        load_targets(bad, kinds=("person", "circle"))  # a kind is any name; the protocol's kinds refuse others
    short = tmp_path / "s.csv"
    short.write_text("target_id,kind\nP1,person\n")
    with pytest.raises(InputError, match="missing columns"):
        load_targets(short)


# --------------------------------------------------------------------------- the session folder


def test_the_reader_leaves_out_torn_rows_and_names_their_lines_for_the_runner_and_the_analysis(tmp_path):
    # Oracle: the file written by hand; a torn row is one whose field count differs from the header's.
    path = tmp_path / "responses.csv"
    cols = ",".join(RESPONSE_COLUMNS)
    whole = "1,study,{t},,1,v{t},{t},combined,two_tone,0,1,3,2,1,100,0,2.5,1,{t}.5"
    path.write_text("\n".join([
        cols,
        whole.format(t=1),
        whole.format(t=2).rsplit(",", 3)[0],           # line 3: cut off by a power loss (16 of 19 fields)
        whole.format(t=3),
        whole.format(t=4) + ",extra",                   # line 5: one field too many
        '1,study,5,,1,"v\n5",5,combined,two_tone,0,1,3,2,1,100,0,2.5,1,5.5',  # lines 6-7: whole, a quoted newline
        "",                                             # a blank line is no row
        whole.format(t=6)[:7],                          # line 9: "1,study", a torn last row, no newline
    ]))
    table = read_table(path, RESPONSES_CSV)
    assert table.rows["trial"].tolist() == [1.0, 3.0, 5.0]
    assert table.rows["t_s"].tolist() == [1.5, 3.5, 5.5] and table.rows["pass"].isna().all()
    assert table.rows["video_id"].tolist() == ["v1", "v3", "v\n5"]
    assert [(t.line, t.fields, t.of) for t in table.torn] == [(3, 16, 19), (5, 20, 19), (9, 2, 19)]
    assert table.torn[0].number("trial") == 2.0 and table.torn[0].values["phase"] == "study"
    assert table.torn[2].number("trial") is None  # "1,study,6"[:7] == "1,study": no trial field
    # a file of whole rows (read by pandas' parser) and the same file with a torn row (read row by row)
    # give the same table
    whole_only = tmp_path / "whole.csv"
    whole_only.write_text("\n".join([cols] + [whole.format(t=t) for t in (1, 3)]) + "\n")
    torn_too = tmp_path / "torn.csv"
    torn_too.write_text(whole_only.read_text() + whole.format(t=2)[:20])
    pd.testing.assert_frame_equal(read_table(whole_only, RESPONSES_CSV).rows, read_table(torn_too, RESPONSES_CSV).rows)
    assert read_table(torn_too, RESPONSES_CSV).torn[0].line == 4
    # the runner's view of the same file: dicts of text, torn lines reported the same way
    lines: list[int] = []
    assert [r["trial"] for r in read_rows(path, torn=lines)] == ["1", "3", "5"] and lines == [3, 5, 9]


def test_the_reader_names_a_bad_number_a_missing_column_and_a_missing_file(tmp_path):
    path = tmp_path / "events.csv"
    path.write_text(",".join(EVENT_COLUMNS) + "\n1.0,key,study,1,,1,v1,fifteen,1.5,z,\n")
    with pytest.raises(InputError, match=r"events.csv: row 2, column 'frame': expected a number or empty, "
                                         r"got 'fifteen'"):
        read_table(path, EVENTS_CSV)
    path.write_text("t_s,event\n1.0,key\n")
    with pytest.raises(InputError, match=r"missing columns \['phase'"):
        read_table(path, EVENTS_CSV)
    with pytest.raises(InputError, match="file not found"):
        read_table(tmp_path / "none.csv", EVENTS_CSV)
    assert read_table(tmp_path / "none.csv", EVENTS_CSV, required=False).rows.empty


def test_the_resume_state_of_a_folder_is_what_its_rows_say_is_done(tmp_path):
    # Oracle: the rows below, written through the runner's writer, and what each one means.
    logs = {name: CsvLog.open(tmp_path, fmt) for name, fmt in CSV_FILES.items()}
    logs["questionnaire"].write({"run": 2, "form": "consent", "item": "1", "answer": "I agree", "t_s": 3.0})
    logs["questionnaire"].write({"run": 2, "form": "pre_training", "item": "1", "answer": "Yes", "t_s": 5.0})
    ev = logs["events"]
    ev.write({"t_s": 10.0, "event": "video_start", "phase": "training", "trial": 1, "pass": 1, "attempt": 1})
    ev.write({"t_s": 20.0, "event": "video_start", "phase": "training", "trial": 2, "pass": 1})  # no attempt: 1
    ev.write({"t_s": 30.0, "event": "video_start", "phase": "study", "trial": 1, "attempt": 1})
    ev.write({"t_s": 40.0, "event": "video_start", "phase": "study", "trial": 1, "attempt": 2})
    ev.write({"t_s": 42.25, "event": "flip", "phase": "study", "trial": 1, "attempt": 2, "frame": 5})
    logs["responses"].write({"run": 2, "phase": "training", "trial": 1, "pass": 1, "attempt": 1, "t_s": 15.0})
    for log in logs.values():
        log.close()
    with open(tmp_path / "responses.csv", "a") as fh:
        fh.write("2,training,2,1,1,t2")  # torn: training trial 2 is not done
    state = ResumeState.from_folder(tmp_path, {"status": "interrupted", "training_repeats": [True, False]})
    assert state.answered == {("consent", "1"), ("pre_training", "1")}
    assert state.responded == {("training", "1", "1")}
    assert dict(state.attempts) == {("training", "1", "1"): 1, ("training", "2", "1"): 1, ("study", "1", ""): 2}
    assert trial_key("study", 1, None) in state.attempts and trial_key("training", 2, 1) not in state.responded
    assert state.training_repeats == (True, False) and state.previous_status == "interrupted"
    assert state.clock_offset_s == pytest.approx(42.251)
    assert state.study_begun and state.trials_begun and [t.line for t in state.torn] == [3]
    empty = ResumeState.from_folder(tmp_path / "nothing", {})
    assert (empty.clock_offset_s, empty.attempts, empty.study_begun, empty.trials_begun) == (0.0, {}, False, False)


def _documented_fields(text: str) -> set[str]:
    """The field names of the session.json table of docs/formats.md (``a``, ``a.b``, ``a[].b``)."""
    section = text[text.index("### session.json"):text.index("### The CSV files")]
    names = set()
    for line in section.splitlines():
        if line.startswith("| `"):
            names.update(re.findall(r"`([a-z_]+(?:\[\])?(?:\.[a-z_0-9]+)*)`", line.split(" | ")[0]))
    return names


def _fields_of(data: dict, documented: set[str]) -> set[str]:
    """``data``'s keys, and the keys of each object or list of objects that the docs break down."""
    out = set(data)
    for key, value in data.items():
        for sub, prefix in ((value, key), ):
            if isinstance(sub, list) and f"{prefix}[]" in {d.split(".")[0] for d in documented}:
                for entry in sub:
                    out |= {f"{prefix}[].{k}" for k in entry}
            elif isinstance(sub, dict) and any(d.startswith(prefix + ".") for d in documented):
                out |= {f"{prefix}.{k}" for k in sub}
    return out


def test_docs_list_every_session_json_field_that_a_resumed_session_writes(tmp_path, short_synth_set):
    from study.agents import OracleAgent
    from study.session import SessionConfig, _rebuilt_session, run_session

    class Interrupted(OracleAgent):
        def answer_form(self, item):
            if item.form == "pre_training" and item.item == "2":
                raise KeyboardInterrupt
            return super().answer_form(item)

    cfg = SessionConfig(run=3, set_path=short_synth_set, sessions_dir=tmp_path / "s", audio="none", clock="virtual",
                        window_size=(320, 240), check_set=False)
    with pytest.raises(KeyboardInterrupt):
        run_session(cfg, agent=Interrupted(), draw_videos=False)  # undrawn: the same files (tests/test_frame_cache.py)
    folder = run_session(SessionConfig(**{**cfg.__dict__, "resume": True}), agent=OracleAgent(), draw_videos=False)
    written = json.loads((folder / "session.json").read_text())
    assert written["status"] == "completed" and len(written["resumes"]) == 1 and written["timing"]
    documented = _documented_fields((Path(__file__).parents[1] / "docs" / "formats.md").read_text())
    assert set(written) == set(SESSION_FIELDS)
    rebuilt = _rebuilt_session(tmp_path, 3).data  # the file a lost session.json is rebuilt as
    assert set(rebuilt) - set(SESSION_FIELDS) == set(OPTIONAL_SESSION_FIELDS)
    actual = _fields_of(written, documented) | _fields_of(rebuilt, documented)
    assert actual == documented, (f"written, not in docs/formats.md: {sorted(actual - documented)}; "
                                  f"in docs/formats.md, not written: {sorted(documented - actual)}")


def test_docs_list_the_columns_of_each_session_csv_in_order():
    text = (Path(__file__).parents[1] / "docs" / "formats.md").read_text()
    for fmt in CSV_FILES.values():
        m = re.search(rf"### {re.escape(fmt.filename)}\s+Columns: `([^`]*)`", text)
        assert m, f"docs/formats.md has no 'Columns:' line for {fmt.filename}"
        assert tuple(c.strip() for c in m.group(1).replace("\n", " ").split(",")) == fmt.columns
