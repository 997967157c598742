"""The study's design as data: the protocol file (format ``wisar-protocol/1``, TOML), its one owner.

A protocol declares the factors and their levels (the display conditions, each naming the compose
mode that shows it, and the secondary tasks with their tone pitches), the tone task's settings, the
number of study videos, the counterbalancing (an explicit lookup table such as the thesis' Table
3.1, or a generated Williams design), the training rule and the analysis' fixed terms. Every stage
reads the design from a protocol (``--protocol FILE``; the thesis' study, the preset
``thesis2009``, by default) or from the copy a schedule carries; none keeps its own list of
displays, tasks or video numbers. ``docs/protocols.md`` describes every field.

Read with :func:`load_protocol` (a file or a preset name) or :func:`parse_protocol` (text, e.g.
the copy in ``schedule.json``). Each validation error is one line naming the field, what was
expected and what came.

The compose modes (``visible``, ``ir``, ``side_by_side``, ``combined``) are registered by the
stimuli layer (``stimuli.fusion.modes``); this layer cannot import it, so the loaders take the
registered names as ``modes`` and refuse a level whose mode is not among them. Stages load
protocols through ``stimuli.fusion.modes.read_protocol``, which passes the registry.
"""

from __future__ import annotations

import functools
import hashlib
import math
import tomllib
from collections import Counter
from dataclasses import asdict, dataclass, fields
from itertools import product
from pathlib import Path
from typing import Any, Collection, Mapping

from wisar_common.errors import InputError
from wisar_common.formats.protocol_screens import (POST_VIDEO_COLUMNS, RESERVED_COLUMNS, Screens, Targets, parse_screens,
                                                  parse_targets)

PROTOCOL_FORMAT = "wisar-protocol/1"
#: The shipped presets: name -> file beside this module.
PRESETS = {"thesis2009": Path(__file__).with_name("protocols") / "thesis2009.toml"}
#: The default protocol of every stage.
DEFAULT_PROTOCOL = "thesis2009"
#: Tone pitches; a task plays some of them.
PITCHES = ("high", "low")
#: Ways of counterbalancing (``design.counterbalancing``).
COUNTERBALANCING = ("table", "williams", "latin")
#: Order rules of the study videos (``design.order``): a random permutation per participant (seeded by
#: the run), the set's numbering, or positions rotated per run by a Latin square / a Williams design.
ORDERS = ("random", "fixed", "latin", "williams")
#: How a training pass assigns conditions (``training.cells``): each display level and each task level
#: spread evenly (independently), or every display x task cell.
TRAINING_CELLS = ("spread", "all")

_TOP_KEYS = {"format", "name", "description", "displays", "tasks", "factors", "tones", "design", "training",
             "analysis", "questions", "screens", "targets", "keys"}
#: responses.csv's own columns (its non-answer columns and the built-in answers): a factor may not take one.
_RESPONSE_COLUMNS = frozenset(RESERVED_COLUMNS + POST_VIDEO_COLUMNS)
_LEVEL_KEYS = {"displays": {"key", "code", "label", "colour", "mode", "fusion"},
               "tasks": {"key", "code", "label", "pitches"}}
_DESIGN_KEYS = {"study_videos", "counterbalancing", "order", "table", "allow_unbalanced"}
_TRAINING_KEYS = {"repeat_offer", "videos", "cells", "trials"}
_ANALYSIS_KEYS = {"fixed", "display_order", "task_order"}
_FUSION_KEYS = {"threshold", "alpha", "hue_deg", "flicker_on_s", "flicker_off_s"}
#: The tone settings a factor level may override: those that shape a trial's tone schedule (drawn into
#: schedule.json per trial); the pitches' sound (frequencies, length, loudness) is the session's, ``[tones]``.
TONE_OVERRIDE_KEYS = ("count_min", "count_max", "min_gap_s")
#: What a factor level's ``overrides`` may set: the combined display's fusion settings and the tone schedule's.
OVERRIDE_KEYS = tuple(sorted(_FUSION_KEYS)) + TONE_OVERRIDE_KEYS
_FACTOR_KEYS = {"key", "label", "levels"}
_FACTOR_LEVEL_KEYS = {"key", "code", "label", "colour", "overrides"}
#: Names a factor may not take: the model's other terms and the columns beside it in the session files.
_RESERVED_FACTOR_KEYS = {"display", "task", "video", "position", "run", "participant", "cell", "code", "phase",
                         "trial", "pass", "attempt", "number", "video_id", "kind"}


@dataclass(frozen=True)
class ToneConfig:
    """The tone task's parameters (the protocol's ``[tones]``, recorded in ``schedule.json`` as ``tone_config``).

    The thesis gives none of these numbers ("The number of tones, frequency of
    occurrence, and order of the tones were all random"); the defaults suit
    videos of about a minute. Times are seconds on the video's timeline.

    Attributes
    ----------
    count_min, count_max : int
        Range (inclusive) of the number of tones per trial; ``count_min >= 2``
        so that the two-tone task can play both pitches. Default 4..9.
    min_gap_s : float
        Minimum time between consecutive onsets, default 2.0 s. Must exceed
        ``2 * tone_duration_s``.
    margin_start_s : float
        No onset in the first ``margin_start_s`` seconds of the video (3.0 s).
    margin_end_s : float
        Every tone ends at least ``margin_end_s`` before the video ends (3.0 s).
    max_margin_fraction : float
        For short videos each margin is at most this fraction of the video's
        duration (0.15), so a 3-s test video still gets tones.
    high_hz, low_hz : float
        The two pitches, 1200 Hz and 400 Hz (a factor of three, "easily
        discernable as one is a high pitch and the other is a low pitch",
        Appendix A).
    tone_duration_s : float
        Length of each tone including its ramps (0.2 s).
    ramp_s : float
        Raised-cosine fade-in and fade-out length (0.01 s), against clicks.
    level : float
        Peak amplitude, full scale = 1.0 (0.3).
    """

    count_min: int = 4
    count_max: int = 9
    min_gap_s: float = 2.0
    margin_start_s: float = 3.0
    margin_end_s: float = 3.0
    max_margin_fraction: float = 0.15
    high_hz: float = 1200.0
    low_hz: float = 400.0
    tone_duration_s: float = 0.2
    ramp_s: float = 0.01
    level: float = 0.3

    def __post_init__(self) -> None:
        def bad(name: str, expected: str) -> None:
            raise InputError(f"ToneConfig.{name}: expected {expected}, got {getattr(self, name)!r}")

        for name in ("count_min", "count_max"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool):
                bad(name, "an integer")
        if self.count_min < 2:
            bad("count_min", "at least 2 (the two-tone task plays both pitches)")
        if self.count_max < self.count_min:
            bad("count_max", f"at least count_min = {self.count_min}")
        for name in ("min_gap_s", "high_hz", "low_hz", "tone_duration_s", "ramp_s", "level"):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v) or v <= 0:
                bad(name, "a positive number")
        for name in ("margin_start_s", "margin_end_s"):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v) or v < 0:
                bad(name, "a non-negative number of seconds")
        if not 0 <= self.max_margin_fraction < 0.5:
            bad("max_margin_fraction", "a fraction in [0, 0.5)")
        if self.level > 1:
            bad("level", "a peak amplitude in (0, 1] (1 = full scale)")
        if 2 * self.ramp_s > self.tone_duration_s:
            bad("ramp_s", f"at most half of tone_duration_s = {self.tone_duration_s}")
        if self.min_gap_s <= 2 * self.tone_duration_s:
            bad("min_gap_s", f"more than twice tone_duration_s = {self.tone_duration_s} "
                "(a tone-length silence between tones)")
        if abs(self.high_hz - self.low_hz) < 0.25 * min(self.high_hz, self.low_hz):
            bad("low_hz", f"a pitch clearly different from high_hz = {self.high_hz} (at least 25 % apart)")

    def to_dict(self) -> dict[str, Any]:
        """The fields as a JSON-ready dict (``schedule.json`` ``tone_config``)."""
        return asdict(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "ToneConfig":
        """Rebuild from ``schedule.json``'s ``tone_config``, refusing unknown fields."""
        if not isinstance(data, Mapping):
            raise InputError(f"tone_config: expected an object of ToneConfig fields, got {type(data).__name__}")
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise InputError(f"tone_config: unknown fields {unknown}; expected some of {sorted(known)}")
        return cls(**dict(data))


@dataclass(frozen=True)
class DisplayLevel:
    """One level of the display factor.

    Attributes
    ----------
    key : str
        The name in schedules, session files and tables (``combined``).
    code : str
        One character, the first of a design-table cell code (``C``).
    label : str
        The name in reports (``Combined``).
    colour : str
        Report colour, ``#rrggbb``.
    mode : str
        The registered compose mode that shows it (``stimuli.fusion.modes``).
    fusion : tuple of (str, float)
        Overrides of the stimulus set's fusion settings for this level (``threshold``, ``alpha``,
        ``hue_deg``, ``flicker_on_s``, ``flicker_off_s``), empty for the set's own.
    """

    key: str
    code: str
    label: str
    colour: str
    mode: str
    fusion: tuple[tuple[str, float], ...] = ()


@dataclass(frozen=True)
class TaskLevel:
    """One level of the secondary-task factor: the tone pitches it plays (none, ``high``, or both)."""

    key: str
    code: str
    label: str
    pitches: tuple[str, ...]


@dataclass(frozen=True)
class FactorLevel:
    """One level of an extra factor (``[[factors.levels]]``).

    Attributes
    ----------
    key, code, label, colour : str
        As a display level's: the name in files and tables, one character of the cell code, the name in
        reports, the report colour ``#rrggbb``.
    overrides : tuple of (str, float)
        The per-trial settings this level sets (:data:`OVERRIDE_KEYS`): the combined display's fusion
        settings (``threshold``, ``alpha``, ``hue_deg``, ``flicker_on_s``, ``flicker_off_s``) and the tone
        schedule's (``count_min``, ``count_max``, ``min_gap_s``); empty: the session's own.
    """

    key: str
    code: str
    label: str
    colour: str
    overrides: tuple[tuple[str, float], ...] = ()

    @property
    def fusion(self) -> tuple[tuple[str, float], ...]:
        """The fusion-setting overrides (for :func:`study.composer.combined_settings`)."""
        return tuple((k, v) for k, v in self.overrides if k in _FUSION_KEYS)

    @property
    def tones(self) -> dict[str, float]:
        """The tone-schedule overrides (:class:`ToneConfig` fields)."""
        return {k: v for k, v in self.overrides if k in TONE_OVERRIDE_KEYS}


@dataclass(frozen=True)
class Factor:
    """An extra factor crossed with display and task (``[[factors]]``): its levels override per-trial settings."""

    key: str
    label: str
    levels: tuple[FactorLevel, ...]

    @property
    def level_keys(self) -> tuple[str, ...]:
        return tuple(lv.key for lv in self.levels)

    def level(self, key: str) -> FactorLevel:
        """The level ``key``; :class:`InputError` naming an unknown one (never a fallback)."""
        for lv in self.levels:
            if lv.key == key:
                return lv
        raise InputError(f"level {key!r} is not a level of factor {self.key!r}; its levels are {list(self.level_keys)}")


@dataclass(frozen=True)
class Question:
    """A responses.csv column of the protocol's own: a post-video question whose key is not built in.

    The answer is a whole number 0..``max``, written to responses.csv in the column ``key``. Derived
    from the one list of post-video questions (``Screens.post_video``: ``[screens.post_video]``,
    and the older ``[[questions]]`` appended to it); the first question of each such key.
    """

    key: str
    text: str
    max: int


@dataclass(frozen=True)
class TrainingRule:
    """Which training trials a pass shows (the protocol's ``[training]`` besides ``repeat_offer``).

    Attributes
    ----------
    videos : "all", int or tuple of str
        ``"all"``: every training video of the set; a number ``k``: ``k`` of them, drawn anew per pass;
        ids: those training videos.
    cells : {"spread", "all"}
        ``"spread"``: each display level and each task level spread evenly over the pass, the two
        shuffled independently (the thesis); ``"all"``: every display x task cell equally often.
    trials : int or None
        Trials per pass; None: as few as show every video chosen and every level (``spread``) or
        every cell (``all``) once.
    """

    videos: str | int | tuple[str, ...] = "all"
    cells: str = "spread"
    trials: int | None = None


@dataclass(frozen=True)
class Cell:
    """One condition cell: a display level x a task level (x a level of each extra factor); ``code`` is the
    design table's code (a character per factor: display, task, then the ``[[factors]]`` in order)."""

    display: str
    task: str
    code: str
    #: (factor key, level key) per extra factor, in the protocol's order; empty without ``[[factors]]``.
    factors: tuple[tuple[str, str], ...] = ()


@dataclass(frozen=True)
class Protocol:
    """A parsed, validated protocol (make one with :func:`load_protocol` or :func:`parse_protocol`).

    Attributes
    ----------
    name, description : str
    displays, tasks : tuple of DisplayLevel / TaskLevel
        In the file's order (the order of tables and figures).
    tone_config : ToneConfig
    study_videos : int
        The set's study videos are numbered 1..study_videos.
    counterbalancing : {"table", "williams", "latin"}
    table : tuple of tuple of str
        The design's rows (given, or generated for ``williams``): run ``r`` uses row
        ``r % len(table)``; the cell of video number ``n`` is ``table[row][n - 1]``.
    block_size : int
        Runs in one complete block: ``len(table)``, or with a ``latin``/``williams`` order
        ``len(table) * len(order_rows)`` (every table row with every order row once); a study of a
        multiple of it is balanced.
    allow_unbalanced : bool
    repeat_offer : bool
        Whether the participant is offered another training pass.
    training : TrainingRule
        Which videos and cells a training pass shows, and how many trials.
    order : {"random", "fixed", "latin", "williams"}
        The order rule of the study videos (``design.order``).
    order_rows : tuple of tuple of int
        For ``latin`` and ``williams``: the video numbers in viewing order, one row per order
        (run ``r`` uses row ``(r // len(table)) % len(order_rows)``, :meth:`order_row`); empty otherwise.
    fixed : str
        The mixed model's fixed part (a formula).
    questions : tuple of Question
        The responses.csv columns the post-video questions add (``screens.post_video_columns``),
        each with its first question; which questions are asked is ``screens.post_video``.
    display_order, task_order : tuple of str
        The order of the levels in tables and figures (``[analysis]``; default the file's order).
    text : str
        The file's text, as read (copied into schedule.json and session.json).
    sha256 : str
        SHA-256 of ``text`` (UTF-8).
    source : str
        Where it came from (a path or ``preset thesis2009``), for messages.
    screens : Screens
        Every text the participant reads (``[screens]``, :mod:`wisar_common.formats.protocol_screens`).
    targets : Targets
        The target kinds, their words and keys, and the abort chord (``[[targets]]``, ``[keys]``).
    """

    name: str
    description: str
    displays: tuple[DisplayLevel, ...]
    tasks: tuple[TaskLevel, ...]
    tone_config: ToneConfig
    study_videos: int
    counterbalancing: str
    table: tuple[tuple[str, ...], ...]
    block_size: int
    allow_unbalanced: bool
    repeat_offer: bool
    fixed: str
    questions: tuple[Question, ...]
    display_order: tuple[str, ...]
    task_order: tuple[str, ...]
    text: str
    sha256: str
    source: str
    screens: Screens
    targets: Targets
    # the design's order and training rules (defaults: the thesis')
    training: TrainingRule = TrainingRule()
    order: str = "random"
    order_rows: tuple[tuple[int, ...], ...] = ()
    #: The extra factors (``[[factors]]``), crossed with display and task; empty in the thesis.
    factors: tuple[Factor, ...] = ()

    @property
    def cells(self) -> tuple[Cell, ...]:
        """Every display x task (x factor level) cell, displays outer, in the file's order."""
        return _cells(self.displays, self.tasks, self.factors)

    @property
    def factor_keys(self) -> tuple[str, ...]:
        return tuple(f.key for f in self.factors)

    def factor(self, key: str) -> Factor:
        """The extra factor ``key``; :class:`InputError` naming an unknown one."""
        for f in self.factors:
            if f.key == key:
                return f
        raise InputError(f"factor {key!r} is not a factor of protocol {self.name!r}; its factors are "
                         f"{list(self.factor_keys)}")

    def factor_levels(self, levels: Mapping[str, str] | None) -> tuple[FactorLevel, ...]:
        """The :class:`FactorLevel` of each extra factor named in ``levels`` (factor key -> level key).

        Raises
        ------
        InputError
            For a factor missing from ``levels``, one the protocol does not have, or an unknown level.
        """
        levels = dict(levels or {})
        extra = sorted(set(levels) - set(self.factor_keys))
        if extra:
            raise InputError(f"factor {extra[0]!r} is not a factor of protocol {self.name!r}; its factors are "
                             f"{list(self.factor_keys)}")
        missing = [f.key for f in self.factors if f.key not in levels]
        if missing:
            raise InputError(f"no level of factor {missing[0]!r} given (protocol {self.name!r} crosses its "
                             f"factors {list(self.factor_keys)} with display and task)")
        return tuple(f.level(levels[f.key]) for f in self.factors)

    def trial_tone_config(self, levels: Mapping[str, str] | None, base: ToneConfig | None = None) -> ToneConfig:
        """The tone settings of a trial at ``levels`` (factor key -> level key): ``base`` (default ``[tones]``)
        with the levels' tone overrides."""
        base = self.tone_config if base is None else base
        over = {k: v for lv in self.factor_levels(levels) for k, v in lv.tones.items()}
        if not over:
            return base
        over = {k: int(v) if k in ("count_min", "count_max") else v for k, v in over.items()}
        return ToneConfig.from_dict(dict(base.to_dict(), **over))

    @property
    def display_keys(self) -> tuple[str, ...]:
        return tuple(d.key for d in self.displays)

    @property
    def task_keys(self) -> tuple[str, ...]:
        return tuple(t.key for t in self.tasks)

    def cell(self, code: str) -> Cell:
        """The cell of a design-table code; :class:`InputError` naming an unknown one."""
        for c in self.cells:
            if c.code == code:
                return c
        raise InputError(f"{self.source}: cell code {code!r} is not one of {[c.code for c in self.cells]}")

    def display(self, key: str) -> DisplayLevel:
        """The display level ``key``; :class:`InputError` naming an unknown one (never a fallback)."""
        for d in self.displays:
            if d.key == key:
                return d
        raise InputError(f"display {key!r} is not a level of protocol {self.name!r}; "
                         f"its displays are {list(self.display_keys)}")

    def task(self, key: str) -> TaskLevel:
        """The task level ``key``; :class:`InputError` naming an unknown one."""
        for t in self.tasks:
            if t.key == key:
                return t
        raise InputError(f"task {key!r} is not a level of protocol {self.name!r}; its tasks are {list(self.task_keys)}")

    def row(self, run: int) -> int:
        """The design table's row of run ``run`` (``run % len(table)``)."""
        return int(run) % len(self.table)

    def block_row(self, run: int) -> int:
        """Run ``run``'s place in its block (``run % block_size``): the table row and the order row together."""
        return int(run) % self.block_size

    def video_order(self, run: int) -> tuple[int, ...] | None:
        """The study video numbers in viewing order for run ``run``; None for the ``random`` order rule."""
        if self.order == "fixed":
            return tuple(range(1, self.study_videos + 1))
        if self.order_rows:
            return self.order_rows[self.order_row(run)]
        return None

    def order_row(self, run: int) -> int:
        """The order row of run ``run``: ``(run // len(table)) % len(order_rows)``, 0 without order rows.

        Each order row is used with every design-table row in turn, so over a block (``len(table) x
        len(order_rows)`` runs) every pair of a table row and an order row occurs once: videos x
        positions, cells x positions and videos x cells are all balanced.
        """
        return (int(run) // len(self.table)) % len(self.order_rows) if self.order_rows else 0

    def balance(self) -> "Balance":
        """How often each cell is seen per participant and per block (:class:`Balance`)."""
        return balance_of(self.table, [c.code for c in self.cells])

    def to_record(self) -> dict[str, str]:
        """What schedule.json and session.json keep of it: ``{"name", "sha256", "text"}``."""
        return {"name": self.name, "sha256": self.sha256, "text": self.text}


@dataclass(frozen=True)
class Balance:
    """The balance of a design table.

    Attributes
    ----------
    per_row : tuple of dict
        Per design row (participant), cell code -> how often it is seen.
    per_column : tuple of dict
        Per video number (column), cell code -> in how many rows of a block it is seen.
    problems : tuple of str
        What is unbalanced, one line each (empty when balanced).
    """

    per_row: tuple[dict[str, int], ...]
    per_column: tuple[dict[str, int], ...]
    problems: tuple[str, ...]

    @property
    def balanced(self) -> bool:
        return not self.problems


def balance_of(table, codes) -> Balance:
    """Count each cell per row and per column of ``table``; list what is unbalanced.

    Balanced means: every row holds every cell equally often (each participant sees each cell
    equally often) and every column holds every cell equally often over the rows (over one block,
    every video is seen in every cell equally often).
    """
    per_row = tuple({c: Counter(row)[c] for c in codes} for row in table)
    cols = list(zip(*table)) if table else []
    per_column = tuple({c: Counter(col)[c] for c in codes} for col in cols)
    problems = []
    for i, counts in enumerate(per_row):
        if len(set(counts.values())) > 1:
            problems.append(f"row {i}: cells seen unequally often {counts}")
    for j, counts in enumerate(per_column):
        if len(set(counts.values())) > 1:
            problems.append(f"video {j + 1}: cells seen unequally often over a block {counts}")
    return Balance(per_row, per_column, tuple(problems))


def _cells(displays, tasks, factors) -> tuple[Cell, ...]:
    """The product of the levels: display outer, then task, then each extra factor in order."""
    out = []
    for combo in product(displays, tasks, *(f.levels for f in factors)):
        d, t, rest = combo[0], combo[1], combo[2:]
        out.append(Cell(d.key, t.key, "".join(lv.code for lv in combo),
                        tuple((f.key, lv.key) for f, lv in zip(factors, rest))))
    return tuple(out)


def williams_rows(n: int) -> list[list[int]]:
    """A Williams design over ``n`` treatments: rows of treatment indices 0..n-1.

    Each row is a permutation; every treatment is in every column once per ``n`` rows (a Latin
    square), and every ordered pair of neighbours occurs once (``n`` even: ``n`` rows) or, for odd
    ``n``, the square and its mirror image (``2n`` rows) together give each pair twice. The
    standard construction (Williams 1949; e.g. Bradley 1958): first row 0, 1, n-1, 2, n-2, ...,
    row ``i`` adds ``i`` mod ``n``. Written out because neither numpy nor scipy has it.
    """
    first, lo, hi = [0], 1, n - 1
    while len(first) < n:
        first.append(lo)
        lo += 1
        if len(first) < n:
            first.append(hi)
            hi -= 1
    rows = [[(x + i) % n for x in first] for i in range(n)]
    if n % 2:
        rows += [row[::-1] for row in rows]
    return rows


def _err(source: str, field: str, message: str) -> InputError:
    return InputError(f"{source}: {field}: {message}")


def _text(data: Mapping, key: str, where: str, source: str, *, required: bool = True) -> str:
    value = data.get(key)
    if value is None and not required:
        return ""
    if not isinstance(value, str) or not value.strip():
        raise _err(source, f"{where}.{key}" if where else key,
                   f"expected a non-empty text, got {value!r}" if key in data else "missing; expected a text")
    return value


def _unknown(data: Mapping, known: set, where: str, source: str) -> None:
    extra = sorted(set(data) - known)
    if extra:
        raise _err(source, f"{where}.{extra[0]}" if where else extra[0],
                   f"unknown field; expected some of {sorted(known)}")


def _levels(doc: Mapping, name: str, source: str, modes: Collection[str] | None) -> tuple:
    items = doc.get(name)
    if not isinstance(items, list) or not items:
        raise _err(source, name, f"missing; expected one or more [[{name}]] tables")
    out, seen_keys, seen_codes = [], {}, {}
    for i, item in enumerate(items):
        where = f"{name}[{i}]"
        if not isinstance(item, dict):
            raise _err(source, where, f"expected a table, got {item!r}")
        _unknown(item, _LEVEL_KEYS[name], where, source)
        key, code, label = _key_code_label(item, where, name, i, seen_keys, seen_codes, source)
        if name == "displays":
            colour = _colour(item, where, source)
            mode = _text(item, "mode", where, source)
            if modes is not None and mode not in modes:
                raise _err(source, f"{where}.mode", f"unknown compose mode {mode!r}; expected one of {sorted(modes)}")
            fusion = _number_map(item.get("fusion", {}), _FUSION_KEYS, f"{where}.fusion", source)
            out.append(DisplayLevel(key, code, label, colour, mode, fusion))
        else:
            pitches = item.get("pitches")
            if not isinstance(pitches, list) or any(p not in PITCHES for p in pitches) or \
                    len(set(pitches)) != len(pitches):
                raise _err(source, f"{where}.pitches",
                           f"expected a list of distinct pitches out of {list(PITCHES)} (may be empty), got {pitches!r}")
            out.append(TaskLevel(key, code, label, tuple(pitches)))
    return tuple(out)


def _key_code_label(item: Mapping, where: str, table: str, index: int, seen_keys: dict, seen_codes: dict,
                    source: str) -> tuple[str, str, str]:
    """A level's ``key`` (a name, unique in ``table``), ``code`` (one letter or digit, unique) and ``label``;
    records the key and code in ``seen_keys`` / ``seen_codes`` (value -> index)."""
    key = _text(item, "key", where, source)
    if not key.isidentifier():
        raise _err(source, f"{where}.key", f"expected a name of letters, digits and '_', got {key!r}")
    if key in seen_keys:
        raise _err(source, f"{where}.key", f"duplicate key {key!r} (also {table}[{seen_keys[key]}])")
    seen_keys[key] = index
    code = _text(item, "code", where, source)
    if len(code) != 1 or not code.isalnum():
        raise _err(source, f"{where}.code", f"expected one letter or digit, got {code!r}")
    if code in seen_codes:
        raise _err(source, f"{where}.code", f"duplicate code {code!r} (also {table}[{seen_codes[code]}])")
    seen_codes[code] = index
    return key, code, _text(item, "label", where, source)


def _number_map(value: Any, keys, field: str, source: str) -> tuple[tuple[str, float], ...]:
    """A table of numbers whose names are out of ``keys`` (a level's ``fusion`` or ``overrides``)."""
    if not isinstance(value, dict):
        raise _err(source, field, f"expected a table of settings, got {value!r}")
    _unknown(value, set(keys), field, source)
    for k, v in value.items():
        if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v):
            raise _err(source, f"{field}.{k}", f"expected a number, got {v!r}")
    return tuple((k, float(v)) for k, v in value.items())


def _factors(items: Any, displays, tasks, source: str) -> tuple[Factor, ...]:
    """``[[factors]]``: each an extra factor whose levels override per-trial settings (docs/protocols.md)."""
    if not isinstance(items, list):
        raise _err(source, "factors", f"expected [[factors]] tables, got {items!r}")
    out, seen = [], {}
    for i, item in enumerate(items):
        where = f"factors[{i}]"
        if not isinstance(item, dict):
            raise _err(source, where, f"expected a table, got {item!r}")
        _unknown(item, _FACTOR_KEYS, where, source)
        key = _text(item, "key", where, source)
        if not key.isidentifier() or key in _RESERVED_FACTOR_KEYS | _RESPONSE_COLUMNS:
            raise _err(source, f"{where}.key", f"expected a new name of letters, digits and '_' (not a model term "
                       f"or a column of the session files: {sorted(_RESERVED_FACTOR_KEYS)}), got {key!r}")
        if key in seen:
            raise _err(source, f"{where}.key", f"duplicate key {key!r} (also factors[{seen[key]}])")
        seen[key] = i
        label = _text(item, "label", where, source)
        levels_in = item.get("levels")
        if not isinstance(levels_in, list) or len(levels_in) < 2:
            raise _err(source, f"{where}.levels", f"expected two or more [[factors.levels]] tables, got {levels_in!r}")
        levels, keys, codes = [], {}, {}
        for j, lv in enumerate(levels_in):
            lw = f"{where}.levels[{j}]"
            if not isinstance(lv, dict):
                raise _err(source, lw, f"expected a table, got {lv!r}")
            _unknown(lv, _FACTOR_LEVEL_KEYS, lw, source)
            lkey, code, llabel = _key_code_label(lv, lw, f"{where}.levels", j, keys, codes, source)
            colour = _colour(lv, lw, source)
            overrides = _number_map(lv.get("overrides", {}), OVERRIDE_KEYS, f"{lw}.overrides", source)
            for k, v in overrides:
                if k in _FUSION_KEYS:
                    if not any(d.mode == "combined" for d in displays):
                        raise _err(source, f"{lw}.overrides.{k}", "a fusion setting, but no display level has "
                                   "mode = \"combined\", so it can apply to no trial; add a combined display level "
                                   "or remove the override")
                    both = [d.key for d in displays if any(dk == k for dk, _ in d.fusion)]
                    if both:
                        raise _err(source, f"{lw}.overrides.{k}", f"also set by display level {both[0]!r}'s fusion; "
                                   "set it in one place")
                elif not any(t.pitches for t in tasks):
                    raise _err(source, f"{lw}.overrides.{k}", "a tone setting, but no task level plays tones, so "
                               "it can apply to no trial; remove the override")
                elif k in ("count_min", "count_max") and (v != int(v) or v < 2):
                    raise _err(source, f"{lw}.overrides.{k}", f"expected a whole number of tones >= 2, got {v!r}")
            levels.append(FactorLevel(lkey, code, llabel, colour, overrides))
        if not any(lv.overrides for lv in levels):
            raise _err(source, f"{where}.levels", f"no level of factor {key!r} overrides anything, so its levels "
                       "cannot differ on screen or in sound; give a level overrides")
        out.append(Factor(key, label, tuple(levels)))
    return tuple(out)


def _colour(item: Mapping, where: str, source: str) -> str:
    colour = _text(item, "colour", where, source)
    if len(colour) != 7 or colour[0] != "#" or any(ch not in "0123456789abcdefABCDEF" for ch in colour[1:]):
        raise _err(source, f"{where}.colour", f"expected a colour '#rrggbb', got {colour!r}")
    return colour


def _int(value: Any, field: str, source: str, *, minimum: int) -> int:
    if not isinstance(value, int) or isinstance(value, bool) or value < minimum:
        raise _err(source, field, f"expected a whole number >= {minimum}, got {value!r}")
    return value


def _order_rule(design: Mapping, n_videos: int, source: str) -> tuple[str, tuple[tuple[int, ...], ...]]:
    """``design.order`` and, for ``latin``/``williams``, its rows of video numbers in viewing order.

    ``latin``: the cyclic Latin square, row ``k`` = videos ``k+1, k+2, ..., n, 1, ..., k`` (each video in
    each position once per ``n`` runs). ``williams``: :func:`williams_rows` over the videos (also each
    ordered pair of consecutive videos equally often: ``n`` rows for an even ``n``, ``2n`` for an odd).
    """
    order = design.get("order", "random")
    if order not in ORDERS:
        raise _err(source, "design.order", f"expected one of {list(ORDERS)} (random: a seeded random order per "
                   f"participant; fixed: the set's numbering; latin/williams: positions rotated per run), got {order!r}")
    if order == "latin":
        rows = tuple(tuple((k + p) % n_videos + 1 for p in range(n_videos)) for k in range(n_videos))
    elif order == "williams":
        rows = tuple(tuple(v + 1 for v in row) for row in williams_rows(n_videos))
    else:
        rows = ()
    return order, rows


def _training_rule(training: Mapping, n_displays: int, n_tasks: int, source: str, *,
                   factor_levels=()) -> TrainingRule:
    """``[training]``'s ``videos``, ``cells`` and ``trials`` (``repeat_offer`` is read beside it)."""
    videos = training.get("videos", "all")
    if isinstance(videos, list):
        if not videos or any(not isinstance(v, str) or not v.strip() for v in videos):
            raise _err(source, "training.videos", f"expected \"all\", a number of videos or a list of training "
                       f"video ids, got {videos!r}")
        twice = [v for v, k in Counter(videos).items() if k > 1]
        if twice:
            raise _err(source, "training.videos", f"names {twice[0]!r} twice; name each training video once")
        videos = tuple(videos)
    elif videos != "all":
        if not isinstance(videos, int) or isinstance(videos, bool) or videos < 1:
            raise _err(source, "training.videos", f"expected \"all\", a number of videos >= 1 or a list of "
                       f"training video ids, got {videos!r}")
    cells = training.get("cells", "spread")
    if cells not in TRAINING_CELLS:
        raise _err(source, "training.cells", f"expected one of {list(TRAINING_CELLS)} (spread: each display and "
                   f"each task level evenly; all: every display x task cell), got {cells!r}")
    trials = training.get("trials")
    if trials is not None:
        trials = _int(trials, "training.trials", source, minimum=1)
        need = math.prod((n_displays, n_tasks, *factor_levels)) if cells == "all" else \
            max(n_displays, n_tasks, *factor_levels)
        what = ("display x task cell" if cells == "all" else "display and task level") if not factor_levels \
            else ("cell" if cells == "all" else "level of every factor")
        if trials < need:
            raise _err(source, "training.trials", f"{trials} trials cannot show each {what} once per pass "
                       f"(training.cells = {cells!r}); expected at least {need}")
        shown = len(videos) if isinstance(videos, tuple) else videos if isinstance(videos, int) else None
        if shown is not None and trials < shown:
            raise _err(source, "training.trials", f"{trials} trials cannot show the {shown} training videos of "
                       f"training.videos once per pass; expected at least {shown}")
    return TrainingRule(videos=videos, cells=cells, trials=trials)


def parse_protocol(text: str, *, source: str = "protocol", modes: Collection[str] | None = None,
                   allow_unbalanced: bool = False) -> Protocol:
    """Parse and validate a protocol's TOML text.

    Parameters
    ----------
    text : str
        The file's text (UTF-8 decoded).
    source : str
        Named first in every error message (the file's path).
    modes : collection of str, optional
        The registered compose modes; a display level's ``mode`` must be one of them. None skips
        that check (reading the copy a schedule carries, whose modes were checked when it was made).
    allow_unbalanced : bool
        Accept an unbalanced design although the file does not say ``design.allow_unbalanced =
        true`` (``wisar protocol check --allow-unbalanced``, which then lists what is unbalanced).

    Returns
    -------
    Protocol

    Raises
    ------
    InputError
        One line naming ``source`` and the field: not TOML, another format, an unknown field or
        mode, a duplicate key or code, a missing text, too few videos for the design, a cell the
        table never schedules, a table row of the wrong length or with an unknown code, an
        unbalanced design without ``design.allow_unbalanced = true``.
    """
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{source}: not a valid TOML file ({exc}); see docs/protocols.md") from None
    fmt = doc.get("format")
    if fmt != PROTOCOL_FORMAT:
        raise _err(source, "format", f"expected {PROTOCOL_FORMAT!r}, got {fmt!r}")
    _unknown(doc, _TOP_KEYS, "", source)
    name = _text(doc, "name", "", source)
    description = _text(doc, "description", "", source, required=False)
    displays = _levels(doc, "displays", source, modes)
    tasks = _levels(doc, "tasks", source, modes)
    factors = _factors(doc.get("factors", []), displays, tasks, source)
    tones = doc.get("tones", {})
    if not isinstance(tones, dict):
        raise _err(source, "tones", f"expected a table of tone settings, got {tones!r}")
    try:
        tone_config = ToneConfig.from_dict(tones)
    except InputError as exc:
        raise _err(source, "tones", str(exc)) from None

    design = doc.get("design")
    if not isinstance(design, dict):
        raise _err(source, "design", "missing; expected a [design] table")
    _unknown(design, _DESIGN_KEYS, "design", source)
    n_videos = _int(design.get("study_videos"), "design.study_videos", source, minimum=1)
    codes = [c.code for c in _cells(displays, tasks, factors)]
    if n_videos < len(codes):
        raise _err(source, "design.study_videos",
                   f"{n_videos} videos are too few for the design's {len(codes)} cells {codes}; "
                   f"each participant must see each cell at least once (at least {len(codes)} videos)")
    order_rule, order_rows = _order_rule(design, n_videos, source)
    file_allows = design.get("allow_unbalanced", False)
    if not isinstance(file_allows, bool):
        raise _err(source, "design.allow_unbalanced", f"expected true or false, got {file_allows!r}")
    allow_unbalanced = file_allows or allow_unbalanced
    kind = design.get("counterbalancing")
    if kind not in COUNTERBALANCING:
        raise _err(source, "design.counterbalancing", f"expected one of {list(COUNTERBALANCING)}, got {kind!r}")
    if kind == "table":
        table = design.get("table")
        if not isinstance(table, list) or not table:
            raise _err(source, "design.table", "missing; expected a list of rows of cell codes "
                       "(counterbalancing = 'table')")
        for i, row in enumerate(table):
            if not isinstance(row, list) or len(row) != n_videos:
                raise _err(source, f"design.table[{i}]", f"expected {n_videos} cell codes (design.study_videos), "
                           f"got {row!r}")
            for j, code in enumerate(row):
                if code not in codes:
                    raise _err(source, f"design.table[{i}][{j}]", f"unknown cell code {code!r}; expected one of {codes}")
        rows = tuple(tuple(row) for row in table)
    else:
        what = {"williams": "Williams design", "latin": "Latin square"}[kind]
        if "table" in design:
            raise _err(source, "design.table", f"given with counterbalancing = '{kind}', which generates it; "
                       "remove one of them")
        if n_videos % len(codes):
            raise _err(source, "design.study_videos", f"a {what} over {len(codes)} cells needs a multiple "
                       f"of {len(codes)} videos, got {n_videos}")
        # latin: the cyclic square, row i = cells i, i+1, ... (each cell in each column once per len(codes) rows)
        squares = williams_rows(len(codes)) if kind == "williams" else \
            [[(i + j) % len(codes) for j in range(len(codes))] for i in range(len(codes))]
        rows = tuple(tuple(codes[w[(n - 1) % len(codes)]] for n in range(1, n_videos + 1)) for w in squares)
    for i, f in enumerate(factors):
        for j, lv in enumerate(f.levels):
            if not any(code[2 + i] == lv.code for row in rows for code in row):
                raise _err(source, f"factors[{i}].levels[{j}]", f"level {lv.key!r} of factor {f.key!r} is never "
                           "scheduled by design.table; every level must appear")
    never = [c for c in codes if not any(c in row for row in rows)]
    if never:
        raise _err(source, "design.table", f"cell {never[0]} is never scheduled; every cell {codes} must appear")
    bal = balance_of(rows, codes)
    if not bal.balanced and not allow_unbalanced:
        raise _err(source, "design.table", f"unbalanced: {bal.problems[0]} (and {len(bal.problems) - 1} more); "
                   "fix the table, or set design.allow_unbalanced = true")

    training = doc.get("training", {})
    if not isinstance(training, dict):
        raise _err(source, "training", f"expected a table, got {training!r}")
    _unknown(training, _TRAINING_KEYS, "training", source)
    repeat_offer = training.get("repeat_offer", True)
    if not isinstance(repeat_offer, bool):
        raise _err(source, "training.repeat_offer", f"expected true or false, got {repeat_offer!r}")
    training_rule = _training_rule(training, len(displays), len(tasks), source,
                                   factor_levels=[len(f.levels) for f in factors])
    analysis = doc.get("analysis", {})
    if not isinstance(analysis, dict):
        raise _err(source, "analysis", f"expected a table, got {analysis!r}")
    _unknown(analysis, _ANALYSIS_KEYS, "analysis", source)
    fixed = analysis.get("fixed", " * ".join(("display", "task") + tuple(f.key for f in factors)) + " + video + position")
    if not isinstance(fixed, str) or not fixed.strip():
        raise _err(source, "analysis.fixed", f"expected a model formula's fixed part, got {fixed!r}")
    terms = {t.strip() for part in fixed.replace("*", "+").replace(":", "+").split("+") for t in [part] if t.strip()}
    known_terms = ("display", "task") + tuple(f.key for f in factors) + ("video", "position")
    unknown_terms = sorted(terms - set(known_terms))
    if unknown_terms:
        raise _err(source, "analysis.fixed", f"unknown term {unknown_terms[0]!r}; expected terms of "
                   + ", ".join(known_terms))
    if order_rule == "fixed" and {"video", "position"} <= terms:
        raise _err(source, "analysis.fixed", "has both 'video' and 'position', but with design.order = 'fixed' "
                   "every participant sees video n at position n, so the two terms are the same; drop one of "
                   "them, or choose another design.order")
    targets = parse_targets(doc.get("targets"), doc.get("keys"), source=source, preset=_preset_doc())
    screens = parse_screens(doc.get("screens"), source=source, targets=targets,
                            tasks={t.key: t.pitches for t in tasks}, preset=_preset_doc()["screens"],
                            questions=doc.get("questions"))
    first = {}
    for q in screens.post_video:  # the columns the one list of post-video questions adds
        if q.new_column:
            first.setdefault(q.key, Question(q.key, q.text, q.max))
    questions = tuple(first.values())
    factor_keys = {f.key: i for i, f in enumerate(factors)}
    for q in questions:
        if q.key in factor_keys:
            raise _err(source, f"factors[{factor_keys[q.key]}].key", f"{q.key!r} is also a post-video question's key "
                       "(a column of responses.csv); rename one of them")
    orders = {}
    for field_name, levels in (("display_order", displays), ("task_order", tasks)):
        keys = [lv.key for lv in levels]
        order = analysis.get(field_name, keys)
        if not isinstance(order, list) or sorted(map(str, order)) != sorted(keys):
            raise _err(source, f"analysis.{field_name}", f"expected each of {keys} once, in the order of the "
                       f"tables, got {order!r}")
        orders[field_name] = tuple(order)
    return Protocol(name=name, description=description, displays=displays, tasks=tasks, tone_config=tone_config,
                    study_videos=n_videos, counterbalancing=kind, table=rows,
                    block_size=len(rows) * (len(order_rows) or 1),
                    allow_unbalanced=allow_unbalanced, repeat_offer=repeat_offer, fixed=fixed,
                    questions=questions, text=text, **orders, screens=screens, targets=targets,
                    sha256=hashlib.sha256(text.encode("utf-8")).hexdigest(), source=source,
                    training=training_rule, order=order_rule, order_rows=order_rows, factors=factors)


@functools.lru_cache(maxsize=1)
def _preset_doc() -> dict[str, Any]:
    """The preset ``thesis2009`` as parsed TOML: the screens and targets of a file that gives none."""
    return tomllib.loads(PRESETS[DEFAULT_PROTOCOL].read_text(encoding="utf-8"))


def protocol_text(spec: str | Path | None = None) -> tuple[str, str]:
    """The text of a protocol and where it came from: a preset name, a file, or None (the default preset).

    Raises
    ------
    InputError
        For a file that does not exist or is not UTF-8.
    """
    if spec is None:
        spec = DEFAULT_PROTOCOL
    if isinstance(spec, str) and spec in PRESETS:
        return PRESETS[spec].read_text(encoding="utf-8"), f"preset {spec}"
    path = Path(spec)
    if not path.is_file():
        raise InputError(f"{path}: protocol file not found; give a wisar-protocol/1 TOML file or one of the presets "
                         f"{sorted(PRESETS)} (wisar protocol init FILE --from thesis2009 writes one)")
    try:
        return path.read_text(encoding="utf-8"), str(path)
    except UnicodeDecodeError as exc:
        raise InputError(f"{path}: not UTF-8 text ({exc.reason} at byte {exc.start}); save the protocol as UTF-8") from None
    except OSError as exc:
        raise InputError(f"{path}: cannot read the protocol ({exc.strerror})") from None


def load_protocol(spec: str | Path | None = None, *, modes: Collection[str] | None = None) -> Protocol:
    """Read and validate a protocol: a preset name (``thesis2009``), a file path, or None (the default preset).

    ``modes`` as in :func:`parse_protocol`.
    """
    text, source = protocol_text(spec)
    return parse_protocol(text, source=source, modes=modes)


@functools.lru_cache(maxsize=1)
def preset_targets() -> Targets:
    """The preset ``thesis2009``'s targets and keys, for callers given none (tests, benchmarks, the rig check)."""
    return load_protocol(DEFAULT_PROTOCOL).targets


@functools.lru_cache(maxsize=1)
def preset_screens() -> Screens:
    """The preset ``thesis2009``'s screens, for callers given none (a form made outside a session, tests)."""
    return load_protocol(DEFAULT_PROTOCOL).screens


def protocol_from_record(record: Mapping[str, Any] | None, *, source: str) -> Protocol:
    """The protocol a schedule.json or session.json carries (``{"name", "sha256", "text"}``).

    A file written before protocols existed carries none: it was made with the thesis' design,
    which the preset ``thesis2009`` is, and that is returned. The text's SHA-256 must match.
    """
    if record is None:
        return load_protocol(DEFAULT_PROTOCOL)
    if not isinstance(record, Mapping) or not isinstance(record.get("text"), str):
        raise InputError(f"{source}: field 'protocol' must be {{'name', 'sha256', 'text'}}, got {record!r}")
    text = record["text"]
    digest = hashlib.sha256(text.encode("utf-8")).hexdigest()
    if record.get("sha256") != digest:
        raise InputError(f"{source}: protocol.sha256 {record.get('sha256')!r} does not match its text ({digest}); "
                         "the file was edited")
    return parse_protocol(text, source=f"{source} (protocol {record.get('name')!r})")


def balance_text(protocol: Protocol) -> str:
    """The design's balance as text: the table, per row the count of each cell, per video the cells over a block."""
    codes = [c.code for c in protocol.cells]
    bal = protocol.balance()
    width = max(4, max(len(c) for c in codes) + 2)
    by_factor = "".join(f" x {len(f.levels)} {f.key}" for f in protocol.factors)
    lines = [f"protocol {protocol.name}: {len(protocol.displays)} displays x {len(protocol.tasks)} tasks{by_factor} = "
             f"{len(codes)} cells, {protocol.study_videos} study videos, counterbalancing {protocol.counterbalancing}, "
             f"block size {protocol.block_size} runs",
             "", "design table (row = run % block size; column = video number):",
             "row " + "".join(str(n).rjust(width) for n in range(1, protocol.study_videos + 1))]
    for i, row in enumerate(protocol.table):
        lines.append(f"{i:<4}" + "".join(c.rjust(width) for c in row))
    lines += ["", "per participant (row): how often each cell is seen",
              "row " + "".join(c.rjust(width) for c in codes)]
    for i, counts in enumerate(bal.per_row):
        lines.append(f"{i:<4}" + "".join(str(counts[c]).rjust(width) for c in codes))
    lines += ["", f"per block of {len(protocol.table)} runs (the table's rows): video x cell counts",
              "video" + "".join(c.rjust(width) for c in codes)]
    for j, counts in enumerate(bal.per_column):
        lines.append(f"{j + 1:<5}" + "".join(str(counts[c]).rjust(width) for c in codes))
    lines += _factor_balance_lines(protocol)
    lines.append("")
    lines.append("balanced" if bal.balanced else "UNBALANCED:\n  " + "\n  ".join(bal.problems))
    lines += ["", position_text(protocol)]
    return "\n".join(lines)


def _factor_balance_lines(protocol: Protocol) -> list[str]:
    """Per extra factor: how often each participant (row) and each video over a block sees each of its levels."""
    lines = []
    for k, f in enumerate(protocol.factors):
        pos = 2 + k  # the factor's character in a cell code
        width = max(6, max(len(lv.key) for lv in f.levels) + 2)
        head = "".join(lv.key.rjust(width) for lv in f.levels)
        lines += ["", f"factor {f.key} per participant (row): how often each level is seen", "row  " + head]
        for i, row in enumerate(protocol.table):
            n = Counter(code[pos] for code in row)
            lines.append(f"{i:<5}" + "".join(str(n[lv.code]).rjust(width) for lv in f.levels))
        lines += [f"factor {f.key} per block of {len(protocol.table)} runs: video x level counts", "video" + head]
        for j, col in enumerate(zip(*protocol.table)):
            n = Counter(code[pos] for code in col)
            lines.append(f"{j + 1:<5}" + "".join(str(n[lv.code]).rjust(width) for lv in f.levels))
    return lines


@dataclass(frozen=True)
class PositionBalance:
    """Where the videos and cells fall in the viewing order over one block of runs (``latin``/``williams``).

    Attributes
    ----------
    video_position : tuple of tuple of int
        ``[video - 1][position - 1]``: in how many runs of the block that video is seen at that position.
    neighbours : dict
        ``(a, b)`` -> how often video ``b`` directly follows video ``a`` over the block (every ordered
        pair of distinct videos, zeros included).
    cell_position : dict
        Cell code -> per position (1..N) how often the cell is seen there over the block.
    """

    video_position: tuple[tuple[int, ...], ...]
    neighbours: dict
    cell_position: dict


def position_balance(protocol: Protocol) -> PositionBalance | None:
    """The position balance of one block of runs, or None when the order is drawn at random."""
    if protocol.order == "random":
        return None
    n = protocol.study_videos
    counts = [[0] * n for _ in range(n)]
    pairs = {(a, b): 0 for a in range(1, n + 1) for b in range(1, n + 1) if a != b}
    cells = {c.code: [0] * n for c in protocol.cells}
    for run in range(protocol.block_size):
        order = protocol.video_order(run)
        for pos, number in enumerate(order):
            counts[number - 1][pos] += 1
            cells[protocol.table[protocol.row(run)][number - 1]][pos] += 1
        for a, b in zip(order, order[1:]):
            pairs[(a, b)] += 1
    return PositionBalance(tuple(map(tuple, counts)), pairs, {k: tuple(v) for k, v in cells.items()})


def position_text(protocol: Protocol) -> str:
    """The order rule and, for ``latin``/``williams``, the video x position and cell x position counts of a block."""
    p = protocol
    if p.order == "random":
        return ("video order: random per participant (drawn from the run's seed); each video is at each position "
                "equally often only on average; design.order = \"latin\" or \"williams\" balances it per block")
    if p.order == "fixed":
        return ("video order: fixed (the set's numbering): every participant sees video n at position n, so "
                "position and video are confounded")
    pb = position_balance(p)
    n, width = p.study_videos, max(4, len(str(p.study_videos)) + 2)
    lines = [f"video order: {p.order} ({len(p.order_rows)} orders of the videos; run r uses order row "
             f"(r div {len(p.table)}) mod {len(p.order_rows)}; block size {p.block_size} = {len(p.table)} design rows "
             f"x {len(p.order_rows)} order rows)",
             "", f"per block of {p.block_size} runs: video x position counts",
             "video" + "".join(str(k).rjust(width) for k in range(1, n + 1))]
    lines += [f"{v + 1:<5}" + "".join(str(c).rjust(width) for c in row) for v, row in enumerate(pb.video_position)]
    flat = {c for row in pb.video_position for c in row}
    lines.append(f"each video at each position {flat.pop()} time(s) per block" if len(flat) == 1
                 else f"videos at positions {min(flat)} to {max(flat)} times per block (unequal)")
    pair_counts = set(pb.neighbours.values()) or {0}
    if len(pair_counts) == 1:
        lines.append(f"consecutive videos: every ordered pair adjacent {pair_counts.pop()} time(s) per block "
                     "(first-order carryover balanced)")
    else:
        lines.append(f"consecutive videos: ordered pairs adjacent {min(pair_counts)} to {max(pair_counts)} times per "
                     "block (carryover not balanced; design.order = \"williams\" balances it)")
    lines += ["", f"per block of {p.block_size} runs: cell x position counts",
              "cell " + "".join(str(k).rjust(width) for k in range(1, n + 1))]
    lines += [f"{code:<5}" + "".join(str(c).rjust(width) for c in row) for code, row in pb.cell_position.items()]
    flat = {c for row in pb.cell_position.values() for c in row}
    lines.append(f"each cell at each position {flat.pop()} time(s) per block" if len(flat) == 1 else
                 f"cells at positions {min(flat)} to {max(flat)} times per block (unequal)")
    return "\n".join(lines)


def describe(protocol: Protocol) -> str:
    """The design in words, for ``wisar protocol show``."""
    p = protocol
    lines = [f"protocol {p.name} ({PROTOCOL_FORMAT}, sha256 {p.sha256[:12]}..., from {p.source})"]
    if p.description:
        lines.append(p.description)
    lines.append("displays:")
    for d in p.displays:
        fusion = ", ".join(f"{k} {v:g}" for k, v in d.fusion) or "the set's fusion settings"
        extra = f"; {fusion}" if d.mode == "combined" else ""
        lines.append(f"  {d.code}  {d.key:<16}{d.label:<20}mode {d.mode}{extra}  colour {d.colour}")
    lines.append("tasks:")
    for t in p.tasks:
        lines.append(f"  {t.code}  {t.key:<16}{t.label:<20}pitches {', '.join(t.pitches) or 'none (no tones)'}")
    for f in p.factors:
        lines.append(f"factor {f.key} ({f.label}; the cell code's character {3 + p.factors.index(f)}):")
        for lv in f.levels:
            over = ", ".join(f"{k} {v:g}" for k, v in lv.overrides) or "no overrides (the session's settings)"
            lines.append(f"  {lv.code}  {lv.key:<16}{lv.label:<20}{over}  colour {lv.colour}")
    tc = p.tone_config
    lines.append(f"tones: {tc.count_min}-{tc.count_max} per video, at least {tc.min_gap_s:g} s apart, "
                 f"high {tc.high_hz:g} Hz, low {tc.low_hz:g} Hz, {tc.tone_duration_s:g} s each")
    lines.append(f"design: {p.study_videos} study videos, {len(p.cells)} cells, counterbalancing "
                 f"{p.counterbalancing}, block size {p.block_size} runs, {_ORDER_WORDS[p.order]}")
    lines.append(f"training: {training_words(p)}{', repeat offered' if p.repeat_offer else ', no repeat offered'}")
    for q in p.questions:
        lines.append(f"post-video question {q.key} (0-{q.max}): {q.text}")
    lines.append(f"analysis: fixed terms {p.fixed}; participant as random intercept")
    lines.append("targets: " + "; ".join(f"{k.kind} ({k.name}) marked with {k.keys_text}, confirmed '{k.confirmation}'"
                                         for k in p.targets.kinds) + f"; abort {p.targets.abort}")
    sc = p.screens
    lines.append(f"screens: consent, {len(sc.instruction_pages)} instruction pages, "
                 + ", ".join(f"{q.form} questionnaire ({len(q.items)} items: "
                             + ", ".join(sorted({i.type for i in q.items})) + ")" for q in sc.questionnaires)
                 + f", {len(sc.post_video)} post-video questions, thank-you")
    return "\n".join(lines)


_ORDER_WORDS = {"random": "random order per participant (seeded)", "fixed": "fixed order (the set's numbering)",
                "latin": "video positions rotated per run by a Latin square",
                "williams": "video positions rotated per run by a Williams design (carryover balanced)"}


def training_words(protocol: Protocol) -> str:
    """The training rule in words (``wisar protocol show``)."""
    rule = protocol.training
    videos = {True: "every training video"}.get(rule.videos == "all") or (
        f"{rule.videos} training video(s) drawn per pass" if isinstance(rule.videos, int)
        else "the training videos " + ", ".join(rule.videos))
    cells = (("every cell equally often" if protocol.factors else "every display x task cell equally often")
             if rule.cells == "all"
             else "every level of every factor spread evenly" if protocol.factors
             else "every display and every task level spread evenly")
    trials = f"{rule.trials} trials per pass" if rule.trials else "as few trials per pass as show them all"
    return f"{videos}, {cells}, {trials}"
