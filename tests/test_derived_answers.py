"""The oracle's and the simulated participant's answers follow the protocol, not the thesis' names: the tone
counts a task's pitches ask for (a one-pitch task of low tones gets its low count), and the follow-up item
whose answer another copies (``followup_4_follows_2``) only where the protocol has both items; what cannot
be derived is refused naming the field or parameter, before any screen."""

from __future__ import annotations

import collections

import pytest

from stimuli.fusion.modes import COMPOSE_MODES, read_protocol
from wisar_common.errors import InputError
from wisar_common.formats.protocol import PRESETS, parse_protocol
from tests.helpers.files import rows

PRESET_TEXT = PRESETS["thesis2009"].read_text(encoding="utf-8")


def _edit(*pairs, text=PRESET_TEXT):
    for old, new in pairs:
        assert text.count(old) == 1, old
        text = text.replace(old, new)
    return text


def _parse(text):
    return parse_protocol(text, source="p.toml", modes=COMPOSE_MODES)


#: The single-tone task plays the LOW tone, and its count question is the low-tone column.
LOW_TONE = _edit(('pitches = ["high"]', 'pitches = ["low"]'),
                 ('key = "high_tones_reported"\ntext = "How many times did you hear the tone?"',
                  'key = "low_tones_reported"\ntext = "How many times did you hear the tone?"'))
#: Appendix C without item 2 (item 4 has nothing to copy).
_ITEM_2 = PRESET_TEXT[PRESET_TEXT.index('[[screens.followup.items]]\nkey = "2"'):
                      PRESET_TEXT.index('[[screens.followup.items]]\nkey = "3"')]
NO_ITEM_2 = _edit((_ITEM_2, ""))


def _session(set_path, tmp_path, text, agent, run=1):
    from study.session import SessionConfig, run_session

    proto = tmp_path / "p.toml"
    proto.write_text(text, encoding="utf-8")
    # undrawn videos (nothing here looks at them): the same session files (tests/test_frame_cache.py)
    return run_session(SessionConfig(run=run, set_path=set_path, sessions_dir=tmp_path / "s", audio="none",
                                     clock="virtual", window_size=(320, 240), protocol=str(proto)), agent=agent,
                       draw_videos=False)


def _played(folder):
    """(phase, trial, pass) -> Counter of the tone onsets events.csv logged."""
    out = collections.defaultdict(collections.Counter)
    for e in rows(folder / "events.csv"):
        if e["event"] == "tone_onset":
            out[e["phase"], e["trial"], e["pass"]][e["detail"]] += 1
    return out


def test_a_tone_count_is_asked_only_after_a_task_that_plays_its_pitch():
    with pytest.raises(InputError) as info:
        _parse(PRESET_TEXT.replace('pitches = ["high"]', 'pitches = ["low"]', 1))
    msg = str(info.value)
    assert msg.startswith("p.toml: screens.post_video.questions[4].key: high_tones_reported counts the high tones, "
                          "but it is asked after task 'one_tone', which plays ['low']"), msg
    assert "ask low_tones_reported after that task" in msg
    # a file without [screens] gets the preset's questions: the message says so
    cut = PRESET_TEXT[:PRESET_TEXT.index("# ---------------------------------------------------------------- target kinds")]
    with pytest.raises(InputError, match=r"\(the file has no \[screens\], so these are the thesis2009 preset's"):
        _parse(cut.replace('pitches = ["high"]', 'pitches = ["low"]', 1))
    assert [q.key for q in _parse(LOW_TONE).screens.post_video_for("one_tone", 1)] == [
        "missed_reported", "marked_all_confidence", "low_tones_reported", "tone_confidence"]


@pytest.mark.slow
def test_the_oracle_counts_the_low_tones_of_a_low_one_tone_task(short_synth_set, tmp_path):
    from study.agents import OracleAgent

    folder = _session(short_synth_set, tmp_path, LOW_TONE, OracleAgent())
    played = _played(folder)
    seen = set()
    for r in rows(folder / "responses.csv"):
        counts = played[r["phase"], r["trial"], r["pass"]]
        seen.add(r["task"])
        if r["task"] == "one_tone":  # the low tone only: its count, and no high count asked
            assert set(counts) == {"low"} and r["high_tones_reported"] == ""
            assert int(r["low_tones_reported"]) == counts["low"] > 0
        else:
            assert (int(r["high_tones_reported"]), int(r["low_tones_reported"])) == (counts["high"], counts["low"])
    assert seen == {"one_tone", "two_tone"}


@pytest.mark.slow
def test_the_simulated_participant_reports_a_low_count_near_the_low_tones_played(short_synth_set, tmp_path):
    from wisar.simulation.agent import make_model_agent

    folder = _session(short_synth_set, tmp_path, LOW_TONE, make_model_agent(run=2, seed=4), run=2)
    played = _played(folder)
    one = [r for r in rows(folder / "responses.csv") if r["task"] == "one_tone"]
    assert one and all(r["high_tones_reported"] == "" for r in one)
    # counted with errors (missed, doubled), never confused for a pitch the task does not play
    diffs = [abs(int(r["low_tones_reported"]) - played[r["phase"], r["trial"], r["pass"]]["low"]) for r in one]
    assert max(diffs) <= 3 and sum(diffs) <= len(one)


def test_follow_up_item_4_copies_item_2_only_where_the_protocol_has_both():
    from wisar.simulation.model import copied_items
    from wisar.simulation.params import load_params

    params = load_params()
    assert copied_items(read_protocol().screens, params) == {"4": "2"}
    with pytest.raises(InputError) as info:
        copied_items(_parse(NO_ITEM_2).screens, params)
    assert str(info.value) == ("participant parameters: questionnaire.followup_4_follows_2 = 0.75 copies the answer "
                               "to follow-up item '2' to item '4', but the protocol's follow-up questionnaire has no "
                               "item '2'; set followup_4_follows_2 = 0 in the --params file (docs/simulation.md)")
    other = _edit(('key = "2"\ntype = "choice"\ntext = "2. Which display method do you feel was the easiest to find '
                   'objects in?"\noptions = [\n    "Side-By-Side was easiest",\n',
                   'key = "2"\ntype = "choice"\ntext = "2. Which display method do you feel was the easiest to find '
                   'objects in?"\noptions = [\n'))
    with pytest.raises(InputError, match="item '2' is a choice item of 4 options and item '4' a choice item of 5"):
        copied_items(_parse(other).screens, params)
    # nothing to copy: no item 4 with options, or the share set to 0
    free = _edit(('key = "4"\ntype = "choice"\ntext = "4. Which display method would',
                  'key = "4b"\ntype = "choice"\ntext = "4. Which display method would'))
    assert copied_items(_parse(free).screens, params) == {}
    import dataclasses

    none = dataclasses.replace(params, questionnaire=dataclasses.replace(params.questionnaire, followup_4_follows_2=0.0))
    assert copied_items(_parse(NO_ITEM_2).screens, none) == {}


@pytest.mark.slow
def test_a_simulated_session_of_a_protocol_without_item_2_is_refused_before_any_screen(short_synth_set, tmp_path):
    from wisar.simulation.agent import make_model_agent

    with pytest.raises(InputError, match="followup_4_follows_2 = 0.75 copies the answer to follow-up item '2'"):
        _session(short_synth_set, tmp_path, NO_ITEM_2, make_model_agent(run=1))
    assert not (tmp_path / "s" / "run-0001").exists()
    params = tmp_path / "params.toml"
    params.write_text("[questionnaire]\nfollowup_4_follows_2 = 0.0\n")
    folder = _session(short_synth_set, tmp_path, NO_ITEM_2, make_model_agent(run=1, params_path=params))
    items = {r["item"] for r in rows(folder / "questionnaire.csv") if r["form"] == "followup"}
    assert items == {"1", "3", "4", "5"}


@pytest.mark.slow
def test_the_preset_s_simulated_follow_up_answers_still_copy_item_2():
    # the thesis' rule, now derived from the protocol: about followup_4_follows_2 of the participants answer
    # item 4 as item 2 (the rest draw item 4's own proportions, which agree by chance some of the time)
    from study import forms
    from wisar.simulation.agent import ModelAgent
    from wisar.simulation.params import load_params

    params, screens = load_params(), read_protocol().screens
    items = {i.item: i for i in forms.questionnaire_items(screens, "followup")}
    same = 0
    for run in range(200):
        agent = ModelAgent(params, run=run, seed=3)
        agent.on_protocol(read_protocol())
        a2, a4 = agent.answer_form(items["2"]).answer, agent.answer_form(items["4"]).answer
        same += items["2"].options.index(a2) == items["4"].options.index(a4)
    p = params.questionnaire.followup_4_follows_2
    w2, w4 = params.questionnaire.proportions("followup", "2"), params.questionnaire.proportions("followup", "4")
    chance = sum(a * b for a, b in zip(w2, w4)) / (sum(w2) * sum(w4))
    expected = p + (1 - p) * chance
    assert abs(same / 200 - expected) < 4 * (expected * (1 - expected) / 200) ** 0.5
