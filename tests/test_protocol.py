"""The protocol file (wisar_common.formats.protocol): the thesis preset reproduces the code before it,
bad protocols are refused naming the field, generated designs are balanced, every stage reads it."""

import collections
import gzip
import io
import hashlib
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from stimuli.fusion.modes import COMPOSE_MODES, read_protocol
from stimuli.stimulus_set import load_set
from study.schedule import make_schedule
from wisar_common.errors import InputError
from wisar_common.formats import session as S
from wisar_common.formats.protocol import PRESETS, load_protocol, parse_protocol, williams_rows
from wisar_common.formats.schedule import load_schedule, schedule_protocol
from tests.helpers.protocols import FUTURE, VISIBLE_PARAMS

DATA = Path(__file__).resolve().parent / "data"
GOLDEN = DATA / "protocol_golden"
PRESET_TEXT = PRESETS["thesis2009"].read_text(encoding="utf-8")


def _parse(text):
    return parse_protocol(text, source="p.toml", modes=COMPOSE_MODES)


# ---------------------------------------------------------------------- the preset is today's behaviour

def test_thesis_preset_gives_the_schedules_of_the_code_before_protocols_for_runs_0_to_63():
    # schedules_0_63.json.gz was written by commit f917ad9 (tests/data/protocol_golden/make_golden.py)
    golden = json.loads(gzip.decompress((GOLDEN / "schedules_0_63.json.gz").read_bytes()))
    stim = load_set(GOLDEN / "set")
    for run in range(64):
        made = make_schedule(run, stim)
        record = made.pop("protocol")
        assert json.loads(json.dumps(made)) == golden[str(run)], run
        assert record["name"] == "thesis2009"
        assert record["sha256"] == hashlib.sha256(PRESET_TEXT.encode()).hexdigest()
        assert record["text"] == PRESET_TEXT


def test_the_default_protocol_is_the_thesis_preset_everywhere():
    p = read_protocol()
    assert p.name == "thesis2009" and p.study_videos == 8 and p.block_size == 4
    assert [d.key for d in p.displays] == ["side_by_side", "combined"]
    assert [t.key for t in p.tasks] == ["two_tone", "one_tone"]
    assert p.fixed == "display * task + video + position"


# ---------------------------------------------------------------------- bad protocols, one line naming the field

def _edit(old, new, text=PRESET_TEXT):
    assert old in text
    return text.replace(old, new, 1)


BAD = {
    "unknown mode": (_edit('mode = "combined"', 'mode = "combind"'), "displays[1].mode: unknown compose mode 'combind'"),
    "cell never scheduled": (_edit('["SH", "SL", "CH", "CL", "SH", "SL", "CH", "CL"],\n    ["SL", "CH", "CL", "SH", "SL", "CH", "CL", "SH"],\n    ["CH", "CL", "SH", "SL", "CH", "CL", "SH", "SL"],\n    ["CL", "SH", "SL", "CH", "CL", "SH", "SL", "CH"],',
                                   '["SH", "SL", "CH", "SH", "SL", "CH", "SH", "SL"],'),
                             "design.table: cell CL is never scheduled"),
    "too few videos": (_edit("study_videos = 8", "study_videos = 3"),
                       "design.study_videos: 3 videos are too few for the design's 4 cells"),
    "duplicate key": (_edit('key = "combined"', 'key = "side_by_side"'),
                      "displays[1].key: duplicate key 'side_by_side' (also displays[0])"),
    "duplicate code": (_edit('code = "L"', 'code = "H"'), "tasks[1].code: duplicate code 'H'"),
    "missing text": (_edit('label = "Single Tone"\n', ''), "tasks[1].label: missing; expected a text"),
    "empty text": (_edit('label = "Combined"', 'label = "  "'), "displays[1].label: expected a non-empty text"),
    "unknown field": (_edit('[training]\n', '[training]\nrepeat = true\n'), "training.repeat: unknown field"),
    "another format": (_edit('format = "wisar-protocol/1"', 'format = "wisar-protocol/9"'), "format: expected"),
    "bad pitch": (_edit('pitches = ["high"]', 'pitches = ["middle"]'), "tasks[1].pitches"),
    "unknown cell code": (_edit('["SH", "SL", "CH", "CL", "SH", "SL", "CH", "CL"]', '["SH", "SL", "CH", "XL", "SH", "SL", "CH", "CL"]'),
                          "design.table[0][3]: unknown cell code 'XL'"),
    "row too short": (_edit('["SH", "SL", "CH", "CL", "SH", "SL", "CH", "CL"]', '["SH", "SL", "CH", "CL"]'),
                      "design.table[0]: expected 8 cell codes"),
    "unbalanced": (_edit('["SH", "SL", "CH", "CL", "SH", "SL", "CH", "CL"]', '["SH", "SH", "CH", "CL", "SH", "SL", "CH", "CL"]'),
                   "design.table: unbalanced"),
    "unknown analysis term": (_edit('fixed = "display * task + video + position"', 'fixed = "display * fatigue"'),
                              "analysis.fixed: unknown term 'fatigue'"),
    "bad tones": (_edit("count_min = 4", "count_min = 1"), "tones: ToneConfig.count_min"),
    "not toml": ("format = \n", "not a valid TOML file"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_a_bad_protocol_is_refused_with_one_line_naming_the_field(case):
    text, expected = BAD[case]
    with pytest.raises(InputError) as info:
        _parse(text)
    message = str(info.value)
    assert message.startswith("p.toml: ") and expected in message and "\n" not in message, message


def test_duplicate_toml_keys_are_refused_naming_the_line():
    with pytest.raises(InputError, match=r"p.toml: not a valid TOML file \(Cannot overwrite a value"):
        _parse(_edit('study_videos = 8', 'study_videos = 8\nstudy_videos = 8'))


def test_an_unbalanced_design_is_accepted_only_when_allowed_and_says_what_is_unbalanced():
    text = BAD["unbalanced"][0]
    p = parse_protocol(text, source="p.toml", modes=COMPOSE_MODES, allow_unbalanced=True)
    bal = p.balance()
    assert not bal.balanced
    assert any(line.startswith("row 0:") for line in bal.problems)
    assert _parse(_edit("[design]\n", "[design]\nallow_unbalanced = true\n", text)).allow_unbalanced


def test_a_protocol_file_that_is_missing_or_not_utf8_is_refused(tmp_path):
    with pytest.raises(InputError, match="protocol file not found"):
        load_protocol(tmp_path / "none.toml")
    bad = tmp_path / "latin1.toml"
    bad.write_bytes("name = 'Müller'".encode("latin-1"))
    with pytest.raises(InputError, match="not UTF-8 text"):
        load_protocol(bad)


def test_texts_in_other_scripts_are_kept_as_written(tmp_path):
    text = _edit('label = "Combined"', 'label = "Kombiniert – 融合表示"')
    assert _parse(text).display("combined").label == "Kombiniert – 融合表示"


# ---------------------------------------------------------------------- generated designs

@pytest.mark.parametrize("n", [2, 3, 4, 5, 6, 7])
def test_williams_rows_are_latin_squares_balanced_for_neighbours(n):
    rows = williams_rows(n)
    assert len(rows) == (n if n % 2 == 0 else 2 * n)
    for row in rows:
        assert sorted(row) == list(range(n))
    for col in zip(*rows):
        # every treatment equally often in every column
        assert set(collections.Counter(col).values()) == {len(rows) // n}
    pairs = collections.Counter((a, b) for row in rows for a, b in zip(row, row[1:]))
    # Williams (1949): every ordered pair of distinct treatments is adjacent equally often
    assert len(pairs) == n * (n - 1) and set(pairs.values()) == {len(rows) // n}


def _set(root: Path, n_study: int) -> Path:
    videos = [{"id": f"v{n}", "role": "study", "number": n, "visible": f"v{n}_vis.mp4", "ir": f"v{n}_ir.mp4",
               "fps": 30.0, "frames": 1800, "targets": f"v{n}.csv"} for n in range(1, n_study + 1)]
    videos += [{"id": f"t{k}", "role": "training", "number": None, "visible": f"t{k}_vis.mp4", "ir": f"t{k}_ir.mp4",
                "fps": 30.0, "frames": 900, "targets": f"t{k}.csv"} for k in (1, 2)]
    root.mkdir(parents=True)
    (root / "manifest.json").write_text(json.dumps({"format": "wisar-stimuli/1", "name": "twelve",
                                                    "calibration": "calibration.json", "videos": videos}))
    return root


def test_the_future_work_protocol_shows_each_of_six_cells_twice_and_each_video_in_every_cell_per_block(tmp_path):
    protocol = read_protocol(FUTURE)
    assert protocol.block_size == 6 and protocol.study_videos == 12 and len(protocol.cells) == 6
    stim = load_set(_set(tmp_path / "set", 12))
    per_video = collections.defaultdict(collections.Counter)
    for run in range(6):
        sched = make_schedule(run, stim, protocol=protocol)
        cells = collections.Counter((t["display"], t["task"]) for t in sched["trials"])
        assert len(cells) == 6 and set(cells.values()) == {2}, run
        assert sorted(t["position"] for t in sched["trials"]) == list(range(1, 13))
        for t in sched["trials"]:
            per_video[t["number"]][(t["display"], t["task"])] += 1
        # training: every display and every task at least once per pass
        training = sched["training"]
        assert {t["display"] for t in training} == {"visible", "side_by_side", "combined"}
        assert {t["task"] for t in training} == {"one_tone", "two_tone"}
        one = [t for t in sched["trials"] if t["task"] == "one_tone"]
        assert all(tone["pitch"] == "high" for t in one for tone in t["tones"])
    assert all(len(c) == 6 and set(c.values()) == {1} for c in per_video.values())


def test_a_set_of_the_wrong_size_is_refused_naming_the_protocol(tmp_path):
    stim = load_set(_set(tmp_path / "set", 12))
    with pytest.raises(InputError, match=r"expected 8 study videos numbered 1-8 \(the columns of protocol 'thesis2009'"):
        make_schedule(0, stim)


def test_the_schedule_carries_its_protocol_and_is_validated_against_it(tmp_path):
    protocol = read_protocol(FUTURE)
    stim = load_set(_set(tmp_path / "set", 12))
    sched = make_schedule(3, stim, protocol=protocol)
    path = tmp_path / "schedule.json"
    path.write_text(json.dumps(sched))
    assert schedule_protocol(load_schedule(path)).sha256 == protocol.sha256
    sched["trials"][0]["display"] = "fused"
    path.write_text(json.dumps(sched))
    with pytest.raises(InputError, match=r"trials\[0\]: display/task must be one of \('visible', 'side_by_side', "
                                         r"'combined'\)"):
        load_schedule(path)
    sched["protocol"]["text"] += "\n# edited"
    path.write_text(json.dumps(sched))
    with pytest.raises(InputError, match="protocol.sha256 .* does not match its text"):
        load_schedule(path)


# ---------------------------------------------------------------------- sessions from before protocols

def test_a_session_written_before_protocols_and_csv_versions_stays_readable():
    folder = GOLDEN / "session_before_protocols"
    session = S.read_session(folder / "session.json")
    assert "csv_version" not in session and "protocol" not in session
    schedule = load_schedule(folder / "schedule.json")
    assert "protocol" not in schedule
    assert schedule_protocol(schedule).name == "thesis2009"
    protocol = read_protocol(FUTURE)
    responses = S.read_table(folder / "responses.csv", S.responses_format(protocol.questions[:0])).rows
    assert len(responses) >= 8 and "t_s" in responses
    state = S.ResumeState.from_folder(folder, session)
    assert state.study_begun


def test_a_session_of_a_newer_csv_version_is_refused_naming_the_field(tmp_path):
    with pytest.raises(InputError, match="field 'csv_version' must be a CSV format version 1-3"):
        S.validate_session({"status": "completed", "csv_version": 4}, tmp_path / "session.json")


def test_the_responses_format_puts_protocol_questions_before_t_s():
    fmt = S.responses_format(read_protocol(FUTURE).questions)
    assert fmt.columns[-2:] == ("effort", "t_s") and "effort" in fmt.numeric
    assert S.responses_format(()) is S.RESPONSES_CSV


# ---------------------------------------------------------------------- the compose modes

def test_every_mode_a_protocol_can_name_is_a_registered_function():
    assert set(COMPOSE_MODES) == {"visible", "ir", "side_by_side", "combined"}
    assert COMPOSE_MODES["side_by_side"].panes == 2


def test_the_composer_refuses_an_unregistered_mode_instead_of_showing_the_fused_view():
    from study.composer import frame_composer

    with pytest.raises(InputError, match="display mode 'combind' is not a registered compose mode"):
        frame_composer("combind", None, None, fps=30.0, size=(64, 48))


def test_the_visible_mode_shows_the_visible_frame_and_the_ir_mode_the_aligned_ir(tmp_path):
    from stimuli.fusion import Flicker, FramePipeline
    from stimuli.synthetic.flyover import calibration_from_mount
    from study.composer import frame_composer

    cal = calibration_from_mount()
    pipe = FramePipeline(cal)
    w, h = pipe.visible_size
    iw, ih = pipe.ir_size
    rng = np.random.default_rng(0)
    vis = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    ir = rng.integers(0, 256, (ih, iw), dtype=np.uint8)
    flick = Flicker(0.5, 0.5)
    shown = frame_composer("visible", pipe, flick, fps=30.0, size=(w, h))(0, vis, ir)
    np.testing.assert_array_equal(shown, vis)
    shown_ir = frame_composer("ir", pipe, flick, fps=30.0, size=(w, h))(0, vis, ir)
    aligned = pipe.aligned_ir(ir)
    for c in range(3):
        np.testing.assert_array_equal(shown_ir[:, :, c], aligned)


def test_a_second_combined_level_with_its_own_fusion_settings_needs_only_the_protocol(tmp_path):
    from study.composer import combined_settings

    text = PRESET_TEXT.replace('''mode = "combined"
''', '''mode = "combined"

[[displays]]
key = "combined_faint"
code = "F"
label = "Combined, faint"
colour = "#e08ad0"
mode = "combined"
fusion = { alpha = 0.25, flicker_off_s = 0.0 }
''', 1)
    text = text.replace("study_videos = 8", "study_videos = 6").replace('''table = [
    ["SH", "SL", "CH", "CL", "SH", "SL", "CH", "CL"],
    ["SL", "CH", "CL", "SH", "SL", "CH", "CL", "SH"],
    ["CH", "CL", "SH", "SL", "CH", "CL", "SH", "SL"],
    ["CL", "SH", "SL", "CH", "CL", "SH", "SL", "CH"],
]''', "").replace('counterbalancing = "table"', 'counterbalancing = "williams"').replace(
        'display_order = ["combined", "side_by_side"]', 'display_order = ["combined", "combined_faint", "side_by_side"]')
    p = _parse(text)
    level = p.display("combined_faint")
    assert level.mode == "combined" and dict(level.fusion) == {"alpha": 0.25, "flicker_off_s": 0.0}

    class _Set:
        def fusion_settings(self):
            from stimuli.fusion import THESIS_FUSION
            return THESIS_FUSION

    s = combined_settings(_Set(), level_fusion=level.fusion)
    assert s.alpha == 0.25 and s.flicker_off_s == 0.0 and s.threshold == 150
    # a command-line override still wins over the level's
    assert combined_settings(_Set(), level_fusion=level.fusion, alpha=0.75).alpha == 0.75


# ---------------------------------------------------------------------- the analysis reads the design from the sessions

def test_sessions_of_two_protocols_are_refused_naming_both(tmp_path):
    from analysis.scoring import score_study
    from tests.helpers.sessions import make_session, make_set

    set_root = make_set(tmp_path / "set")
    sessions = tmp_path / "sessions"
    make_session(sessions, set_root, 0)
    other = make_session(sessions, set_root, 1)
    text = PRESET_TEXT.replace('name = "thesis2009"', 'name = "thesis-copy"')
    sched = json.loads((other / "schedule.json").read_text())
    sched["protocol"] = {"name": "thesis-copy", "sha256": hashlib.sha256(text.encode()).hexdigest(), "text": text}
    (other / "schedule.json").write_text(json.dumps(sched))
    with pytest.raises(InputError, match=r"sessions of 2 different protocols in one analysis: thesis2009 "
                                         rf"\(sha256 {read_protocol().sha256[:12]}...\): runs 0; thesis-copy "
                                         r"\(sha256 [0-9a-f]{12}...\): runs 1"):
        score_study(sessions, load_set(set_root))


def test_an_unknown_task_is_an_error_naming_it_never_dropped():
    from analysis.scoring import miscounted_tones

    assert miscounted_tones("two_tone", presented_high=5, presented_low=3, reported_high=4, reported_low=4) == 2
    assert miscounted_tones("one_tone", presented_high=5, presented_low=3, reported_high=4, reported_low=9) == 1
    with pytest.raises(InputError, match="task 'three_tone' is not a level of protocol 'thesis2009'"):
        miscounted_tones("three_tone", presented_high=5, presented_low=3, reported_high=4, reported_low=4)


# ---------------------------------------------------------------------- status and --next

def _runs(sessions: Path, statuses: dict[int, str]) -> None:
    for run, status in statuses.items():
        folder = sessions / S.session_dir_name(run)
        folder.mkdir(parents=True)
        (folder / "session.json").write_text(json.dumps({"format": S.SESSION_FORMAT, "run": run, "status": status}))


def test_status_names_the_short_rows_and_next_fills_the_lowest_one(tmp_path):
    from study.status import next_run, study_status

    protocol = read_protocol()
    # rows 0-3 of Table 3.1: run 2 (row 2) aborted, run 5 (row 1) still running
    _runs(tmp_path, {0: "completed", 1: "completed", 2: "aborted", 3: "completed", 4: "completed",
                     5: "running"})
    st = study_status(tmp_path, protocol)
    assert [c["completed"] for c in st.per_row] == [2, 1, 0, 1]
    assert st.short_rows == (1, 2, 3)
    assert [c["aborted"] for c in st.per_row] == [0, 0, 1, 0]
    # rows held (completed + in progress): 2, 2, 0, 1 -> row 2, lowest unused run with run % 4 == 2 is 6
    assert next_run(st) == 6
    _runs(tmp_path, {6: "completed"})
    assert next_run(study_status(tmp_path, protocol)) == 7  # rows held 2, 2, 1, 1 -> row 2 or 3: run 7 (row 3)


def test_next_on_an_empty_study_is_run_zero(tmp_path):
    from study.status import next_run, study_status

    assert next_run(study_status(tmp_path / "none", read_protocol(), missing_ok=True)) == 0


# ---------------------------------------------------------------------- the commands

def test_protocol_init_check_and_show_on_the_command_line(tmp_path, capsys):
    from wisar.cli import main

    out = tmp_path / "mine.toml"
    assert main(["protocol", "init", str(out), "--from", "thesis2009"]) == 0
    assert out.read_text(encoding="utf-8") == PRESET_TEXT
    assert main(["protocol", "init", str(out)]) == 2
    assert "already exists" in capsys.readouterr().err
    assert main(["protocol", "check", str(out)]) == 0
    text = capsys.readouterr().out
    assert "block size 4 runs" in text and "\nbalanced" in text
    assert "0      2   2   2   2" in text  # row 0 sees each of SH SL CH CL twice
    assert main(["protocol", "show", str(FUTURE)]) == 0
    shown = capsys.readouterr().out
    assert "V  visible" in shown and "post-video question effort (0-4)" in shown
    unbalanced = tmp_path / "unbalanced.toml"
    unbalanced.write_text(BAD["unbalanced"][0], encoding="utf-8")
    assert main(["protocol", "check", str(unbalanced)]) == 2
    assert "design.table: unbalanced" in capsys.readouterr().err
    assert main(["protocol", "check", str(unbalanced), "--allow-unbalanced"]) == 0
    assert "UNBALANCED:\n  row 0" in capsys.readouterr().out


# ---------------------------------------------------------------------- the thesis preset: the simulation and analysis unchanged

@pytest.mark.slow
def test_a_fixed_simulated_study_has_the_ls_means_of_the_code_before_protocols():
    # fast_lsmeans.csv / power_per_rep.csv were written by commit f917ad9 (protocol_golden/fast_lsmeans.py)
    import importlib.util

    import pandas as pd

    spec = importlib.util.spec_from_file_location("fast_lsmeans", GOLDEN / "fast_lsmeans.py")
    golden = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(golden)
    got = golden.fast_study_lsmeans()
    want = pd.read_csv(GOLDEN / "fast_lsmeans.csv", keep_default_na=False, na_values=[""])
    got = pd.read_csv(io.StringIO(got.to_csv(index=False)), keep_default_na=False, na_values=[""])
    pd.testing.assert_frame_equal(got, want, check_exact=True)
    per_rep = pd.read_csv(io.StringIO(golden.power_per_rep().to_csv(index=False)))
    pd.testing.assert_frame_equal(per_rep, pd.read_csv(GOLDEN / "power_per_rep.csv"), check_exact=True)


# ---------------------------------------------------------------------- the runner follows the protocol

VISIBLE_IR = '''
format = "wisar-protocol/1"
name = "visible-vs-ir"

[[displays]]
key = "visible_only"
code = "V"
label = "Visible"
colour = "#4d8b31"
mode = "visible"

[[displays]]
key = "ir_only"
code = "I"
label = "Infrared – 赤外線"
colour = "#884400"
mode = "ir"

[[tasks]]
key = "two_tone"
code = "H"
label = "Two Tone"
pitches = ["high", "low"]

[[tasks]]
key = "silent"
code = "N"
label = "No Tones"
pitches = []

[design]
study_videos = 8
counterbalancing = "williams"

[training]
repeat_offer = false

[[questions]]
key = "effort"
text = "How much effort did this video take? (0 = none, 4 = very much)"
max = 4
'''


@pytest.mark.slow
def test_a_session_of_another_protocol_shows_its_modes_and_asks_its_questions(short_synth_set, tmp_path):
    from study.agents import OracleAgent
    from study.session import SessionConfig, run_session
    from tests.helpers.files import header, rows

    path = tmp_path / "visible_ir.toml"
    path.write_text(VISIBLE_IR, encoding="utf-8")
    folder = run_session(SessionConfig(run=3, set_path=short_synth_set, sessions_dir=tmp_path / "s", audio="none",
                                       clock="virtual", window_size=(320, 240), protocol=str(path)),
                         agent=OracleAgent())
    session = json.loads((folder / "session.json").read_text())
    assert session["status"] == "completed" and session["csv_version"] == S.CSV_VERSION_NO_FACTORS == 2
    assert session["protocol"]["text"] == VISIBLE_IR
    assert session["protocol"]["sha256"] == hashlib.sha256(VISIBLE_IR.encode()).hexdigest()
    sched = json.loads((folder / "schedule.json").read_text())
    assert sched["protocol"] == session["protocol"] and sched["table_row"] == 3 % 4
    assert header(folder / "responses.csv")[-2:] == ["effort", "t_s"]
    responses = rows(folder / "responses.csv")
    study = [r for r in responses if r["phase"] == "study"]
    assert len(study) == 8 and all(r["effort"] == "0" for r in responses)
    assert collections.Counter((r["display"], r["task"]) for r in study) == {
        ("visible_only", "two_tone"): 2, ("visible_only", "silent"): 2, ("ir_only", "two_tone"): 2,
        ("ir_only", "silent"): 2}
    silent = [r for r in study if r["task"] == "silent"]
    assert all(r["high_tones_reported"] == r["tone_confidence"] == "" for r in silent)
    assert all(not t["tones"] for t in sched["trials"] if t["task"] == "silent")
    screens = [e["detail"] for e in rows(folder / "events.csv") if e["event"] == "screen"]
    assert "video_visible_only" in screens and "video_ir_only" in screens
    assert "training:repeat" not in screens  # training.repeat_offer = false
    assert "post_video:effort" in screens and "post_video:tone_confidence" in screens


def test_status_on_the_command_line_names_short_rows_and_the_next_run(tmp_path, capsys):
    from wisar.cli import main

    _runs(tmp_path, {0: "completed", 1: "aborted", 2: "completed", 3: "completed"})
    assert main(["status", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "1     1    aborted" in out
    assert "short rows (fewer completed runs than the fullest): 1" in out
    assert "next run restoring balance: 5 (wisar run --next)" in out
    # a schedule from before protocols was made with the thesis' design: not this study's
    (tmp_path / "run-0000" / "schedule.json").write_text(json.dumps({"format": "wisar-schedule/1", "run": 0}))
    assert main(["status", str(tmp_path), "--protocol", str(FUTURE)]) == 2
    assert "run 0 follows protocol 'thesis2009'" in capsys.readouterr().err


# ---------------------------------------------------------------------- the simulation: parameters per level, any block size


def test_a_level_without_participant_parameters_is_refused_by_name(tmp_path):
    from wisar.simulation.params import check_levels, load_params

    future = read_protocol(FUTURE)
    with pytest.raises(InputError, match=r"no parameters for display level 'visible'; add a \[levels.display.visible\]"):
        check_levels(load_params(), future)
    good = tmp_path / "visible.toml"
    good.write_text(VISIBLE_PARAMS)
    params = load_params(good)
    check_levels(params, future)
    assert params.display_level("visible").shift("ir") == -2.5
    # the thesis' levels keep the values of the parameters' named keys
    assert params.display_level("side_by_side").false_alarms_per_min == params.false_alarms.per_min_side_by_side
    assert params.task_level("two_tone").tone_error_prob == params.tones.error_prob_two_tone
    bad = tmp_path / "bad.toml"
    bad.write_text(VISIBLE_PARAMS.replace("reaction_factor = 1.0\n", ""))
    with pytest.raises(InputError, match=r"'levels.display.visible' lacks 'reaction_factor'"):
        load_params(bad)
    bad.write_text(VISIBLE_PARAMS.replace("{ two_tone = 1.4, one_tone = 1.6 }", "{ two_tone = 1.4 }"))
    with pytest.raises(InputError, match="display level 'visible' has no tone_confidence_base for task 'one_tone'"):
        check_levels(load_params(bad), future)


def test_study_sizes_are_multiples_of_the_protocols_block_size():
    from wisar.simulation.power import parse_study_sizes

    assert parse_study_sizes("6-24", block_size=6) == [6, 12, 18, 24]
    with pytest.raises(InputError, match="8 is not a multiple of 6 \\(the protocol's block size\\)"):
        parse_study_sizes("8", block_size=6)
    assert parse_study_sizes("8-16") == [8, 12, 16]  # the thesis' block of 4


def test_the_power_curve_plans_a_three_display_study(tmp_path):
    from wisar.simulation.params import load_params
    from wisar.simulation.power import power_curve

    good = tmp_path / "visible.toml"
    good.write_text(VISIBLE_PARAMS)
    curve = power_curve([6], reps=4, params=load_params(good), duration_s=10.0, jobs=1, show_progress=False,
                        protocol=read_protocol(FUTURE))
    assert set(curve.table["response"]) == {"false_positives", "miscounted_tones"}
    assert curve.settings["protocol"] == "future-work-3x2"
    assert curve.table["tested"].min() > 0 and curve.table["power"].between(0, 1).all()


# ---------------------------------------------------------------------- a set names its protocol

def test_a_set_that_names_its_protocol_is_scheduled_with_it_without_protocol_options(tmp_path):
    root = _set(tmp_path / "set", 12)
    shutil.copy(FUTURE, root / "protocol.toml")
    manifest = json.loads((root / "manifest.json").read_text())
    (root / "manifest.json").write_text(json.dumps(dict(manifest, protocol="protocol.toml")))
    stim = load_set(root)
    assert read_protocol(stimulus_set=stim).name == "future-work-3x2"
    assert make_schedule(0, stim, protocol=read_protocol(stimulus_set=stim))["protocol"]["name"] == "future-work-3x2"
    assert read_protocol(FUTURE, stimulus_set=stim).name == "future-work-3x2"  # the same protocol given: fine
    with pytest.raises(InputError, match="names another protocol \\('future-work-3x2'"):
        read_protocol("thesis2009", stimulus_set=stim)
    (root / "manifest.json").write_text(json.dumps(dict(manifest, protocol="../outside.toml")))
    with pytest.raises(InputError, match="field 'protocol'"):
        load_set(root)
    (root / "manifest.json").write_text(json.dumps(dict(manifest, protocol="thesis2009")))
    assert load_set(root).protocol == "thesis2009"
