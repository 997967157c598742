"""The protocol's screens, target kinds and keys (``[screens]``, ``[[targets]]``, ``[keys]`` of ``wisar-protocol/1``).

What the participant reads and answers -- the consent, the instruction pages, the screen before a
video, the pre-training and follow-up questionnaires (choice, number, Likert and free-text items),
the post-video questions, the thank-you page, the forms' own hint lines -- and what the participant looks for and presses:
the target kinds with their words, the keys that mark each kind, the confirmation text after a
press, and the experimenter's abort chord. ``wisar_common.formats.protocol`` parses the rest of
the file and calls :func:`parse_screens` and :func:`parse_targets`; ``docs/protocols.md``
describes every field.

A file without ``[screens]`` (or without ``[[targets]]``) gets the preset ``thesis2009``'s (the
thesis' Appendices A-C and its keys); a file with ``[screens]`` must give every screen, so a
translated study never shows a forgotten English page -- except ``[screens.forms]`` (the forms'
hint lines, added later), which a file written before it lacks and then gets the preset's.

Texts may name a target kind's words with placeholders, ``{person.name}``, ``{person.keys}``
(``'z'``, or ``'x' or '/'`` for two keys) and ``{person.example}``; ``{{`` and ``}}`` are literal
braces. Each error is one line naming the field.
"""

from __future__ import annotations

import string
from dataclasses import dataclass
from types import SimpleNamespace
from typing import Any, Mapping

from wisar_common.errors import InputError

#: Questionnaire item types.
ITEM_TYPES = ("choice", "number", "likert", "free_text")
#: The questionnaires, in the order a session asks them (``wisar_common.formats.session.FORMS`` without consent).
QUESTIONNAIRES = ("pre_training", "followup")
#: responses.csv's own answer columns: post-video questions of ``[screens.post_video]`` with these keys fill
#: them; a question with another key adds its own column (before ``t_s``, in the order of the list).
POST_VIDEO_COLUMNS = ("missed_reported", "marked_all_confidence", "high_tones_reported", "low_tones_reported",
                      "tone_confidence")
#: The post-video columns that count tones (asked only for a task that plays tones).
_TONE_COLUMNS = {"high_tones_reported", "low_tones_reported", "tone_confidence"}
#: The pitch each tone-count column counts (asked only after a task that plays it).
COUNTED_PITCH = {"high_tones_reported": "high", "low_tones_reported": "low"}
#: responses.csv's columns that are not answers: a post-video question may not take one of these keys.
RESERVED_COLUMNS = ("run", "phase", "trial", "pass", "attempt", "video_id", "number", "display", "task",
                    "frames_shown", "frames_dropped", "late_max_ms", "timing_ok", "t_s")
#: Modifiers an abort chord must start with (no participant key needs them, so typing never aborts).
ABORT_MODIFIERS = ("ctrl", "alt")
_PLACEHOLDER_ATTRS = ("name", "keys", "example")

_SCREENS = {"consent", "instructions", "examples", "announce", "repeat", "pre_training", "followup", "post_video",
            "thanks", "forms"}
#: ``[screens.forms]``: the hint lines, labels and warnings of the forms (``study.forms``), each with the
#: placeholders it may hold (filled in when it is shown: a number typed, a text box's size, a range).
FORM_TEXT_PLACEHOLDERS = {
    "page_title": ("title", "n", "count"), "continue_hint": (), "back_hint": (),
    "choice_hint": (), "choice_text_option_hint": (), "explain_hint": (), "explain_label": ("count", "max_chars"),
    "choose_first": (), "explain_first": (), "text_full": ("max_chars",),
    "free_text_hint": (), "free_text_label": ("count", "max_chars"),
    "number_label": (), "number_hint": (), "number_empty": (), "number_range": ("min", "max"),
}
_FIELDS = {
    "consent": {"title", "text", "agree"},
    "instructions": {"title", "pages"},
    "examples": {"title", "hint", "visible", "combined"},
    "repeat": {"title", "text", "yes", "no"},
    "announce": {"title", "no_tones", "one_tone", "two_tones", "reminder", "hint"},
    "questionnaire": {"title", "note", "items"},
    "post_video": {"title", "questions"},
    "thanks": {"title", "text", "hint"},
    "forms": set(FORM_TEXT_PLACEHOLDERS),
}
_ITEM_FIELDS = {
    "choice": {"key", "type", "text", "options", "text_option", "max_chars", "table", "table_title"},
    "number": {"key", "type", "text", "min", "max"},
    "likert": {"key", "type", "text", "points", "anchors", "table", "table_title"},
    "free_text": {"key", "type", "text", "max_chars"},
}
_POST_FIELDS = {"key", "text", "max", "tones", "tasks"}
_TARGET_FIELDS = {"kind", "name", "example", "keys", "confirmation"}
_KEYS_FIELDS = {"abort"}


@dataclass(frozen=True)
class TargetKind:
    """One kind of target the participant marks (``[[targets]]``).

    Attributes
    ----------
    kind : str
        The kind as the stimulus set's targets CSVs name it (``kind`` column: ``person``, ``circle``).
    name : str
        The word the instructions use (``Person``; placeholder ``{person.name}``).
    example : str
        The example screen's label of a target without a variant description (``a person``).
    keys : tuple of str
        The keys that mark it (pygame key names, one lower-case character each: ``("x", "/")``).
    confirmation : str
        The text shown at the bottom of the video after a press of one of its keys (``Person marked``).
    """

    kind: str
    name: str
    example: str
    keys: tuple[str, ...]
    confirmation: str

    @property
    def keys_text(self) -> str:
        """The keys as the instructions name them: ``'z'``, ``'x' or '/'``, ``'a', 'b' or 'c'``."""
        quoted = [f"'{k}'" for k in self.keys]
        return quoted[0] if len(quoted) == 1 else ", ".join(quoted[:-1]) + " or " + quoted[-1]


@dataclass(frozen=True)
class Targets:
    """The target kinds and the keys (``[[targets]]`` and ``[keys]``).

    Attributes
    ----------
    kinds : tuple of TargetKind
        In the file's order (the example screen's order).
    abort : str
        The experimenter's abort chord (``ctrl+shift+q``), a key name with ``ctrl+``/``alt+`` first.
    """

    kinds: tuple[TargetKind, ...]
    abort: str

    @property
    def kind_names(self) -> tuple[str, ...]:
        return tuple(k.kind for k in self.kinds)

    @property
    def kind_of_key(self) -> dict[str, str]:
        """Marking key -> target kind (``{"z": "person", "x": "circle", "/": "circle"}`` in the thesis)."""
        return {key: k.kind for k in self.kinds for key in k.keys}

    @property
    def marking_keys(self) -> tuple[str, ...]:
        return tuple(key for k in self.kinds for key in k.keys)

    @property
    def confirmations(self) -> dict[str, str]:
        """Marking key -> the confirmation text shown after it."""
        return {key: k.confirmation for k in self.kinds for key in k.keys}

    @property
    def abort_keys(self) -> tuple[str, str]:
        """What ends a session: the abort chord, and ``quit`` (the window closed)."""
        return (self.abort, "quit")

    def keys_of(self, kind: str) -> tuple[str, ...]:
        """The keys of ``kind`` (empty for a kind the protocol does not have)."""
        for k in self.kinds:
            if k.kind == kind:
                return k.keys
        return ()


@dataclass(frozen=True)
class QuestionnaireItem:
    """One item of a questionnaire (``[[screens.pre_training.items]]``, ``[[screens.followup.items]]``).

    Attributes
    ----------
    key : str
        The item's id in questionnaire.csv's ``item`` column (``"1"``).
    type : {"choice", "number", "likert", "free_text"}
    text : str
        The question.
    options : tuple of str
        ``choice``: the options in the order shown; ``likert``: the label of each point (the
        anchors on the end points, the point's number between); empty otherwise.
    text_option : str or None
        ``choice``: the option that asks for free text ("Yes, Explain").
    values : tuple of str
        What questionnaire.csv's ``answer`` records per option: the option's text for ``choice``,
        the point's number ``"1"``..``"points"`` for ``likert``.
    minimum, maximum : int
        ``number``: the accepted range (whole numbers, inclusive, ``0 <= minimum < maximum``).
    max_chars : int
        ``free_text``, and the explanation of a ``choice`` text option: the most characters accepted.
    table, table_title : str
        The analysis' table of this item's answers (``"3.4"``, its title); empty for none.
    """

    key: str
    type: str
    text: str
    options: tuple[str, ...] = ()
    text_option: str | None = None
    values: tuple[str, ...] = ()
    minimum: int = 0
    maximum: int = 0
    max_chars: int = 0
    table: str = ""
    table_title: str = ""


@dataclass(frozen=True)
class Questionnaire:
    """A questionnaire: its form name (``pre_training``, ``followup``), title, note above each item, items."""

    form: str
    title: str
    note: str
    items: tuple[QuestionnaireItem, ...]


@dataclass(frozen=True)
class PostVideoQuestion:
    """A post-video question of ``[screens.post_video]``, a whole number 0..``max`` in responses.csv column ``key``
    (one of :data:`POST_VIDEO_COLUMNS`, or a column of the protocol's own: :attr:`new_column`).

    ``tones``: the numbers of tone pitches of the tasks it is asked for (empty: every task);
    ``tasks``: the task levels it is asked for (empty: every task). Both given: both must hold.
    """

    key: str
    text: str
    max: int
    tones: tuple[int, ...] = ()
    tasks: tuple[str, ...] = ()

    def asked(self, task: str, n_pitches: int) -> bool:
        """Whether it is asked after a video of task level ``task`` that plays ``n_pitches`` pitches."""
        return (not self.tones or n_pitches in self.tones) and (not self.tasks or task in self.tasks)

    @property
    def new_column(self) -> bool:
        """Whether its answers go to a responses.csv column of the protocol's own (not a built-in answer column)."""
        return self.key not in POST_VIDEO_COLUMNS


@dataclass(frozen=True)
class FormTexts:
    """The forms' own lines (``[screens.forms]``): hints under a form, labels of its text box, warnings.

    Each is a text as the participant reads it; those with placeholders (:data:`FORM_TEXT_PLACEHOLDERS`)
    are templates filled with :meth:`str.format` when shown (``{{``/``}}`` already literal in the others).

    Attributes
    ----------
    page_title : str
        An instruction page's title: ``{title}`` (``screens.instructions.title``), page ``{n}`` of ``{count}``.
    continue_hint : str
        A text page's hint (the instruction pages): how to go on.
    back_hint : str
        Added after it on a page that can go back.
    choice_hint, choice_text_option_hint : str
        A choice item's hint; the second for an item with an option that asks for an explanation.
    explain_hint : str
        The hint while that option is chosen and its text box takes the typing.
    explain_label : str
        The label of its text box (``{count}`` characters typed of at most ``{max_chars}``).
    choose_first, explain_first : str
        Why Enter was refused: nothing chosen yet; the explanation is empty.
    text_full : str
        A text box is full (at most ``{max_chars}`` characters).
    free_text_hint, free_text_label : str
        A free-text item's hint and the label of its box (``{count}``, ``{max_chars}``).
    number_label, number_hint : str
        A number item's (and a post-video question's) label of its field and hint.
    number_empty, number_range : str
        Why Enter was refused: no number typed; the number is not ``{min}``..``{max}``.
    """

    page_title: str
    continue_hint: str
    back_hint: str
    choice_hint: str
    choice_text_option_hint: str
    explain_hint: str
    explain_label: str
    choose_first: str
    explain_first: str
    text_full: str
    free_text_hint: str
    free_text_label: str
    number_label: str
    number_hint: str
    number_empty: str
    number_range: str


@dataclass(frozen=True)
class Screens:
    """Every text the participant reads (``[screens]``), placeholders filled in.

    Attributes
    ----------
    consent_title, consent_text, consent_agree : str
        The consent screen and the one option that agrees.
    instructions_title : str
        Each instruction page's title, followed by `` (n of N)``.
    instruction_pages : tuple of tuple of str
        The pages' paragraphs.
    examples_title, examples_hint : str
        The example screen's title and hint line.
    examples_visible, examples_combined : str
        The line under a target's label on its visible and on its combined crop.
    repeat_title, repeat_text, repeat_yes, repeat_no : str
        The offer to repeat the training after a pass: its title, question and two options.
    announce_title : str
        The screen before a video.
    announce_no_tones, announce_one_tone, announce_two_tones : tuple of str
        Its paragraphs for a task with no tones, one pitch, two pitches.
    reminder : str
        The key reminder closing it.
    announce_hint : str
        Its hint line (how to start the video).
    questionnaires : tuple of Questionnaire
        ``pre_training`` then ``followup``.
    post_video_title : str
    post_video : tuple of PostVideoQuestion
        In the order asked.
    thanks_title, thanks_hint : str
    thanks_text : tuple of str
    forms : FormTexts
        The forms' own hint lines, labels and warnings (``[screens.forms]``).
    """

    consent_title: str
    consent_text: str
    consent_agree: str
    instructions_title: str
    instruction_pages: tuple[tuple[str, ...], ...]
    examples_title: str
    examples_hint: str
    examples_visible: str
    examples_combined: str
    repeat_title: str
    repeat_text: str
    repeat_yes: str
    repeat_no: str
    announce_title: str
    announce_no_tones: tuple[str, ...]
    announce_one_tone: tuple[str, ...]
    announce_two_tones: tuple[str, ...]
    reminder: str
    announce_hint: str
    questionnaires: tuple[Questionnaire, ...]
    post_video_title: str
    post_video: tuple[PostVideoQuestion, ...]
    thanks_title: str
    thanks_text: tuple[str, ...]
    thanks_hint: str
    forms: FormTexts

    def questionnaire(self, form: str) -> Questionnaire:
        for q in self.questionnaires:
            if q.form == form:
                return q
        raise KeyError(form)

    def announcement(self, n_pitches: int) -> tuple[str, ...]:
        """The paragraphs before a video whose task plays ``n_pitches`` pitches (0, 1, 2), reminder last."""
        body = (self.announce_no_tones, self.announce_one_tone, self.announce_two_tones)[min(int(n_pitches), 2)]
        return body + (self.reminder,)

    def post_video_for(self, task: str, n_pitches: int) -> tuple[PostVideoQuestion, ...]:
        """The post-video questions asked after a video of ``task`` (``n_pitches`` pitches), in order."""
        return tuple(q for q in self.post_video if q.asked(task, n_pitches))

    @property
    def post_video_columns(self) -> tuple[str, ...]:
        """The responses.csv columns the post-video questions add (keys not built in), in the list's order."""
        return tuple(dict.fromkeys(q.key for q in self.post_video if q.new_column))


# ---------------------------------------------------------------- parsing

def _err(source: str, field: str, message: str) -> InputError:
    return InputError(f"{source}: {field}: {message}")


def _table(data: Any, where: str, source: str, known: set) -> dict:
    if not isinstance(data, dict):
        raise _err(source, where, f"missing; expected a [{where}] table" if data is None
                   else f"expected a table, got {data!r}")
    extra = sorted(set(data) - known)
    if extra:
        raise _err(source, f"{where}.{extra[0]}", f"unknown field; expected some of {sorted(known)}")
    return data


class _Texts:
    """Reads texts of one file, filling in the target kinds' placeholders."""

    def __init__(self, source: str, targets: Targets, origin: str) -> None:
        self.source = source
        self.origin = origin  # said after a placeholder error when the texts are the preset's
        self.words = {k.kind: SimpleNamespace(name=k.name, keys=k.keys_text, example=k.example) for k in targets.kinds}

    def _placeholders(self, value: Any, field: str) -> list[tuple]:
        """The (literal, name, spec, conversion) parts of a non-empty text (refused: no text, a lone brace)."""
        if not isinstance(value, str) or not value.strip():
            raise _err(self.source, field, "missing; expected a text" if value is None
                       else f"expected a non-empty text, got {value!r}")
        try:
            return list(string.Formatter().parse(value))
        except ValueError as exc:
            raise _err(self.source, field, f"a brace without its pair ({exc}); write {{{{ and }}}} for literal "
                       "braces") from None

    def fill(self, value: Any, field: str, *, required: bool = True) -> str:
        if value is None and not required:
            return ""
        for _, name, spec, conv in self._placeholders(value, field):
            if name is None:
                continue
            kind, _, attr = name.partition(".")
            if kind not in self.words or attr not in _PLACEHOLDER_ATTRS or spec or conv:
                known = [f"{{{k}.{a}}}" for k in self.words for a in _PLACEHOLDER_ATTRS]
                raise _err(self.source, field, f"unknown placeholder {{{name}}}{self.origin}; expected one of "
                           f"{known} (a [[targets]] kind's words) or {{{{ }}}} for literal braces")
        return value.format_map(self.words)

    def template(self, value: Any, field: str, names: tuple[str, ...]) -> str:
        """A text whose only placeholders are ``names`` (filled when shown); without ``names``, the text itself."""
        for _, name, spec, conv in self._placeholders(value, field):
            if name is not None and (name not in names or spec or conv):
                allowed = " or ".join(f"{{{n}}}" for n in names) if names else "no placeholder"
                raise _err(self.source, field, f"unknown placeholder {{{name}}}{self.origin}; this text takes "
                           f"{allowed} ({{{{ }}}} for literal braces)")
        return value if names else value.format()

    def paragraphs(self, value: Any, field: str) -> tuple[str, ...]:
        if not isinstance(value, list) or not value:
            raise _err(self.source, field, "missing; expected a list of paragraphs" if value is None
                       else f"expected a non-empty list of paragraphs, got {value!r}")
        return tuple(self.fill(p, f"{field}[{i}]") for i, p in enumerate(value))


def _whole(value: Any, field: str, source: str, *, minimum: int, maximum: int | None = None) -> int:
    if not isinstance(value, int) or isinstance(value, bool) or value < minimum or \
            (maximum is not None and value > maximum):
        rng = f"from {minimum} to {maximum}" if maximum is not None else f">= {minimum}"
        raise _err(source, field, f"expected a whole number {rng}, got {value!r}")
    return value


def _item(data: Any, where: str, texts: _Texts, source: str) -> QuestionnaireItem:
    if not isinstance(data, dict):
        raise _err(source, where, f"expected a table, got {data!r}")
    kind = data.get("type")
    if kind not in ITEM_TYPES:
        raise _err(source, f"{where}.type", f"unknown item type {kind!r}; expected one of {list(ITEM_TYPES)}")
    _table(data, where, source, _ITEM_FIELDS[kind])
    key = data.get("key")
    if not isinstance(key, str) or not key.strip() or any(c in key for c in ",\"\n\r"):
        raise _err(source, f"{where}.key", "missing; expected the item's id (e.g. \"1\")" if key is None
                   else f"expected a non-empty id without commas, quotes or line breaks, got {key!r}")
    text = texts.fill(data.get("text"), f"{where}.text")
    table = data.get("table", "")
    if not isinstance(table, str):
        raise _err(source, f"{where}.table", f"expected the analysis table's key (e.g. \"3.4\"), got {table!r}")
    table_title = texts.fill(data.get("table_title"), f"{where}.table_title", required=bool(table))
    if kind == "choice":
        opts = data.get("options")
        if not isinstance(opts, list) or not opts:
            raise _err(source, f"{where}.options", "missing; expected a list of options" if opts is None
                       else f"expected a non-empty list of options, got {opts!r}")
        options = tuple(texts.fill(o, f"{where}.options[{i}]") for i, o in enumerate(opts))
        dup = [o for o in options if options.count(o) > 1]
        if dup:
            raise _err(source, f"{where}.options", f"duplicate option {dup[0]!r}")
        text_option = data.get("text_option")
        if text_option is not None and text_option not in opts:
            raise _err(source, f"{where}.text_option", f"expected one of the options {list(options)}, "
                       f"got {text_option!r}")
        text_option = None if text_option is None else options[opts.index(text_option)]
        max_chars = _whole(data.get("max_chars", 500), f"{where}.max_chars", source, minimum=1, maximum=100000)
        return QuestionnaireItem(key, kind, text, options, text_option, options, max_chars=max_chars,
                                 table=table, table_title=table_title)
    if kind == "likert":
        points = _whole(data.get("points"), f"{where}.points", source, minimum=2, maximum=9)
        anchors = data.get("anchors")
        if not isinstance(anchors, list) or len(anchors) not in (2, points):
            raise _err(source, f"{where}.anchors", f"expected the labels of the two end points or of all {points} "
                       f"points, got {anchors!r}")
        labels = [texts.fill(a, f"{where}.anchors[{i}]") for i, a in enumerate(anchors)]
        if len(labels) == 2:
            labels = [labels[0]] + [str(i) for i in range(2, points)] + [labels[1]]
        return QuestionnaireItem(key, kind, text, tuple(labels), None, tuple(str(i) for i in range(1, points + 1)),
                                 table=table, table_title=table_title)
    if table:
        raise _err(source, f"{where}.table", f"a {kind} item has no table of answer percentages; only choice "
                   "and likert items do")
    if kind == "number":
        lo = _whole(data.get("min", 0), f"{where}.min", source, minimum=0)
        hi = _whole(data.get("max"), f"{where}.max", source, minimum=lo + 1, maximum=10 ** 9)
        return QuestionnaireItem(key, kind, text, minimum=lo, maximum=hi)
    max_chars = _whole(data.get("max_chars", 2000), f"{where}.max_chars", source, minimum=1, maximum=100000)
    return QuestionnaireItem(key, kind, text, max_chars=max_chars)


def _questionnaire(form: str, data: Any, texts: _Texts, source: str) -> Questionnaire:
    where = f"screens.{form}"
    data = _table(data, where, source, _FIELDS["questionnaire"])
    items = data.get("items")
    if not isinstance(items, list) or not items:
        raise _err(source, f"{where}.items", f"missing; expected one or more [[{where}.items]] tables"
                   if items is None else f"expected [[{where}.items]] tables, got {items!r}")
    out, seen = [], {}
    for i, raw in enumerate(items):
        item = _item(raw, f"{where}.items[{i}]", texts, source)
        if item.key in seen:
            raise _err(source, f"{where}.items[{i}].key",
                       f"duplicate key {item.key!r} (also {where}.items[{seen[item.key]}])")
        seen[item.key] = i
        out.append(item)
    return Questionnaire(form, texts.fill(data.get("title"), f"{where}.title"),
                         texts.fill(data.get("note"), f"{where}.note", required=False), tuple(out))


def _post_video(data: Any, texts: _Texts, source: str, tasks: Mapping[str, tuple[str, ...]],
                older: Any = None) -> tuple[str, tuple]:
    where = "screens.post_video"
    data = _table(data, where, source, _FIELDS["post_video"])
    items = data.get("questions")
    if not isinstance(items, list):
        raise _err(source, f"{where}.questions", f"missing; expected [[{where}.questions]] tables" if items is None
                   else f"expected [[{where}.questions]] tables, got {items!r}")
    if older is not None and not isinstance(older, list):
        raise _err(source, "questions", f"expected [[questions]] tables, got {older!r}")
    # [[questions]], the form before one list (protocol copies in older sessions have it): appended, asked
    # after every video; its keys are new columns
    places = [(f"{where}.questions[{i}]", q, True) for i, q in enumerate(items)] + \
        [(f"questions[{i}]", q, False) for i, q in enumerate(older or [])]
    out, where_of = [], []
    for w, q, own in places:
        q = _table(q, w, source, _POST_FIELDS if own else {"key", "text", "max"})
        key = q.get("key")
        if not isinstance(key, str) or not key.isidentifier() or key in RESERVED_COLUMNS \
                or (not own and key in POST_VIDEO_COLUMNS):
            built_in = f"one of responses.csv's answer columns {list(POST_VIDEO_COLUMNS)} or " if own else ""
            raise _err(source, f"{w}.key", f"expected {built_in}a new column name of letters, digits and '_' (not "
                       f"one of responses.csv's own columns {list(RESERVED_COLUMNS)}), got {key!r}")
        text = texts.fill(q.get("text"), f"{w}.text")
        top = _whole(q.get("max"), f"{w}.max", source, minimum=1, maximum=999)
        tones = q.get("tones", [])
        if not isinstance(tones, list) or any(t not in (0, 1, 2) or isinstance(t, bool) for t in tones):
            raise _err(source, f"{w}.tones", f"expected a list of numbers of pitches out of 0, 1, 2, got {tones!r}")
        on = q.get("tasks", [])
        if not isinstance(on, list) or any(t not in tasks for t in on):
            bad = next((t for t in on if t not in tasks), on) if isinstance(on, list) else on
            raise _err(source, f"{w}.tasks", f"unknown task level {bad!r}; expected some of {list(tasks)}")
        question = PostVideoQuestion(key, text, top, tuple(tones), tuple(on))
        for task, pitches in tasks.items():
            n = len(pitches)
            if not question.asked(task, n):
                continue
            if key in _TONE_COLUMNS and n == 0:
                raise _err(source, f"{w}.tones", f"{key} is asked after task {task!r}, which plays no tones; "
                           "give tones = [1, 2] (or the tasks)" + texts.origin)
            if key in COUNTED_PITCH and COUNTED_PITCH[key] not in pitches:
                other = [k for k, p in COUNTED_PITCH.items() if p in pitches]
                raise _err(source, f"{w}.key", f"{key} counts the {COUNTED_PITCH[key]} tones, but it is asked after "
                           f"task {task!r}, which plays {list(pitches)}{texts.origin}; ask {other[0]} after that "
                           "task (restrict the questions with tones or tasks)")
            twice = [j for j, other in enumerate(out) if other.key == key and other.asked(task, n)]
            if twice:
                raise _err(source, f"{w}.key", f"duplicate key {key!r} for task {task!r} (also "
                           f"{where_of[twice[0]]}); restrict one of them with tones or tasks")
        out.append(question)
        where_of.append(w)
    return texts.fill(data.get("title"), f"{where}.title"), tuple(out)


def parse_screens(screens: Any, *, source: str, targets: Targets, tasks: Mapping[str, tuple[str, ...]],
                  preset: Mapping[str, Any], questions: Any = None) -> Screens:
    """Parse ``[screens]``; None: the preset's (``preset``: the preset file's parsed ``[screens]`` table).

    ``tasks``: task level -> its pitches (which post-video questions it gets, which tone counts they ask).
    ``questions``: the file's ``[[questions]]`` (the older form of post-video questions of new columns),
    appended to ``[screens.post_video]``'s list.
    """
    origin = ""
    if screens is None:
        screens, origin = preset, " (the file has no [screens], so these are the thesis2009 preset's screens)"
    screens = _table(screens, "screens", source, _SCREENS)
    for name in sorted(_SCREENS - {"forms"}):  # [screens.forms] came later: a file without it gets the preset's
        if name not in screens:
            raise _err(source, f"screens.{name}", f"missing; expected a [screens.{name}] table (every screen of "
                       "a protocol with [screens] is given; see docs/protocols.md)")
    t = _Texts(source, targets, origin)
    consent = _table(screens["consent"], "screens.consent", source, _FIELDS["consent"])
    instructions = _table(screens["instructions"], "screens.instructions", source, _FIELDS["instructions"])
    pages = instructions.get("pages")
    if not isinstance(pages, list) or not pages:
        raise _err(source, "screens.instructions.pages", "missing; expected a list of pages, each a list of "
                   "paragraphs" if pages is None else f"expected a non-empty list of pages, got {pages!r}")
    announce = _table(screens["announce"], "screens.announce", source, _FIELDS["announce"])
    examples = _table(screens["examples"], "screens.examples", source, _FIELDS["examples"])
    repeat = _table(screens["repeat"], "screens.repeat", source, _FIELDS["repeat"])
    thanks = _table(screens["thanks"], "screens.thanks", source, _FIELDS["thanks"])
    post_title, post = _post_video(screens["post_video"], t, source, tasks, questions)
    form_texts = _table(screens.get("forms", preset["forms"]), "screens.forms", source, _FIELDS["forms"])
    return Screens(
        consent_title=t.fill(consent.get("title"), "screens.consent.title"),
        consent_text=t.fill(consent.get("text"), "screens.consent.text"),
        consent_agree=t.fill(consent.get("agree"), "screens.consent.agree"),
        instructions_title=t.fill(instructions.get("title"), "screens.instructions.title"),
        instruction_pages=tuple(t.paragraphs(p, f"screens.instructions.pages[{i}]") for i, p in enumerate(pages)),
        examples_title=t.fill(examples.get("title"), "screens.examples.title"),
        examples_hint=t.fill(examples.get("hint"), "screens.examples.hint"),
        examples_visible=t.fill(examples.get("visible"), "screens.examples.visible"),
        examples_combined=t.fill(examples.get("combined"), "screens.examples.combined"),
        repeat_title=t.fill(repeat.get("title"), "screens.repeat.title"),
        repeat_text=t.fill(repeat.get("text"), "screens.repeat.text"),
        repeat_yes=t.fill(repeat.get("yes"), "screens.repeat.yes"),
        repeat_no=t.fill(repeat.get("no"), "screens.repeat.no"),
        announce_title=t.fill(announce.get("title"), "screens.announce.title"),
        announce_no_tones=t.paragraphs(announce.get("no_tones"), "screens.announce.no_tones"),
        announce_one_tone=t.paragraphs(announce.get("one_tone"), "screens.announce.one_tone"),
        announce_two_tones=t.paragraphs(announce.get("two_tones"), "screens.announce.two_tones"),
        reminder=t.fill(announce.get("reminder"), "screens.announce.reminder"),
        announce_hint=t.fill(announce.get("hint"), "screens.announce.hint"),
        questionnaires=tuple(_questionnaire(form, screens[form], t, source) for form in QUESTIONNAIRES),
        post_video_title=post_title, post_video=post,
        thanks_title=t.fill(thanks.get("title"), "screens.thanks.title"),
        thanks_text=t.paragraphs(thanks.get("text"), "screens.thanks.text"),
        thanks_hint=t.fill(thanks.get("hint"), "screens.thanks.hint"),
        forms=FormTexts(**{f: t.template(form_texts.get(f), f"screens.forms.{f}", names)
                           for f, names in FORM_TEXT_PLACEHOLDERS.items()}))


def _key_name(value: Any, field: str, source: str) -> str:
    if not isinstance(value, str) or len(value) != 1 or not value.isprintable() or value.isspace() \
            or value != value.lower():
        raise _err(source, field, f"expected one lower-case character (a key name as pygame gives it: 'z', '/'), "
                   f"got {value!r}")
    return value


def parse_targets(targets: Any, keys: Any, *, source: str, preset: Mapping[str, Any]) -> Targets:
    """Parse ``[[targets]]`` and ``[keys]``; either absent: the preset's (``preset``: the preset file's tables).

    Refuses a key that marks two kinds, and a marking key that is part of the abort chord.
    """
    if targets is None:
        targets = preset["targets"]
    if keys is None:
        keys = preset["keys"]
    keys = _table(keys, "keys", source, _KEYS_FIELDS)
    abort = keys.get("abort")
    parts = abort.split("+") if isinstance(abort, str) else []
    if len(parts) < 2 or parts[0] not in ABORT_MODIFIERS or not all(parts) or len(set(parts)) != len(parts):
        raise _err(source, "keys.abort", f"expected a chord that starts with {' or '.join(ABORT_MODIFIERS)} "
                   f"(e.g. 'ctrl+shift+q': no participant key needs them), got {abort!r}")
    if not isinstance(targets, list) or not targets:
        raise _err(source, "targets", "expected one or more [[targets]] tables")
    out, kinds, owner = [], {}, {}
    for i, item in enumerate(targets):
        where = f"targets[{i}]"
        item = _table(item, where, source, _TARGET_FIELDS)
        texts = {}
        for f in ("kind", "name", "example", "confirmation"):
            v = item.get(f)
            if not isinstance(v, str) or not v.strip():
                raise _err(source, f"{where}.{f}", "missing; expected a text" if v is None
                           else f"expected a non-empty text, got {v!r}")
            texts[f] = v
        kind = texts["kind"]
        if not kind.isidentifier():
            raise _err(source, f"{where}.kind", f"expected the kind as the targets CSVs name it (letters, digits, "
                       f"'_'), got {kind!r}")
        if kind in kinds:
            raise _err(source, f"{where}.kind", f"duplicate kind {kind!r} (also targets[{kinds[kind]}])")
        kinds[kind] = i
        raw = item.get("keys")
        if not isinstance(raw, list) or not raw:
            raise _err(source, f"{where}.keys", "missing; expected a list of keys" if raw is None
                       else f"expected a non-empty list of keys, got {raw!r}")
        for j, k in enumerate(raw):
            k = _key_name(k, f"{where}.keys[{j}]", source)
            if k in owner:
                raise _err(source, f"{where}.keys[{j}]", f"key {k!r} marks two kinds: {kind!r} and "
                           f"{owner[k]!r}; give each key to one kind")
            if k in parts:
                raise _err(source, f"{where}.keys[{j}]", f"key {k!r} is part of the abort chord keys.abort = "
                           f"{abort!r}; choose another key or another chord")
            owner[k] = kind
        out.append(TargetKind(kind, texts["name"], texts["example"], tuple(raw), texts["confirmation"]))
    return Targets(tuple(out), abort)
