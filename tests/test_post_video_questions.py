"""One list of post-video questions: ``[screens.post_video]`` declares every question after a video, the
thesis' (which fill responses.csv's own answer columns) and a protocol's own (each a new column before
``t_s``, in the list's order), restricted to tasks or numbers of pitches alike; the runner asks them in one
loop. ``[[questions]]``, the form before one list, is read as questions appended to it (protocol copies in
older sessions have it): such a session is read, resumed, scored and counted by ``wisar status``.
The preset's responses.csv columns are those of the code before."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from stimuli.fusion.modes import COMPOSE_MODES, read_protocol
from wisar_common.errors import InputError
from wisar_common.formats import session as S
from wisar_common.formats.protocol import PRESETS, parse_protocol
from wisar_common.formats.schedule import load_schedule, schedule_protocol
from tests.helpers.files import header, rows

GOLDEN = Path(__file__).parent / "data" / "protocol_golden"
#: A session written by commit 2b73d8f (csv_version 2, before one list) with the preset + the [[questions]]
#: below: `wisar run --run 1 --agent oracle --clock virtual --audio none --protocol older.toml` on the short
#: synthetic set (tests/helpers/synth.py); its protocol copy has [[questions]] and no [screens.forms].
OLDER_SESSION = GOLDEN / "session_csv2_questions"
PRESET_TEXT = PRESETS["thesis2009"].read_text(encoding="utf-8")
EFFORT = ('[[questions]]\nkey = "effort"\ntext = "How much effort did this video take? (0 = none, 4 = very much)"\n'
          'max = 4\n')
#: The same question in the one list, and a second new column asked only after a two-pitch task.
ONE_LIST = PRESET_TEXT.replace(
    '\n[screens.thanks]',
    '\n[[screens.post_video.questions]]\nkey = "effort"\ntext = "How much effort did this video take? '
    '(0 = none, 4 = very much)"\nmax = 4\n\n[[screens.post_video.questions]]\nkey = "pitch_sure"\n'
    'text = "Wie sicher waren Sie, die Töne unterschieden zu haben? (0-9)"\nmax = 9\ntones = [2]\n\n[screens.thanks]', 1)


def _parse(text):
    return parse_protocol(text, source="p.toml", modes=COMPOSE_MODES)


def test_the_preset_s_questions_are_one_list_and_its_responses_columns_those_of_the_code_before():
    p = read_protocol()
    assert p.questions == () and p.screens.post_video_columns == ()
    assert S.responses_format(p.screens.post_video_columns) is S.RESPONSES_CSV
    # the header of responses.csv before one list (commit 2b73d8f wrote the older session's, plus its effort)
    older = header(OLDER_SESSION / "responses.csv")
    assert list(S.RESPONSES_CSV.columns) == [c for c in older if c != "effort"]
    two = [q.key for q in p.screens.post_video_for("two_tone", 2)]
    one = [q.key for q in p.screens.post_video_for("one_tone", 1)]
    assert two == ["missed_reported", "marked_all_confidence", "high_tones_reported", "low_tones_reported",
                   "tone_confidence"]
    assert one == ["missed_reported", "marked_all_confidence", "high_tones_reported", "tone_confidence"]


def test_a_new_column_in_the_one_list_is_a_responses_column_in_the_list_s_order():
    p = _parse(ONE_LIST)
    assert p.screens.post_video_columns == ("effort", "pitch_sure")
    assert [(q.key, q.max) for q in p.questions] == [("effort", 4), ("pitch_sure", 9)]
    fmt = S.responses_format(p.screens.post_video_columns)
    assert fmt.columns[-3:] == ("effort", "pitch_sure", "t_s") and {"effort", "pitch_sure"} <= set(fmt.numeric)
    assert [q.key for q in p.screens.post_video_for("one_tone", 1)][-1] == "effort"
    assert [q.key for q in p.screens.post_video_for("two_tone", 2)][-2:] == ["effort", "pitch_sure"]


def test_the_older_questions_table_is_the_same_list_as_the_question_in_the_screens():
    older = _parse(PRESET_TEXT + "\n" + EFFORT)
    one = _parse(PRESET_TEXT.replace(
        '\n[screens.thanks]', '\n[[screens.post_video.questions]]\n' + EFFORT.split("\n", 1)[1] + '\n[screens.thanks]', 1))
    assert older.screens.post_video == one.screens.post_video and older.questions == one.questions
    # without [screens]: the preset's list, then the file's question
    cut = PRESET_TEXT[:PRESET_TEXT.index("# ---------------------------------------------------------------- target kinds")]
    short = _parse(cut + "\n" + EFFORT)
    assert short.screens.post_video == older.screens.post_video


BAD = {
    "a key in both forms": (ONE_LIST + "\n" + EFFORT,
                            "questions[0].key: duplicate key 'effort' for task 'two_tone' (also "
                            "screens.post_video.questions[6])"),
    "an older question on a built-in column": (PRESET_TEXT + '\n[[questions]]\nkey = "tone_confidence"\ntext = "?"\n'
                                               'max = 4\n', "questions[0].key: expected a new column name"),
    "a key that is no column name": (ONE_LIST.replace('key = "pitch_sure"', 'key = "pitch sure"'),
                                     "screens.post_video.questions[7].key: expected one of responses.csv's answer "
                                     "columns"),
    "an older question with a field of the one list": (PRESET_TEXT + "\n" + EFFORT + "tones = [2]\n",
                                                       "questions[0].tones: unknown field"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_post_video_questions_are_refused_naming_the_field(case):
    text, expected = BAD[case]
    with pytest.raises(InputError) as info:
        _parse(text)
    assert f"p.toml: {expected}" in str(info.value) and "\n" not in str(info.value), str(info.value)


@pytest.mark.slow
def test_a_session_asks_the_one_list_and_leaves_a_column_empty_where_it_is_not_asked(short_synth_set, tmp_path):
    from study.agents import OracleAgent
    from study.session import SessionConfig, run_session

    proto = tmp_path / "one.toml"
    proto.write_text(ONE_LIST, encoding="utf-8")
    folder = run_session(SessionConfig(run=2, set_path=short_synth_set, sessions_dir=tmp_path / "s", audio="none",
                                       clock="virtual", window_size=(320, 240), protocol=str(proto)),
                         agent=OracleAgent(), draw_videos=False)  # undrawn: the same files (tests/test_frame_cache.py)
    assert header(folder / "responses.csv")[-3:] == ["effort", "pitch_sure", "t_s"]
    for r in rows(folder / "responses.csv"):
        assert r["effort"] == "0"
        assert r["pitch_sure"] == ("0" if r["task"] == "two_tone" else "")
    # asked in the list's order, after the thesis' questions, with a screen each
    asked = [e["detail"] for e in rows(folder / "events.csv") if e["event"] == "screen"
             and e["detail"].startswith("post_video:") and e["phase"] == "study"]
    first = asked[:asked.index("post_video:effort") + 1]
    assert first[-2] == "post_video:tone_confidence"
    assert json.loads((folder / "session.json").read_text())["csv_version"] == S.CSV_VERSION_NO_FACTORS == 2


@pytest.mark.slow
def test_an_older_session_with_the_questions_table_is_read_resumed_scored_and_counted(short_synth_set, tmp_path):
    from analysis.scoring import score_study
    from stimuli.stimulus_set import load_set
    from study.status import study_status

    session = S.read_session(OLDER_SESSION / "session.json")
    assert session["csv_version"] == 2 and "[[questions]]" in session["protocol"]["text"]
    assert "[screens.forms]" not in session["protocol"]["text"]
    protocol = schedule_protocol(load_schedule(OLDER_SESSION / "schedule.json"))
    assert protocol.screens.post_video_columns == ("effort",)
    table = S.read_table(OLDER_SESSION / "responses.csv", S.responses_format(protocol.screens.post_video_columns))
    assert len(table.rows) == 10 and set(table.rows["effort"]) == {0}
    assert S.ResumeState.from_folder(OLDER_SESSION, session).study_begun
    # scored with today's set: the folder's set hashes are made the fixture set's (the same synthetic set,
    # so that a change of the synthetic videos does not stop this test from reading the older files)
    sessions = tmp_path / "sessions"
    shutil.copytree(OLDER_SESSION, sessions / "run-0001")
    sset = load_set(short_synth_set)
    data = json.loads((sessions / "run-0001" / "session.json").read_text())
    data["set"].update(manifest_sha256=sset.manifest_sha256(), calibration_sha256=sset.calibration_sha256())
    (sessions / "run-0001" / "session.json").write_text(json.dumps(data))
    res = score_study(sessions, sset)
    assert res.protocol.screens.post_video_columns == ("effort",) and len(res.trials) == 8
    status = study_status(sessions, protocol)
    assert [(r.run, r.status) for r in status.runs] == [(1, "completed")]
