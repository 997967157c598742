"""What the participant reads and answers: texts of Appendices A-C and the form logic.

No pygame here. Each screen is a small state machine fed :class:`KeyInput`
events (from the keyboard, or typed by an agent's scripted input) whose
:meth:`view` is a :class:`FormView` that ``study.display`` draws. The same
handlers run for a person and for a program, so an agent's answers pass the
same checks (digits only, nothing accepted empty, numbers in range).

Keys: a choice is made with the number keys (or the up/down arrows), free
text is typed, Backspace deletes, Enter confirms. Key names are pygame's
(``"return"``, ``"backspace"``, ``"up"``, ``"z"``, ``"/"``) with
``"ctrl+"``/``"alt+"``/``"shift+"`` prefixes when Ctrl or Alt is held; the
experimenter's abort chord is the protocol's ``keys.abort`` (``ctrl+shift+q``).

The texts are the protocol's ``[screens]`` (:mod:`wisar_common.formats.protocol_screens`), the
forms' own hint lines, labels and warnings its ``[screens.forms]`` (each form's ``texts``; None:
the preset's); :func:`question_form` makes the form of a questionnaire item of any type.
"""

from __future__ import annotations

from dataclasses import dataclass

from study.agent_api import FormAnswer, FormItem
from wisar_common.formats.protocol import preset_screens
from wisar_common.formats.protocol_screens import FormTexts, Screens

CONFIRM_KEYS = ("return",)
CONTINUE_KEYS = ("space", "return")


@dataclass(frozen=True)
class KeyInput:
    """One key press.

    Attributes
    ----------
    key : str
        Key name (see the module docstring).
    char : str
        The text it types ("" for non-printing keys).
    t_s : float
        Session time of the press, seconds: the event's own time stamp from a
        keyboard source that has one (``ptb``), else the time the runner read it.
    uncertainty_s : float
        How uncertain ``t_s`` is, seconds: the press happened in
        ``[t_s - uncertainty_s, t_s]`` (SDL: the time since the previous input
        poll; ``ptb``: the event clock's resolution plus the clock-mapping error).
    source : str
        Which keyboard source read it (``sdl``, ``ptb``, ``script``).
    """

    key: str
    char: str = ""
    t_s: float = 0.0
    uncertainty_s: float = 0.0
    source: str = ""


@dataclass(frozen=True)
class FormView:
    """What a screen shows, for ``study.display`` to draw.

    ``options`` are drawn as a numbered list with ``selected`` (index or
    None) highlighted; ``text`` is a text box shown when ``show_text`` is
    true; ``message`` is a warning line (e.g. why Enter was refused); its place is
always reserved so the layout does not move when it appears, and
``text_reserved`` reserves the text box's place while it is hidden.
    """

    name: str
    title: str
    paragraphs: tuple[str, ...] = ()
    options: tuple[str, ...] = ()
    selected: int | None = None
    show_text: bool = False
    text: str = ""
    text_label: str = ""
    hint: str = ""
    message: str = ""
    text_reserved: bool = False
    #: the paragraphs of every page of a series this page belongs to (the instructions): all its pages are drawn
    #: in the one font size at which the longest fits, so no page's text is smaller than the others'
    series: tuple[tuple[str, ...], ...] = ()


# ---------------------------------------------------------------- texts (the protocol's)

def _texts(texts: FormTexts | None) -> FormTexts:
    """``texts``, or the preset's ``[screens.forms]`` for a form made without a protocol (tests, the rig check)."""
    return preset_screens().forms if texts is None else texts


# Every text the participant reads is the protocol's ``[screens]`` (the preset ``thesis2009``: the
# thesis' Appendices A-C, wisar_common/formats/protocols/thesis2009.toml); these functions turn them
# into the forms below.

def repeat_item(screens: Screens) -> FormItem:
    """The offer to repeat the training (form ``training``, item ``repeat``): options yes, then no."""
    return FormItem("training", "repeat", screens.repeat_text, (screens.repeat_yes, screens.repeat_no))


def consent_item(screens: Screens) -> FormItem:
    """The consent screen as a one-option questionnaire item (form ``consent``, item ``1``)."""
    return FormItem(form="consent", item="1", question=screens.consent_text, options=(screens.consent_agree,))


def questionnaire_items(screens: Screens, form: str) -> tuple[FormItem, ...]:
    """The items of questionnaire ``form`` (``pre_training``, ``followup``) as :class:`FormItem`, in order."""
    out = []
    for it in screens.questionnaire(form).items:
        out.append(FormItem(form=form, item=it.key, question=it.text,
                            options=it.options if it.type in ("choice", "likert") else (),
                            text_option=it.text_option, free_text=it.type == "free_text", kind=it.type,
                            values=it.values if it.type == "likert" else (),
                            minimum=it.minimum, maximum=it.maximum, max_chars=it.max_chars))
    return tuple(out)


def question_form(item: FormItem, screens: Screens):
    """The form that asks ``item``: a :class:`ChoiceQuestion` (choice, Likert), :class:`NumberQuestion` or
    :class:`FreeTextQuestion`, titled with its questionnaire's title and note (the consent: its title)."""
    if item.form == "consent":
        title, note = screens.consent_title, ""
    else:
        q = screens.questionnaire(item.form)
        title, note = q.title, q.note
    name = f"{item.form}:{item.item}"
    if item.kind == "number":
        return NumberQuestion(name, item.question, min_value=item.minimum, max_value=item.maximum, title=title,
                              note=note, max_digits=len(str(item.maximum)), texts=screens.forms)
    chars = {"max_chars": item.max_chars} if item.max_chars else {}
    if item.free_text or not item.options:
        return FreeTextQuestion(item, title=title, texts=screens.forms, **chars)
    return ChoiceQuestion(item, title=title, note=note, texts=screens.forms, **chars)


def tone_announcement(screens: Screens, pitches) -> tuple[str, tuple[str, ...]]:
    """Title and paragraphs of the screen before a video (thesis Appendix A: one tone or two tones).

    ``pitches`` are the task level's (``wisar_common.formats.protocol.TaskLevel.pitches``): one
    pitch is the one-tone text, two the two-tone text, none a video without tones; the key
    reminder closes it.
    """
    return screens.announce_title, screens.announcement(len(tuple(pitches)))


#: Keys that go back a page on the instruction pages.
BACK_KEYS = ("backspace", "left")


# ---------------------------------------------------------------- form logic

class TextScreen:
    """A page of text left with the space bar or Enter (``series``: every page's paragraphs, see :class:`FormView`).

    ``hint``: its hint line (None: ``texts.continue_hint``), followed by ``texts.back_hint`` with ``can_go_back``.
    """

    def __init__(self, name: str, title: str, paragraphs: tuple[str, ...], *,
                 hint: str | None = None, can_go_back: bool = False,
                 series: tuple[tuple[str, ...], ...] = (), texts: FormTexts | None = None) -> None:
        self.name = name
        texts = _texts(texts)
        hint = texts.continue_hint if hint is None else hint
        if can_go_back:
            hint = f"{hint} {texts.back_hint}"
        self._view = FormView(name=name, title=title, paragraphs=tuple(paragraphs), hint=hint,
                              series=tuple(tuple(p) for p in series))
        self.can_go_back = can_go_back
        self.done = False
        self.back = False

    def handle(self, key: KeyInput) -> bool:
        """Feed one key; True when the screen is finished (``back`` tells whether it was left backwards)."""
        if key.key in CONTINUE_KEYS:
            self.done = True
        elif self.can_go_back and key.key in BACK_KEYS:
            self.done = self.back = True
        return self.done

    def view(self) -> FormView:
        return self._view


class _TextBuffer:
    def __init__(self, max_chars: int, texts: FormTexts) -> None:
        self.text = ""
        self.max_chars = max_chars
        self.texts = texts
        self.refused = False  # the last character typed did not fit

    def feed(self, key: KeyInput) -> bool:
        """Apply a typing key; True if it was one (:attr:`refused` tells whether its character did not fit)."""
        self.refused = False
        if key.key == "backspace":
            self.text = self.text[:-1]
            return True
        if key.char and key.char.isprintable() and not key.key.startswith(("ctrl+", "alt+")):
            if len(self.text) + len(key.char) <= self.max_chars:
                self.text += key.char
            else:
                self.refused = True
            return True
        return False

    @property
    def full_message(self) -> str:
        """The warning shown when a character was refused: the limit, so typing never stops silently."""
        return self.texts.text_full.format(max_chars=self.max_chars) if self.refused else ""


class ChoiceQuestion:
    """One multiple-choice item (optionally with a "Yes, explain" free-text option).

    Number keys 1-9 or the arrows choose; when the chosen option asks for
    text, typing goes into the text box (digits included; the arrows still
    move the choice), and the hint line says so. Enter confirms; it is refused with a message while
    nothing is chosen, or the text option is chosen with an empty text.
    """

    def __init__(self, item: FormItem, *, title: str = "", note: str = "", max_chars: int = 500,
                 texts: FormTexts | None = None) -> None:
        if not item.options:
            raise ValueError(f"{item.form} item {item.item} has no options; use FreeTextQuestion")
        self.item = item
        self.name = f"{item.form}:{item.item}"
        self.title = title
        self.note = note
        self.selected: int | None = None
        self.texts = _texts(texts)
        self._text = _TextBuffer(max_chars, self.texts)
        self.message = ""
        self.done = False

    @property
    def _text_selected(self) -> bool:
        return self.selected is not None and self.item.options[self.selected] == self.item.text_option

    def handle(self, key: KeyInput) -> bool:
        n = len(self.item.options)
        self.message = ""
        if key.key in CONFIRM_KEYS:
            if self.selected is None:
                self.message = self.texts.choose_first
            elif self._text_selected and not self._text.text.strip():
                self.message = self.texts.explain_first
            else:
                self.done = True
            return self.done
        if key.key == "up":
            self.selected = n - 1 if self.selected is None else max(0, self.selected - 1)
            return False
        if key.key == "down":
            self.selected = 0 if self.selected is None else min(n - 1, self.selected + 1)
            return False
        if self._text_selected and self._text.feed(key):
            self.message = self._text.full_message
            return False
        if key.char.isdigit() and 1 <= int(key.char) <= n:
            self.selected = int(key.char) - 1
        return False

    @property
    def answer(self) -> FormAnswer:
        if not self.done:
            raise RuntimeError(f"{self.name} is not answered yet")
        opt = (self.item.values or self.item.options)[self.selected]  # a Likert item logs the point's number
        return FormAnswer(answer=opt, text=self._text.text.strip() if self._text_selected else "")

    def view(self) -> FormView:
        return FormView(name=self.name, title=self.title, paragraphs=tuple(p for p in (self.note, self.item.question) if p),
                        options=self.item.options, selected=self.selected, show_text=self._text_selected,
                        text=self._text.text,
                        text_label=self.texts.explain_label.format(count=len(self._text.text),
                                                                   max_chars=self._text.max_chars),
                        text_reserved=self.item.text_option is not None, hint=self._hint(), message=self.message)

    def _hint(self) -> str:
        if self._text_selected:
            return self.texts.explain_hint
        if self.item.text_option is not None:
            return self.texts.choice_text_option_hint
        return self.texts.choice_hint


class FreeTextQuestion:
    """A free-text item (Appendix C item 5). Enter confirms; an empty answer is allowed (comments are optional)."""

    def __init__(self, item: FormItem, *, title: str = "", note: str = "", max_chars: int = 2000,
                 texts: FormTexts | None = None) -> None:
        self.item = item
        self.name = f"{item.form}:{item.item}"
        self.title = title
        self.texts = _texts(texts)
        self._text = _TextBuffer(max_chars, self.texts)
        self.message = ""
        self.done = False

    def handle(self, key: KeyInput) -> bool:
        self.message = ""
        if key.key in CONFIRM_KEYS:
            self.done = True
        else:
            self._text.feed(key)
            self.message = self._text.full_message
        return self.done

    @property
    def answer(self) -> FormAnswer:
        return FormAnswer(answer="", text=self._text.text.strip())

    def view(self) -> FormView:
        return FormView(name=self.name, title=self.title, paragraphs=(self.item.question,), show_text=True,
                        text=self._text.text, message=self.message,
                        text_label=self.texts.free_text_label.format(count=len(self._text.text),
                                                                     max_chars=self._text.max_chars),
                        hint=self.texts.free_text_hint)


class NumberQuestion:
    """A whole number typed with the digit keys, Backspace to delete, Enter to confirm.

    Anything but digits is ignored; Enter is refused while the field is
    empty or the number is outside ``min_value``..``max_value``. ``note`` is shown above the
    question (a questionnaire's note).
    """

    def __init__(self, name: str, question: str, *, max_value: int, title: str = "", max_digits: int = 3,
                 min_value: int = 0, note: str = "", texts: FormTexts | None = None) -> None:
        self.name = name
        self.texts = _texts(texts)
        self.question = question
        self.title = title
        self.note = note
        self.min_value = int(min_value)
        self.max_value = int(max_value)
        self.max_digits = int(max_digits)
        self.digits = ""
        self.message = ""
        self.done = False

    def handle(self, key: KeyInput) -> bool:
        self.message = ""
        if key.key in CONFIRM_KEYS:
            if not self.digits:
                self.message = self.texts.number_empty
            elif not self.min_value <= int(self.digits) <= self.max_value:
                self.message = self.texts.number_range.format(min=self.min_value, max=self.max_value)
            else:
                self.done = True
        elif key.key == "backspace":
            self.digits = self.digits[:-1]
        elif len(key.char) == 1 and key.char in "0123456789" and len(self.digits) < self.max_digits:
            self.digits += key.char
        return self.done

    @property
    def value(self) -> int:
        if not self.done:
            raise RuntimeError(f"{self.name} is not answered yet")
        return int(self.digits)

    @property
    def answer(self) -> FormAnswer:
        """The number as a questionnaire answer (questionnaire.csv's ``answer``: its digits)."""
        return FormAnswer(answer=str(self.value))

    def view(self) -> FormView:
        return FormView(name=self.name, title=self.title, paragraphs=tuple(p for p in (self.note, self.question) if p),
                        show_text=True,
                        text=self.digits, text_label=self.texts.number_label,
                        hint=self.texts.number_hint, message=self.message)


# ---------------------------------------------------------------- typing answers

def keys_for_text(text: str) -> list[KeyInput]:
    """The key presses that type ``text`` (no confirm)."""
    names = {" ": "space"}
    return [KeyInput(key=names.get(c, c.lower()), char=c) for c in text]


def keys_for_choice(item: FormItem, answer: FormAnswer) -> list[KeyInput]:
    """Key presses that enter ``answer`` into the form of ``item`` (:func:`question_form`) and confirm it.

    Raises
    ------
    ValueError
        If the answer is not one of the item's options.
    """
    confirm = KeyInput(key="return", char="\r")
    if item.kind == "number":
        return keys_for_number(int(answer.answer))
    if not item.options:
        return keys_for_text(answer.text) + [confirm]
    logged = item.values or item.options
    if answer.answer in logged:
        idx = logged.index(answer.answer)
    elif answer.answer in item.options:
        idx = item.options.index(answer.answer)
    else:
        raise ValueError(f"{item.form} item {item.item}: answer {answer.answer!r} is not one of {logged}")
    if idx < 9:
        keys = [KeyInput(key=str(idx + 1), char=str(idx + 1))]
    else:
        keys = [KeyInput(key="down")] * (idx + 1)
    if item.options[idx] == item.text_option:
        keys += keys_for_text(answer.text or "-")
    return keys + [confirm]


def keys_for_number(value: int) -> list[KeyInput]:
    """Key presses that type a non-negative whole number and confirm it."""
    if value < 0:
        raise ValueError(f"numbers are typed as digits only, got {value}")
    return [KeyInput(key=c, char=c) for c in str(int(value))] + [KeyInput(key="return", char="\r")]
