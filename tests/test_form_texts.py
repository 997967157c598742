"""The forms' own lines (``[screens.forms]``): the hint under a form, its text box's label and why Enter was
refused are the protocol's texts. The preset keeps the English the forms had as code constants, word for
word; a German + CJK protocol shows its own lines through the real forms and a real session, drawn with
their glyphs; an empty line or a placeholder the line cannot take is refused naming the field."""

from __future__ import annotations

import re

import pytest

from stimuli.fusion.modes import COMPOSE_MODES, read_protocol
from study import forms
from study.forms import KeyInput
from wisar_common.errors import InputError
from wisar_common.formats.protocol import PRESETS, parse_protocol
from wisar_common.formats.protocol_screens import FORM_TEXT_PLACEHOLDERS

PRESET_TEXT = PRESETS["thesis2009"].read_text(encoding="utf-8")

#: German lines with CJK words, one per field, each with the placeholders its field takes.
GERMAN = {
    "page_title": "{title} (Seite {n} von {count}) 页",
    "continue_hint": "Weiter mit der Leertaste. 继续",
    "back_hint": "Rücktaste: eine Seite zurück. 返回",
    "choice_hint": "Drücken Sie die Nummer Ihrer Antwort, dann Eingabe. 数字",
    "choice_text_option_hint": "Nummer (oder Pfeiltasten ↑/↓), dann Eingabe. 选择",
    "explain_hint": "Schreiben Sie Ihre Erklärung ins Feld; Eingabe bestätigt. 说明",
    "explain_label": "Bitte erklären ({count} von höchstens {max_chars} Zeichen): 字符",
    "choose_first": "Bitte wählen Sie zuerst eine Antwort. 请先选择",
    "explain_first": "Bitte erst im Feld erklären. 请说明",
    "text_full": "Das Feld ist voll: höchstens {max_chars} Zeichen. 已满",
    "free_text_hint": "Ihre Anmerkungen (oder nichts), dann Eingabe. 意见",
    "free_text_label": "{count} von höchstens {max_chars} Zeichen: 字",
    "number_label": "Ihre Antwort: 答案",
    "number_hint": "Zahl tippen, Rücktaste korrigiert, Eingabe bestätigt. 数字",
    "number_empty": "Bitte zuerst eine Zahl tippen. 请输入",
    "number_range": "Bitte eine Zahl von {min} bis {max} tippen. 范围",
}
_FORMS_TABLE = re.compile(r"\[screens\.forms\]\n(?:[a-z_]+ = .*\n)+")


def _with_forms(lines: dict[str, str], text: str = PRESET_TEXT) -> str:
    body = "".join(f"{k} = \"{v}\"\n" for k, v in lines.items())
    assert _FORMS_TABLE.search(text), "the preset has a [screens.forms] table"
    return _FORMS_TABLE.sub(lambda m: "[screens.forms]\n" + body, text, count=1)


def _parse(text):
    return parse_protocol(text, source="p.toml", modes=COMPOSE_MODES)


def _type(form, text):
    for c in text:
        form.handle(KeyInput("return" if c == "\r" else ("backspace" if c == "\b" else c), c))


def _lines_of_every_form(screens) -> dict[str, str]:
    """Drive each kind of form of ``screens`` (a choice with an explanation, a number, a free text, pages) and
    collect every line of its own it shows, by the field it comes from."""
    pre = {i.item: i for i in forms.questionnaire_items(screens, "pre_training")}
    choice = forms.question_form(pre["1"], screens)  # "No" / "Yes, Explain"
    plain = forms.question_form(pre["2"], screens)
    seen = {"choice_text_option_hint": choice.view().hint, "choice_hint": plain.view().hint}
    _type(choice, "\r")
    seen["choose_first"] = choice.view().message
    _type(choice, "2")
    seen["explain_hint"], seen["explain_label"] = choice.view().hint, choice.view().text_label
    _type(choice, "\r")
    seen["explain_first"] = choice.view().message
    small = forms.ChoiceQuestion(pre["1"], max_chars=2, texts=screens.forms)
    _type(small, "2abc")
    seen["text_full"] = small.view().message
    free = forms.question_form(forms.questionnaire_items(screens, "followup")[-1], screens)
    _type(free, "ab")
    seen["free_text_hint"], seen["free_text_label"] = free.view().hint, free.view().text_label
    number = forms.NumberQuestion("post_video:x", "?", max_value=4, texts=screens.forms)
    seen["number_label"], seen["number_hint"] = number.view().text_label, number.view().hint
    _type(number, "\r")
    seen["number_empty"] = number.view().message
    _type(number, "7\r")
    seen["number_range"] = number.view().message
    page = forms.TextScreen("p", "t", ("x",), texts=screens.forms)
    back = forms.TextScreen("p2", "t", ("x",), can_go_back=True, texts=screens.forms)
    seen["continue_hint"], seen["back_hint"] = page.view().hint, back.view().hint
    seen["page_title"] = screens.forms.page_title.format(title=screens.instructions_title, n=2, count=3)
    return seen


def test_the_preset_s_form_lines_are_the_english_the_forms_had_word_for_word():
    # the constants of study/forms.py before [screens.forms] (commit 2b73d8f), with the values above filled in
    before = {
        "choice_text_option_hint": "Press the number of your answer (or use the up/down arrows), then Enter.",
        "choice_hint": "Press the number of your answer, then Enter.",
        "choose_first": "Please choose an answer first (press its number).",
        "explain_hint": "Type your explanation in the box (number keys type digits there); the up/down arrows "
                        "change the answer; Enter confirms.",
        "explain_label": "Please explain (0 of at most 500 characters):",
        "explain_first": "Please explain in the text box before pressing Enter.",
        "text_full": "The text box is full: at most 2 characters (Backspace deletes).",
        "free_text_hint": "Type your comments (or nothing), then press Enter.",
        "free_text_label": "2 of at most 2000 characters:",
        "number_label": "Your answer:",
        "number_hint": "Type the number, Backspace to correct, Enter to confirm.",
        "number_empty": "Please type a number first.",
        "number_range": "Please type a number from 0 to 4.",
        "continue_hint": "Press the space bar to continue.",
        "back_hint": "Press the space bar to continue. Press Backspace to go back a page.",
        "page_title": "Instructions (2 of 3)",
    }
    assert _lines_of_every_form(read_protocol().screens) == before
    # a form made without a protocol (tests, the rig check) shows the preset's lines
    assert forms.NumberQuestion("n", "?", max_value=9).view().hint == before["number_hint"]


def test_a_german_and_cjk_protocol_s_lines_are_what_its_forms_show():
    screens = _parse(_with_forms(GERMAN)).screens
    seen = _lines_of_every_form(screens)
    filled = {"explain_label": GERMAN["explain_label"].format(count=0, max_chars=500),
              "text_full": GERMAN["text_full"].format(max_chars=2),
              "free_text_label": GERMAN["free_text_label"].format(count=2, max_chars=2000),
              "number_range": GERMAN["number_range"].format(min=0, max=4),
              "back_hint": GERMAN["continue_hint"] + " " + GERMAN["back_hint"],
              "page_title": "Instructions (Seite 2 von 3) 页"}
    assert seen == {**GERMAN, **filled}
    assert seen["number_range"] == "Bitte eine Zahl von 0 bis 4 tippen. 范围"


def test_a_protocol_written_before_the_form_lines_gets_the_preset_s():
    old = _FORMS_TABLE.sub("", PRESET_TEXT)
    assert "\n[screens.forms]\n" not in old
    assert _parse(old).screens.forms == read_protocol().screens.forms


def test_the_german_form_lines_are_drawn_with_their_glyphs(tmp_path):
    import pygame

    from study.display import Display, has_glyphs

    screens = _parse(_with_forms(GERMAN)).screens
    # the same lines with each CJK character replaced by one no font has (the missing-glyph box)
    boxes = _parse(_with_forms({k: re.sub(r"[\u4e00-\u9fff]", "\U0010FFFD", v) for k, v in GERMAN.items()})).screens
    d = Display(size=(1280, 720), screenshots_dir=tmp_path / "shots")
    try:
        if d.font_path is None:
            pytest.skip("no font with CJK glyphs on this machine (apt-get install fonts-noto-cjk)")
        assert has_glyphs(d._font(30), "数字答案请输入äöü")
        drawn = []
        for s in (screens, boxes):
            q = forms.NumberQuestion("post_video:missed_reported", "Wie viele?", max_value=99, texts=s.forms)
            _type(q, "\r")  # the refusal line too
            d.draw_form(q.view())
            drawn.append(pygame.surfarray.array3d(d.surface).copy())
    finally:
        d.close()
    assert (tmp_path / "shots" / "post_video_missed_reported.png").is_file()
    # drawn with its glyphs: the CJK words of label, hint and message differ from missing-glyph boxes
    assert (drawn[0] != drawn[1]).any(axis=2).sum() > 200


@pytest.mark.slow
def test_a_session_of_the_german_protocol_shows_its_form_lines(short_synth_set, tmp_path):
    from study.agents import OracleAgent
    from study.display import Display
    from study.session import SessionConfig, run_session

    proto = tmp_path / "de.toml"
    proto.write_text(_with_forms(GERMAN), encoding="utf-8")
    drawn = []
    draw_form = Display.draw_form
    mp = pytest.MonkeyPatch()
    mp.setattr(Display, "draw_form", lambda self, view: (drawn.append(view), draw_form(self, view))[1])
    try:
        run_session(SessionConfig(run=0, set_path=short_synth_set, sessions_dir=tmp_path / "s", audio="none",
                                  clock="virtual", protocol=str(proto)), agent=OracleAgent(),
                    draw_videos=False)  # the forms are drawn; the videos undrawn: the same files (test_frame_cache)
    finally:
        mp.undo()
    by_name = {v.name: v for v in drawn}
    assert by_name["instructions_2"].hint == GERMAN["continue_hint"] + " " + GERMAN["back_hint"]
    assert by_name["instructions_2"].title == "Instructions (Seite 2 von 3) 页"
    assert by_name["pre_training:1"].hint == GERMAN["choice_text_option_hint"]
    assert by_name["followup:5"].hint == GERMAN["free_text_hint"]
    post = [v for v in drawn if v.name.startswith("post_video:")]
    assert post and all(v.hint == GERMAN["number_hint"] and v.text_label == GERMAN["number_label"] for v in post)
    english = {v.hint for v in drawn} & set(_lines_of_every_form(read_protocol().screens).values())
    assert not english, english


BAD = {
    "an empty line": ({"number_hint": " "}, "screens.forms.number_hint: expected a non-empty text, got ' '"),
    "a placeholder its line cannot take": ({"number_range": "von {minimum} bis {max}"},
                                           "screens.forms.number_range: unknown placeholder {minimum}; this text "
                                           "takes {min} or {max}"),
    "a placeholder in a line that takes none": ({"choice_hint": "Nummer {count}"},
                                                "screens.forms.choice_hint: unknown placeholder {count}; this text "
                                                "takes no placeholder"),
    "a page title with a placeholder of another line": ({"page_title": "{title} ({n}/{max})"},
                                                        "screens.forms.page_title: unknown placeholder {max}; this "
                                                        "text takes {title} or {n} or {count}"),
    "a lone brace": ({"number_label": "Antwort {"}, "screens.forms.number_label: a brace without its pair"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_form_lines_are_refused_naming_the_field(case):
    change, expected = BAD[case]
    with pytest.raises(InputError) as info:
        _parse(_with_forms({**GERMAN, **change}))
    assert expected in str(info.value) and "\n" not in str(info.value), str(info.value)


def test_a_missing_line_and_an_unknown_one_are_refused_naming_the_field():
    missing = dict(GERMAN)
    del missing["number_empty"]
    with pytest.raises(InputError, match=r"screens\.forms\.number_empty: missing; expected a text"):
        _parse(_with_forms(missing))
    with pytest.raises(InputError, match=r"screens\.forms\.hints: unknown field"):
        _parse(_with_forms({**GERMAN, "hints": "x"}))
    assert set(FORM_TEXT_PLACEHOLDERS) == set(GERMAN)
