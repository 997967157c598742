"""The forms: Appendix A-C texts on screen, and the input rules (digits only, nothing accepted empty)."""

import pytest

from study import forms
from tests.helpers import thesis_screens as TS
from study.agent_api import FormAnswer
from study.forms import KeyInput, NumberQuestion, ChoiceQuestion, FreeTextQuestion


def type_keys(form, keys):
    done = False
    for k in keys:
        done = form.handle(k)
        if done:
            break
    return done


def k(name, char=None):
    return KeyInput(key=name, char=name if char is None and len(name) == 1 else (char or ""))


def test_pre_training_has_the_six_appendix_b_items_with_their_options():
    items = TS.PRE_TRAINING
    assert [i.item for i in items] == ["1", "2", "3", "4", "5", "6"]
    assert items[0].options == ("No", "Yes, Explain") and items[0].text_option == "Yes, Explain"
    for i in items[1:4]:
        assert i.options == ("Expert", "Average", "Novice")
    assert items[4].options[2] == "I know about the research, and I have seen the video display methods before."
    assert items[5].options == ("I know nobody else's preferences.", "I know somebody else's preferences.",
                                "I know a couple other people's preferences.", "I know many peoples' preferences.")
    assert items[3].question.startswith("4. How experienced do you feel that you are with tasks involving searching")


def test_followup_has_four_choice_items_and_free_text_comments_as_appendix_c():
    items = TS.FOLLOWUP
    assert [i.item for i in items] == ["1", "2", "3", "4", "5"]
    assert items[0].options == ("Yes", "No")
    assert items[1].options[0] == "Side-By-Side was easiest" and items[1].options[-1] == "Combined was easiest"
    assert items[3].options[2] == "I have no preference"
    assert items[4].free_text and not items[4].options
    assert "Any Comments/Concerns about this research" in items[4].question


def test_instructions_are_appendix_a_and_name_the_marking_keys():
    text = " ".join(TS.INSTRUCTIONS)
    assert "pressing the 'z' key when you see a Person or pressing the 'x' or '/' key" in text
    assert "confirmation text shows up at the bottom of the screen" in text
    assert TS.INSTRUCTIONS[-1] == "Thank you for your participation in this study."


def test_number_field_accepts_digits_only_and_backspace():
    q = NumberQuestion("n", "How many?", max_value=99)
    assert type_keys(q, [k("a"), k("1"), k("-"), k("x"), k("2"), k("3"), k("backspace"), k("return", "\r")])
    assert q.done  # 1, 2 typed, 3 deleted, letters and "-" ignored
    assert q.value == 12


def test_number_field_refuses_empty_and_out_of_range_then_accepts_a_fix():
    q = NumberQuestion("c", "Confidence 0-4", max_value=4)
    q.handle(k("return", "\r"))
    assert not q.done and "type a number" in q.view().message
    q.handle(k("7"))
    q.handle(k("return", "\r"))
    assert not q.done and "0 to 4" in q.view().message
    q.handle(k("backspace"))
    q.handle(k("0"))
    assert q.handle(k("return", "\r")) and q.value == 0


def test_choice_refuses_enter_until_chosen_and_explain_needs_text():
    q = ChoiceQuestion(TS.PRE_TRAINING[0])
    q.handle(k("return", "\r"))
    assert not q.done and "choose" in q.view().message
    q.handle(k("2"))  # Yes, Explain
    assert q.view().show_text
    q.handle(k("return", "\r"))
    assert not q.done and "explain" in q.view().message.lower()
    for c in "colour blind 2":
        q.handle(KeyInput(key="space" if c == " " else c, char=c))
    assert q.handle(k("return", "\r"))
    assert q.answer == FormAnswer("Yes, Explain", "colour blind 2")  # the digit went into the text


def test_arrows_move_the_choice():
    q = ChoiceQuestion(TS.PRE_TRAINING[1])
    q.handle(k("down"))
    q.handle(k("down"))
    q.handle(k("down"))  # stops at the last option
    q.handle(k("up"))
    assert q.handle(k("return", "\r")) and q.answer.answer == "Average"


@pytest.mark.parametrize("item", TS.PRE_TRAINING + TS.FOLLOWUP + (TS.CONSENT, forms.repeat_item(TS.SCREENS)),
                         ids=lambda i: f"{i.form}-{i.item}")
def test_typed_answers_come_back_from_the_form_for_every_option(item):
    answers = [FormAnswer(o, "because" if o == item.text_option else "") for o in item.options] \
        or [FormAnswer("", "Fine study, thanks")]
    for ans in answers:
        q = FreeTextQuestion(item) if item.free_text else ChoiceQuestion(item)
        assert type_keys(q, forms.keys_for_choice(item, ans))
        assert q.answer == ans


def test_an_answer_that_is_not_an_option_is_refused():
    with pytest.raises(ValueError, match="not one of"):
        forms.keys_for_choice(TS.FOLLOWUP[0], FormAnswer("Maybe"))


@pytest.mark.parametrize("value", [0, 7, 42, 999])
def test_typed_numbers_come_back(value):
    q = NumberQuestion("n", "?", max_value=999)
    assert type_keys(q, forms.keys_for_number(value)) and q.value == value


def test_post_video_questions_ask_low_tones_only_in_the_two_tone_task():
    def asked(task, n_pitches):  # what the runner asks after a video of ``task``: (column, question, maximum)
        return tuple((q.key, q.text, q.max) for q in TS.SCREENS.post_video_for(task, n_pitches))

    two = [f for f, _, _ in asked("two_tone", 2)]
    one = [f for f, _, _ in asked("one_tone", 1)]
    assert two == ["missed_reported", "marked_all_confidence", "high_tones_reported", "low_tones_reported",
                   "tone_confidence"]
    assert one == ["missed_reported", "marked_all_confidence", "high_tones_reported", "tone_confidence"]
    assert dict((f, m) for f, _, m in asked("one_tone", 1))["tone_confidence"] == 4
    assert asked("silent", 0) == (
        ("missed_reported", "How many objects do you feel you saw but did not mark?", 99),
        ("marked_all_confidence", "How confident are you that you marked all of the objects in the video? "
                                  "(0 = very confident, 4 = not confident at all)", 4))


