"""What the participant reads and answers: texts of Appendices A-C and the form logic.

No pygame here. Each screen is a small state machine fed :class:`KeyInput`
events (from the keyboard, or typed by an agent's scripted input) whose
:meth:`view` is a :class:`FormView` that ``study.display`` draws. The same
handlers run for a person and for a program, so an agent's answers pass the
same checks (digits only, nothing accepted empty, numbers in range).

Keys: a choice is made with the number keys (or the up/down arrows), free
text is typed, Backspace deletes, Enter confirms. Key names are pygame's
(``"return"``, ``"backspace"``, ``"up"``, ``"z"``, ``"/"``) with
``"ctrl+"``/``"alt+"``/``"shift+"`` prefixes when Ctrl or Alt is held;
:data:`ABORT_KEY` is the experimenter's abort.
"""

from __future__ import annotations

from dataclasses import dataclass

from study.agent_api import FormAnswer, FormItem

#: The experimenter's abort key: Ctrl+Shift+Q (no participant key needs Ctrl).
ABORT_KEY = "ctrl+shift+q"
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


# ---------------------------------------------------------------- texts

CONSENT = FormItem(
    form="consent", item="1",
    question=("Before you start the user study, you need to fill out the Consent Form. The Consent Form "
              "informs you of possible hazards due to participating in the user study. If you have read and "
              "signed it and agree to take part, choose \"I agree\". If not, please tell the experimenter."),
    options=("I agree",))

#: Appendix A, verbatim.
INSTRUCTIONS_TITLE = "Instructions"
INSTRUCTIONS = (
    # Adapted (docs/study.md): the thesis' "You may refer back to them at any time during the study" promised
    # a way back the software gives only here, on these pages (Backspace goes back a page).
    "Please read before beginning the User Study. You may page back through them with the Backspace key "
    "until you start the questionnaire.",
    "In the area of Wilderness Search and Rescue, aerial video has the potential to help out searchers in "
    "finding people and objects of interest. This assistance may possibly be amplified by adding additional "
    "types of cameras such as Infrared cameras that can detect heat.",
    "This user study is aimed at evaluating methods to display a normal video (we refer to this as a visible "
    "video) and an infrared video simultaneously. To do this we will show you a number of videos. Some will have "
    "a Side-By-Side display while others will have a Combined display. The Side-By-Side display will show the "
    "visible video on the left and the infrared video on the right. The combined display shows the visible video "
    "with a hot-pink colored overlay that shows where hot objects are in the infrared video. This overlay "
    "automatically turns on and off at a regular interval to allow the user to see the original color of the "
    "object as well as see the heat information.",
    "While watching these videos, we want you to look for two types of targets: (1) a person lying down and (2) "
    "red circles on the ground. Each video may have a different number of targets and some may not have any. "
    "These people or circles may show up in the video in a variety of ways. They may be detectible in only one "
    "of the types of video (visible or infrared) or they may be detectible in both. When you see one of these "
    "items we ask you to mark the location in the video. This marking is done by pressing the 'z' key when you "
    "see a Person or pressing the 'x' or '/' key (whichever is easiest to remember) when you see a Red Circle. "
    "When you press a key, confirmation text shows up at the bottom of the screen showing that the mark was made "
    "(If no text appears please remark the object). Example images as well as a practice section will be "
    "provided for you to look at in the user study software before data is collected. The training section "
    "allows you to go through all of the steps of the user study a few times before performing the actual "
    "study. After the completion of each video, you will be asked how many objects you feel you did not mark.",
    "While watching the videos, you will also hear a number of tones played through the headphones. You will "
    "hear either a single tone repeated multiple times or two different tones repeated a number of times "
    "(before each video is played we will inform you of whether a single tone will be played or whether two "
    "different tones will be played). We ask that you count and remember how many times each type of tone is "
    "played. The tones will be easily discernable as one is a high pitch and the other is a low pitch. At the "
    "end of the video you will be asked to enter the number of times you heard each type of tone as well as if "
    "you felt that you missed any.",
    "Before you start the user study, you will need to fill out the Consent Form, the Usability Test "
    "Compensation Form as well as the Preliminary Questionnaire. The Consent Form is a generic form used by our "
    "research group to inform you of possible hazards due to participating in the user study. The Usability "
    "Test Compensation Form is a form used to compensate you for your time and assistance. The Preliminary "
    "Questionnaire has a number of questions that we need answered to understand further if there is anything "
    "that could bias the results of the study. You have already agreed to the Consent Form on the first "
    "screen; please fill out the Usability Test Compensation Form if you have not already done so, and "
    "then begin the user study with the Preliminary Questionnaire on the next screens.",
    "Thank you for your participation in this study.",
)

#: Appendix A on pages that fit a 1280x720 or smaller window: (paragraph index ranges).
INSTRUCTION_PAGES = ((0, 3), (3, 4), (4, 7))

_EXPERIENCE = ("Expert", "Average", "Novice")

#: Appendix B, verbatim ("Please check only one choice per question.").
PRE_TRAINING_TITLE = "Pre-Training Questionnaire"
PRE_TRAINING_NOTE = "Please check only one choice per question."
PRE_TRAINING = (
    FormItem("pre_training", "1",
             "1. Do you have any physical limitations that may possibly affect your performance in this user study "
             "(e.g. color-blindness, vision impairment, hearing impairment, impaired motor skills, etc.)?",
             ("No", "Yes, Explain"), text_option="Yes, Explain"),
    FormItem("pre_training", "2", "2. How experienced do you feel that you are with using computers?", _EXPERIENCE),
    FormItem("pre_training", "3", "3. How experienced do you feel that you are with wilderness search and rescue "
             "tasks?", _EXPERIENCE),
    FormItem("pre_training", "4", "4. How experienced do you feel that you are with tasks involving searching for "
             "things on the ground from high up above in the air (aerial searching tasks)?", _EXPERIENCE),
    FormItem("pre_training", "5", "5. How familiar are you with the research related to this study?",
             ("Never heard of any of it before this user study.",
              "I have heard about the research, but I have never seen any of the video display methods before.",
              "I know about the research, and I have seen the video display methods before.")),
    FormItem("pre_training", "6", "6. How familiar are you with others' preferences of the display methods that "
             "you will be presented with in this study?",
             ("I know nobody else's preferences.", "I know somebody else's preferences.",
              "I know a couple other people's preferences.", "I know many peoples' preferences.")),
)

_EASIEST = ("Side-By-Side was easiest", "Side-By-Side was slightly easier", "There was no difference",
            "Combined was slightly easier", "Combined was easiest")

#: Appendix C, verbatim.
FOLLOWUP_TITLE = "Follow-up Questions"
FOLLOWUP_NOTE = "Please check only one choice per question"
FOLLOWUP = (
    FormItem("followup", "1", "1. In the combined video there are times when the overlaid heat information does "
             "not match the exact location of the objects in the visible video. Did this cause any difficulty in "
             "watching the video or understanding which object was hot?", ("Yes", "No")),
    FormItem("followup", "2", "2. Which display method do you feel was the easiest to find objects in?", _EASIEST),
    FormItem("followup", "3", "3. Which display method do you feel was easiest to watch overall?", _EASIEST),
    FormItem("followup", "4", "4. Which display method would be your preference in a real search situation?",
             ("Side-By-Side was preferred", "Side-By-Side was slightly preferred", "I have no preference",
              "Combined was slightly preferred", "Combined was preferred")),
    FormItem("followup", "5", "5. Any Comments/Concerns about this research (please explain)?", free_text=True),
)

FORM_TITLES = {"consent": "Consent", "pre_training": PRE_TRAINING_TITLE, "followup": FOLLOWUP_TITLE}
FORM_NOTES = {"consent": "", "pre_training": PRE_TRAINING_NOTE, "followup": FOLLOWUP_NOTE}

REPEAT_TRAINING = FormItem("training", "repeat", "You have finished the training section. Would you like to go "
                           "through the training once more before the study starts?",
                           ("Yes, repeat the training", "No, start the study"))

KEY_REMINDER = "Press 'z' when you see a Person, 'x' or '/' when you see a Red Circle."

#: Confirmation text shown at the bottom of the video for about a second.
CONFIRMATIONS = {"z": "Person marked", "x": "Red circle marked", "/": "Red circle marked"}


#: The thesis' tasks by name, for callers that give no pitches (the protocol's task levels give them).
_THESIS_PITCHES = {"one_tone": ("high",), "two_tone": ("high", "low")}


def _pitches(task: str, pitches) -> tuple[str, ...]:
    if pitches is not None:
        return tuple(pitches)
    if task not in _THESIS_PITCHES:
        raise ValueError(f"task must be 'one_tone' or 'two_tone' (or give its pitches), got {task!r}")
    return _THESIS_PITCHES[task]


def tone_announcement(task: str, *, pitches=None) -> tuple[str, tuple[str, ...]]:
    """Title and paragraphs of the screen before a video (thesis Appendix A: one tone or two tones).

    ``pitches`` are the task level's (``wisar_common.formats.protocol.TaskLevel.pitches``): one
    pitch is the one-tone text, two the two-tone text, none a video without tones.
    """
    n = len(_pitches(task, pitches))
    if n == 0:
        body = ("In the next video there are no tones to count.",)
    elif n == 1:
        body = ("In the next video you will hear a single tone, repeated a number of times.",
                "Count how many times the tone is played.")
    else:
        body = ("In the next video you will hear two different tones, a high pitch and a low pitch, each repeated "
                "a number of times.", "Count how many times each of the two tones is played.")
    return "Next video", body + (KEY_REMINDER,)


#: The one instruction on the screen before a video (its hint line).
ANNOUNCE_HINT = "Press the space bar when you are ready to start the video."
#: Keys that go back a page on the instruction pages.
BACK_KEYS = ("backspace", "left")


def post_video_questions(task: str, *, pitches=None) -> tuple[tuple[str, str, int], ...]:
    """The post-video numeric questions: (field, question, maximum) in the order asked.

    ``field`` is the responses.csv column. Confidences are 0-4 with 0 the most
    confident (Table 3.2). ``pitches`` as in :func:`tone_announcement`: the tone
    questions are asked for a task with tones only.
    """
    n = len(_pitches(task, pitches))
    conf = "(0 = very confident, 4 = not confident at all)"
    qs = [("missed_reported", "How many objects do you feel you saw but did not mark?", 99),
          ("marked_all_confidence", f"How confident are you that you marked all of the objects in the video? {conf}", 4)]
    if n == 2:
        qs += [("high_tones_reported", "How many times did you hear the HIGH pitch tone?", 999),
               ("low_tones_reported", "How many times did you hear the LOW pitch tone?", 999)]
    elif n == 1:
        qs += [("high_tones_reported", "How many times did you hear the tone?", 999)]
    if n:
        qs += [("tone_confidence", f"How confident are you that you counted all of the tones? {conf}", 4)]
    return tuple(qs)


# ---------------------------------------------------------------- form logic

class TextScreen:
    """A page of text left with the space bar or Enter (``series``: every page's paragraphs, see :class:`FormView`)."""

    def __init__(self, name: str, title: str, paragraphs: tuple[str, ...], *,
                 hint: str = "Press the space bar to continue.", can_go_back: bool = False,
                 series: tuple[tuple[str, ...], ...] = ()) -> None:
        self.name = name
        if can_go_back:
            hint = f"{hint} Press Backspace to go back a page."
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
    def __init__(self, max_chars: int) -> None:
        self.text = ""
        self.max_chars = max_chars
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
        return (f"The text box is full: at most {self.max_chars} characters (Backspace deletes)."
                if self.refused else "")


class ChoiceQuestion:
    """One multiple-choice item (optionally with a "Yes, explain" free-text option).

    Number keys 1-9 or the arrows choose; when the chosen option asks for
    text, typing goes into the text box (digits included; the arrows still
    move the choice), and the hint line says so. Enter confirms; it is refused with a message while
    nothing is chosen, or the text option is chosen with an empty text.
    """

    def __init__(self, item: FormItem, *, title: str = "", note: str = "", max_chars: int = 500) -> None:
        if not item.options:
            raise ValueError(f"{item.form} item {item.item} has no options; use FreeTextQuestion")
        self.item = item
        self.name = f"{item.form}:{item.item}"
        self.title = title or FORM_TITLES.get(item.form, "")
        self.note = note or FORM_NOTES.get(item.form, "")
        self.selected: int | None = None
        self._text = _TextBuffer(max_chars)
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
                self.message = "Please choose an answer first (press its number)."
            elif self._text_selected and not self._text.text.strip():
                self.message = "Please explain in the text box before pressing Enter."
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
        opt = self.item.options[self.selected]
        return FormAnswer(answer=opt, text=self._text.text.strip() if self._text_selected else "")

    def view(self) -> FormView:
        return FormView(name=self.name, title=self.title, paragraphs=tuple(p for p in (self.note, self.item.question) if p),
                        options=self.item.options, selected=self.selected, show_text=self._text_selected,
                        text=self._text.text,
                        text_label=f"Please explain ({len(self._text.text)} of at most {self._text.max_chars} characters):",
                        text_reserved=self.item.text_option is not None, hint=self._hint(), message=self.message)

    def _hint(self) -> str:
        if self._text_selected:
            return ("Type your explanation in the box (number keys type digits there); "
                    "the up/down arrows change the answer; Enter confirms.")
        if self.item.text_option is not None:
            return "Press the number of your answer (or use the up/down arrows), then Enter."
        return "Press the number of your answer, then Enter."


class FreeTextQuestion:
    """A free-text item (Appendix C item 5). Enter confirms; an empty answer is allowed (comments are optional)."""

    def __init__(self, item: FormItem, *, title: str = "", note: str = "", max_chars: int = 2000) -> None:
        self.item = item
        self.name = f"{item.form}:{item.item}"
        self.title = title or FORM_TITLES.get(item.form, "")
        self._text = _TextBuffer(max_chars)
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
                        text_label=f"{len(self._text.text)} of at most {self._text.max_chars} characters:",
                        hint="Type your comments (or nothing), then press Enter.")


class NumberQuestion:
    """A whole number typed with the digit keys, Backspace to delete, Enter to confirm.

    Anything but digits is ignored; Enter is refused while the field is
    empty or the number is above ``max_value``.
    """

    def __init__(self, name: str, question: str, *, max_value: int, title: str = "After the video",
                 max_digits: int = 3) -> None:
        self.name = name
        self.question = question
        self.title = title
        self.max_value = int(max_value)
        self.max_digits = int(max_digits)
        self.digits = ""
        self.message = ""
        self.done = False

    def handle(self, key: KeyInput) -> bool:
        self.message = ""
        if key.key in CONFIRM_KEYS:
            if not self.digits:
                self.message = "Please type a number first."
            elif int(self.digits) > self.max_value:
                self.message = f"Please type a number from 0 to {self.max_value}."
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

    def view(self) -> FormView:
        return FormView(name=self.name, title=self.title, paragraphs=(self.question,), show_text=True,
                        text=self.digits, text_label="Your answer:",
                        hint="Type the number, Backspace to correct, Enter to confirm.", message=self.message)


# ---------------------------------------------------------------- typing answers

def keys_for_text(text: str) -> list[KeyInput]:
    """The key presses that type ``text`` (no confirm)."""
    names = {" ": "space"}
    return [KeyInput(key=names.get(c, c.lower()), char=c) for c in text]


def keys_for_choice(item: FormItem, answer: FormAnswer) -> list[KeyInput]:
    """Key presses that enter ``answer`` into a :class:`ChoiceQuestion` or :class:`FreeTextQuestion` and confirm it.

    Raises
    ------
    ValueError
        If the answer is not one of the item's options.
    """
    confirm = KeyInput(key="return", char="\r")
    if not item.options:
        return keys_for_text(answer.text) + [confirm]
    if answer.answer not in item.options:
        raise ValueError(f"{item.form} item {item.item}: answer {answer.answer!r} is not one of {item.options}")
    idx = item.options.index(answer.answer)
    if idx < 9:
        keys = [KeyInput(key=str(idx + 1), char=str(idx + 1))]
    else:
        keys = [KeyInput(key="down")] * (idx + 1)
    if answer.answer == item.text_option:
        keys += keys_for_text(answer.text or "-")
    return keys + [confirm]


def keys_for_number(value: int) -> list[KeyInput]:
    """Key presses that type a non-negative whole number and confirm it."""
    if value < 0:
        raise ValueError(f"numbers are typed as digits only, got {value}")
    return [KeyInput(key=c, char=c) for c in str(int(value))] + [KeyInput(key="return", char="\r")]
