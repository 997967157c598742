"""The protocol's screens, target kinds and keys (wisar_common.formats.protocol_screens): the preset keeps
today's texts and keys, a protocol with other words and keys changes what the participant reads and
presses end to end (instructions, confirmation, session CSV, scoring), other languages render, bad
screens, items and keys are refused with one line naming the field."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time

import pytest

from stimuli.fusion.modes import COMPOSE_MODES, read_protocol
from study import forms
from study.agent_api import FormAnswer
from wisar_common.errors import InputError
from wisar_common.formats.protocol import PRESETS, parse_protocol
from tests.helpers.files import rows

PRESET_TEXT = PRESETS["thesis2009"].read_text(encoding="utf-8")
CONSENT_TEXT = "Einverständniserklärung: Ich habe alles gelesen – café, naïve, 同意书 漢字 かな 한글."


def _edit(*pairs, text=PRESET_TEXT):
    for old, new in pairs:
        assert old in text, old
        text = text.replace(old, new, 1)
    return text


def _parse(text):
    return parse_protocol(text, source="p.toml", modes=COMPOSE_MODES)


#: Other words and keys for both kinds, a consent in German and Chinese, and a Likert and a number item.
CUSTOM = _edit(
    ('name = "Person"\nexample = "a person"\nkeys = ["z"]\nconfirmation = "Person marked"',
     'name = "Persona"\nexample = "una persona"\nkeys = ["m"]\nconfirmation = "Persona marcada"'),
    ('name = "Red Circle"\nexample = "a red circle"\nkeys = ["x", "/"]\nconfirmation = "Red circle marked"',
     'name = "Círculo rojo"\nexample = "un círculo rojo"\nkeys = ["k", "."]\nconfirmation = "Círculo marcado 已标记"'),
    ('abort = "ctrl+shift+q"', 'abort = "alt+shift+e"'),
    ('text = "Before you start the user study, you need to fill out the Consent Form. The Consent Form informs you '
     'of possible hazards due to participating in the user study. If you have read and signed it and agree to take '
     'part, choose \\"I agree\\". If not, please tell the experimenter."', f'text = "{CONSENT_TEXT}"'),
    ('agree = "I agree"', 'agree = "Ich stimme zu / 我同意"'),
    ('[[screens.followup.items]]\nkey = "1"',
     '[[screens.followup.items]]\nkey = "effort"\ntype = "likert"\ntext = "Wie anstrengend war die Suche?"\n'
     'points = 5\nanchors = ["gar nicht", "sehr"]\ntable = "effort"\ntable_title = "Effort (Likert 1-5)"\n\n'
     '[[screens.followup.items]]\nkey = "age"\ntype = "number"\ntext = "Your age in years?"\nmin = 18\nmax = 99\n\n'
     '[[screens.followup.items]]\nkey = "1"'))


# ---------------------------------------------------------------------- the preset is today's behaviour

def test_the_preset_keys_words_and_confirmations_are_the_thesis_appendix_a():
    t = read_protocol().targets
    assert t.kind_of_key == {"z": "person", "x": "circle", "/": "circle"}
    assert t.confirmations == {"z": "Person marked", "x": "Red circle marked", "/": "Red circle marked"}
    assert t.abort_keys == ("ctrl+shift+q", "quit")
    s = read_protocol().screens
    assert s.reminder == "Press 'z' when you see a Person, 'x' or '/' when you see a Red Circle."
    assert ("This marking is done by pressing the 'z' key when you see a Person or pressing the 'x' or '/' key "
            "(whichever is easiest to remember) when you see a Red Circle.") in s.instruction_pages[1][0]
    assert [q.form for q in s.questionnaires] == ["pre_training", "followup"]
    assert [len(q.items) for q in s.questionnaires] == [6, 5]


def test_a_protocol_without_screens_or_targets_gets_the_presets():
    a = read_protocol()
    cut = PRESET_TEXT[:PRESET_TEXT.index("# ---------------------------------------------------------------- target kinds")]
    b = _parse(cut)
    assert b.screens == a.screens and b.targets == a.targets


# ---------------------------------------------------------------------- other words, keys, types, languages

def test_the_texts_name_the_protocol_s_own_words_and_keys():
    p = _parse(CUSTOM)
    page = p.screens.instruction_pages[1][0]
    assert "pressing the 'm' key when you see a Persona or pressing the 'k' or '.' key" in page
    assert p.screens.reminder == "Press 'm' when you see a Persona, 'k' or '.' when you see a Círculo rojo."
    assert p.targets.kind_of_key == {"m": "person", "k": "circle", ".": "circle"}
    assert p.targets.abort == "alt+shift+e"


def test_a_likert_item_logs_the_point_number_and_a_number_item_its_range():
    p = _parse(CUSTOM)
    items = {i.item: i for i in forms.questionnaire_items(p.screens, "followup")}
    likert, age = items["effort"], items["age"]
    assert likert.options == ("gar nicht", "2", "3", "4", "sehr") and likert.values == ("1", "2", "3", "4", "5")
    form = forms.question_form(likert, p.screens)
    for k in forms.keys_for_choice(likert, FormAnswer("4")):
        form.handle(k)
    assert form.done and form.answer == FormAnswer("4")
    num = forms.question_form(age, p.screens)
    for c in "17\r":
        num.handle(forms.KeyInput("return" if c == "\r" else c, c))
    assert not num.done and "from 18 to 99" in num.view().message  # below the range: refused, says the range
    for k in [forms.KeyInput("backspace")] + forms.keys_for_number(18)[-2:]:
        num.handle(k)
    assert num.done and num.answer == FormAnswer("18")


def test_an_accented_and_cjk_consent_from_a_protocol_is_drawn_with_its_glyphs(tmp_path):
    import pygame

    from study.display import Display, has_glyphs

    p = _parse(CUSTOM)
    view = forms.question_form(forms.consent_item(p.screens), p.screens).view()
    assert view.paragraphs == (CONSENT_TEXT,) and view.options == ("Ich stimme zu / 我同意",)
    # the same text with each CJK character replaced by one no font has (the missing-glyph box)
    boxes = _parse(CUSTOM.replace("同意书 漢字 かな 한글", "\U0010FFFD" * 3 + " " + "\U0010FFFD" * 2 + " "
                                  + "\U0010FFFD" * 2 + " " + "\U0010FFFD" * 2))
    d = Display(size=(1280, 720), screenshots_dir=tmp_path / "shots")
    try:
        if d.font_path is None:
            pytest.skip("no font with CJK glyphs on this machine (apt-get install fonts-noto-cjk)")
        assert has_glyphs(d._font(30), "同意书漢字かな한글äéï–")
        d.draw_form(view)
        drawn = pygame.surfarray.array3d(d.surface).copy()
        d.draw_form(forms.question_form(forms.consent_item(boxes.screens), boxes.screens).view())
        boxed = pygame.surfarray.array3d(d.surface).copy()
    finally:
        d.close()
    assert (tmp_path / "shots" / "consent_1.png").is_file()
    # drawn with its glyphs: the CJK part of the text differs from the same layout in missing-glyph boxes
    assert (drawn != boxed).any(axis=2).sum() > 200


@pytest.fixture(scope="module")
def custom_run(short_synth_set, tmp_path_factory):
    """One oracle session on the short set with the CUSTOM protocol; the forms and frames it drew."""
    from study.agents import OracleAgent
    from study.display import Display
    from study.session import SessionConfig, run_session

    base = tmp_path_factory.mktemp("custom")
    proto = base / "custom.toml"
    proto.write_text(CUSTOM, encoding="utf-8")
    drawn, confirmations = [], []
    draw_form, draw_frame = Display.draw_form, Display.draw_frame

    def spy_form(self, view):
        drawn.append(view)
        return draw_form(self, view)

    def spy_frame(self, frame, *, confirmation=None):
        if confirmation:
            confirmations.append(confirmation)
        return draw_frame(self, frame, confirmation=confirmation)

    mp = pytest.MonkeyPatch()
    mp.setattr(Display, "draw_form", spy_form)
    mp.setattr(Display, "draw_frame", spy_frame)
    try:
        folder = run_session(SessionConfig(run=1, set_path=short_synth_set, sessions_dir=base / "sessions",
                                           audio="none", clock="virtual", window_size=(1280, 720),
                                           screenshots_dir=base / "shots", protocol=str(proto)), agent=OracleAgent())
    finally:
        mp.undo()
    return folder, drawn, confirmations


def test_a_session_shows_the_protocol_s_words_and_marks_kinds_with_its_keys(custom_run, short_synth_set):
    from analysis.scoring import score_study
    from stimuli.stimulus_set import load_set

    folder, drawn, confirmations = custom_run
    pages = {v.name: v for v in drawn}
    assert pages["consent:1"].paragraphs == (CONSENT_TEXT,)
    assert any("pressing the 'm' key when you see a Persona" in p for p in pages["instructions_2"].paragraphs)
    assert any(v.name.startswith("announce_") and v.paragraphs[-1].startswith("Press 'm' when you see a Persona")
               for v in drawn)
    assert "followup:effort" in pages and pages["followup:effort"].options[0] == "gar nicht"
    # the presses are the protocol's keys, the confirmation its text
    events = rows(folder / "events.csv")
    study_keys = {e["key"] for e in events if e["event"] == "key" and e["phase"] == "study"}
    assert study_keys and study_keys <= {"m", "k"}
    assert set(confirmations) <= {"Persona marcada", "Círculo marcado 已标记"} and len(set(confirmations)) == 2
    q = {r["item"]: r["answer"] for r in rows(folder / "questionnaire.csv") if r["form"] == "followup"}
    assert q["effort"] == "1" and q["age"] == "18"  # the oracle's first point / the range's minimum
    # the analysis maps the keys to kinds with the session's protocol and scores them against the ground truth
    sset = load_set(short_synth_set)
    res = score_study(folder.parent, sset)
    assert set(res.presses["key"]) == study_keys
    assert dict(zip(res.presses["key"], res.presses["kind"])) == {k: {"m": "person", "k": "circle"}[k]
                                                                  for k in study_keys}
    # the oracle presses each target 0.5 s after it enters view: every press is a hit, of its own kind
    assert (res.presses["outcome"] == "hit").all() and len(res.presses) == int(res.detections["hit"].sum())
    from analysis.tables import followup_tables

    effort = {t.key: t for t in followup_tables(res.questionnaire, res.protocol)}["effort"]
    assert effort.values["Response"].tolist() == ["1", "2", "3", "4", "5"] and effort.values["Count"].tolist()[0] == 1


def test_the_model_participant_presses_the_protocol_s_keys_and_answers_every_item_type(short_synth_set, tmp_path):
    from study.session import SessionConfig, run_session
    from wisar.simulation.agent import make_model_agent

    proto = tmp_path / "custom.toml"
    proto.write_text(CUSTOM, encoding="utf-8")
    folder = run_session(SessionConfig(run=3, set_path=short_synth_set, sessions_dir=tmp_path / "s", audio="none",
                                       clock="virtual", protocol=str(proto)), agent=make_model_agent(run=3, seed=1),
                         draw_videos=False)  # undrawn: the same files (tests/test_frame_cache.py)
    keys = {e["key"] for e in rows(folder / "events.csv") if e["event"] == "key"}
    assert keys and keys <= {"m", "k", "."}
    q = {r["item"]: r["answer"] for r in rows(folder / "questionnaire.csv") if r["form"] == "followup"}
    assert q["effort"] in {"1", "2", "3", "4", "5"} and 18 <= int(q["age"]) <= 99
    consent = [r["answer"] for r in rows(folder / "questionnaire.csv") if r["form"] == "consent"]
    assert consent == ["Ich stimme zu / 我同意"]


ONLY_PERSONS = _edit(
    ('[[targets]]\nkind = "circle"\nname = "Red Circle"\nexample = "a red circle"\nkeys = ["x", "/"]\n'
     'confirmation = "Red circle marked"\n', ''),
    ("{circle.keys}", "'x'"), ("{circle.name}", "Red Circle"), ("{circle.keys}", "'x'"), ("{circle.name}", "Red Circle"))


def test_a_set_with_a_kind_the_protocol_cannot_mark_is_refused_by_check_and_run(short_synth_set, tmp_path):
    from stimuli.check import check_set
    from study.session import SessionConfig, run_session

    p = _parse(ONLY_PERSONS)
    assert p.targets.kind_names == ("person",)
    problems = [str(x) for x in check_set(short_synth_set, protocol=p)]
    assert problems and all("kind 'circle'" in x and "gives no keys" in x for x in problems)
    proto = tmp_path / "persons.toml"
    proto.write_text(ONLY_PERSONS, encoding="utf-8")
    with pytest.raises(InputError, match="kind 'circle'"):
        run_session(SessionConfig(run=1, set_path=short_synth_set, sessions_dir=tmp_path / "s", audio="none",
                                  clock="virtual", protocol=str(proto)))
    assert not (tmp_path / "s" / "run-0001").exists()
    cli = subprocess.run(["wisar", "protocol", "check", str(proto), "--set", str(short_synth_set)],
                         capture_output=True, text=True, timeout=300)
    assert cli.returncode == 2 and "kind 'circle'" in cli.stderr and len(cli.stderr.strip().splitlines()) == 1
    # a kind the protocol has and the set lacks is harmless (nothing of it to find)
    extra = _edit(('[keys]', '[[targets]]\nkind = "vehicle"\nname = "Car"\nexample = "a car"\nkeys = ["c"]\n'
                   'confirmation = "Car marked"\n\n[keys]'))
    assert check_set(short_synth_set, protocol=_parse(extra)) == []


# ---------------------------------------------------------------------- bad screens, items and keys

BAD = {
    "missing consent text": (_edit(('text = "Before you start the user study', 'title2 = "Before you start the user study'),
                                   ('[screens.consent]\ntitle = "Consent"', '[screens.consent]\ntitle = "Consent"'))
                             .replace('title2 = ', '# '), "screens.consent.text: missing; expected a text"),
    "empty instruction page": (_edit(('pages = [\n    [\n', 'pages = [\n    [],\n    [\n')),
                               "screens.instructions.pages[0]: expected a non-empty list of paragraphs"),
    "a whole screen missing": (_edit(('[screens.thanks]', '[ignored.thanks]')).replace('[ignored.thanks]\ntitle = "Thank you"\ntext = [\n    "Thank you for your participation in this study.",\n    "Please let the experimenter know that you have finished.",\n]\nhint = "The experimenter closes this window with the space bar."', ''),
                               "screens.thanks: missing; expected a [screens.thanks] table"),
    "duplicate item key": (_edit(('key = "3"\ntype = "choice"', 'key = "2"\ntype = "choice"')),
                           "screens.pre_training.items[2].key: duplicate key '2' (also screens.pre_training.items[1])"),
    "unknown item type": (_edit(('key = "5"\ntype = "free_text"', 'key = "5"\ntype = "essay"')),
                          "screens.followup.items[4].type: unknown item type 'essay'"),
    "number range upside down": (_edit(('[[screens.followup.items]]\nkey = "1"',
                                        '[[screens.followup.items]]\nkey = "n"\ntype = "number"\ntext = "?"\nmin = 10\n'
                                        'max = 5\n\n[[screens.followup.items]]\nkey = "1"')),
                                 "screens.followup.items[0].max: expected a whole number from 11 to"),
    "likert with 12 points": (_edit(('[[screens.followup.items]]\nkey = "1"',
                                     '[[screens.followup.items]]\nkey = "l"\ntype = "likert"\ntext = "?"\npoints = 12\n'
                                     'anchors = ["a", "b"]\n\n[[screens.followup.items]]\nkey = "1"')),
                              "screens.followup.items[0].points: expected a whole number from 2 to 9"),
    "likert anchors of the wrong count": (_edit(('[[screens.followup.items]]\nkey = "1"',
                                                 '[[screens.followup.items]]\nkey = "l"\ntype = "likert"\ntext = "?"\n'
                                                 'points = 5\nanchors = ["a", "b", "c"]\n\n[[screens.followup.items]]\nkey = "1"')),
                                          "screens.followup.items[0].anchors: expected the labels of the two end points"),
    "free text of no length": (_edit(('type = "free_text"\ntext = "5. Any Comments/Concerns about this research (please explain)?"\nmax_chars = 2000',
                                      'type = "free_text"\ntext = "5. Any Comments/Concerns about this research (please explain)?"\nmax_chars = 0')),
                               "screens.followup.items[4].max_chars: expected a whole number from 1"),
    "text option not an option": (_edit(('text_option = "Yes, Explain"', 'text_option = "Yes, explain"')),
                                  "screens.pre_training.items[0].text_option: expected one of the options"),
    "choice without options": (_edit(('options = [\n    "Yes",\n    "No",\n]', 'options = []')),
                               "screens.followup.items[0].options: expected a non-empty list of options"),
    "unknown placeholder": (_edit(("{person.keys} key when", "{persons.keys} key when")),
                            "screens.instructions.pages[1][0]: unknown placeholder {persons.keys}"),
    "post-video question twice for a task": (_edit(('key = "tone_confidence"', 'key = "high_tones_reported"')),
                                             "screens.post_video.questions[5].key: duplicate key 'high_tones_reported' "
                                             "for task"),
    "post-video question on a column that is no answer": (_edit(('key = "missed_reported"', 'key = "timing_ok"')),
                                                          "screens.post_video.questions[0].key: expected one of "
                                                          "responses.csv's answer columns"),
    "post-video question with a range of 0": (_edit(('max = 99', 'max = 0')),
                                              "screens.post_video.questions[0].max: expected a whole number from 1 to 999"),
    "post-video unknown task": (_edit(('tones = [1, 2]', 'tones = [1, 2]\ntasks = ["three_tone"]')),
                                "screens.post_video.questions[5].tasks: unknown task level 'three_tone'"),
    "key for two kinds": (_edit(('keys = ["x", "/"]', 'keys = ["x", "z"]')),
                          "targets[1].keys[1]: key 'z' marks two kinds: 'circle' and 'person'"),
    "key in the abort chord": (_edit(('keys = ["z"]', 'keys = ["q"]')),
                               "targets[0].keys[0]: key 'q' is part of the abort chord"),
    "abort without a modifier": (_edit(('abort = "ctrl+shift+q"', 'abort = "q"')),
                                 "keys.abort: expected a chord that starts with ctrl or alt"),
    "upper-case key": (_edit(('keys = ["z"]', 'keys = ["Z"]')), "targets[0].keys[0]: expected one lower-case character"),
    "duplicate kind": (_edit(('kind = "circle"', 'kind = "person"')), "targets[1].kind: duplicate kind 'person'"),
    "target without a confirmation": (_edit(('confirmation = "Person marked"\n', '')),
                                      "targets[0].confirmation: missing; expected a text"),
    "unknown screen": (_edit(('[screens.thanks]', '[screens.goodbye]\ntitle = "Bye"\n\n[screens.thanks]')),
                       "screens.goodbye: unknown field"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_screens_targets_and_keys_are_refused_with_one_line_naming_the_field(case):
    text, expected = BAD[case]
    with pytest.raises(InputError) as info:
        _parse(text)
    message = str(info.value)
    assert message.startswith("p.toml: ") and expected in message and "\n" not in message, message


# ---------------------------------------------------------------------- a real X11 window

_WINDOW_CHILD = r"""
import json, sys
from stimuli.fusion.modes import read_protocol
from study.clock import RealClock
from study.display import Display
from study.presentation import play_video
from study.ptb_keyboard import open_keyboard
from study.rig_check import PatternFrames

p = read_protocol(sys.argv[1])
display = Display(size=(1280, 720), screenshots_dir=sys.argv[2])
clock = RealClock()
source = open_keyboard("sdl", display, clock)
log = []
play_video(display=display, clock=clock, keys=source, frames=PatternFrames(display.size, n_frames=150), fps=30.0,
           n_frames=150, log=log.append, on_start=lambda t: print("started", flush=True),
           confirmations=p.targets.confirmations, marking_keys=p.targets.marking_keys,
           abort_keys=p.targets.abort_keys, screenshot_name="video")
display.close()
print(json.dumps([[r["event"], r.get("key")] for r in log if r["event"] in ("key", "key_other")]), flush=True)
"""


@pytest.mark.slow
@pytest.mark.skipif(not (shutil.which("Xvfb") and shutil.which("xdotool")), reason="needs Xvfb and xdotool")
def test_in_a_real_window_the_protocol_s_key_marks_and_shows_its_confirmation(tmp_path):
    import cv2

    from tests.helpers.xvfb import xvfb_display

    proto = tmp_path / "custom.toml"
    proto.write_text(CUSTOM, encoding="utf-8")
    with xvfb_display("1280x720") as name:
        env = dict(os.environ, DISPLAY=name, SDL_VIDEODRIVER="x11", SDL_AUDIODRIVER="dummy")
        child = subprocess.Popen([sys.executable, "-c", _WINDOW_CHILD, str(proto), str(tmp_path / "shots")], env=env,
                                 stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            assert child.stdout.readline().startswith("started"), child.stderr.read()
            time.sleep(0.5)
            for key in ("m", "z"):  # the protocol's person key, then the thesis' (not a marking key here)
                subprocess.run(["xdotool", "key", key], env=env, check=True, timeout=30)
                time.sleep(0.6)
            out, err = child.communicate(timeout=60)
        finally:
            if child.poll() is None:
                child.kill()
                child.wait(timeout=10)
    assert json.loads(out.strip().splitlines()[-1]) == [["key", "m"], ["key_other", "z"]], err
    shot = cv2.imread(str(tmp_path / "shots" / "video_confirmation.png"))
    band = shot[600:, :, :]  # the confirmation band under the video: white text on black
    assert shot is not None and ((band > 200).all(axis=2)).sum() > 300
