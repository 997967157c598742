"""What a program that plays the participant must answer (the oracle, the simulated participant).

The session runner asks an agent (:class:`study.interfaces.Agent`) for its decisions and turns them
into input events (key presses typed into the real forms, key presses posted
at video times), so an agent's session goes through the same state machine,
presentation loop and data files as a person's. A human participant has no
agent: the keyboard is the input source.

Times in a :class:`KeyPress` are seconds from the first frame of the video.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # only an annotation here: pandas costs a window 0.4 s to import (wisar live)
    import pandas as pd

from wisar_common.formats.protocol import preset_targets


@dataclass(frozen=True)
class FormItem:
    """One questionnaire item as shown on screen.

    Attributes
    ----------
    form : str
        ``consent``, ``pre_training`` or ``followup`` (see ``wisar_common.formats.session.FORMS``).
    item : str
        Item id as logged ("1", "2", ...).
    question : str
    options : tuple of str
        The choices, in the order shown; empty for a free-text-only item.
    text_option : str or None
        The option that asks for free text ("Yes, explain"), if any.
    free_text : bool
        True for an item that is only free text (Appendix C item 5).
    kind : {"choice", "likert", "number", "free_text"}
        The protocol's item type (``wisar_common.formats.protocol_screens.ITEM_TYPES``).
    values : tuple of str
        What questionnaire.csv records for each option (a Likert item's point numbers "1".."N");
        empty: the option's own text. An agent's :class:`FormAnswer` names the option or its value.
    minimum, maximum : int
        A ``number`` item's accepted range (whole numbers, inclusive).
    max_chars : int
        Most characters of its free text (0: the form's default).
    """

    form: str
    item: str
    question: str
    options: tuple[str, ...] = ()
    text_option: str | None = None
    free_text: bool = False
    kind: str = "choice"
    values: tuple[str, ...] = ()
    minimum: int = 0
    maximum: int = 0
    max_chars: int = 0


@dataclass(frozen=True)
class FormAnswer:
    """An agent's answer to a :class:`FormItem`: the chosen option's text (or value, or a number item's
    number as text) and free text."""

    answer: str
    text: str = ""


@dataclass(frozen=True)
class TrialContext:
    """Everything an agent may know about a trial before it starts.

    Attributes
    ----------
    phase : str
        ``training`` or ``study``.
    trial : int
        Study position 1..N, or training trial index within its pass.
    training_pass : int or None
    video_id : str
    number : int or None
        Study number (the protocol's design column), None for training videos.
    display : str
        A display level of the protocol (``side_by_side`` or ``combined`` in the thesis).
    task : str
        A task level of the protocol (``two_tone`` or ``one_tone`` in the thesis).
    fps : float
    frames : int
    targets : DataFrame
        The video's targets CSV (columns ``stimuli.stimulus_set.TARGET_COLUMNS``).
    tones : tuple of dict
        The scheduled tones ``{"onset_s": float, "pitch": "high" | "low"}``,
        onsets in seconds from the first frame.
    questions : tuple of (str, int)
        The protocol's own post-video questions asked after this trial (the new columns of its
        ``[screens.post_video]`` list), ``(key, max)``: the agent's
        :class:`PostVideoAnswers` must answer each in ``extra``.
    pitches : tuple of str or None
        The task level's pitches (the protocol's); None: the pitches of ``tones``.
    target_keys : tuple of (str, tuple of str)
        The protocol's target kinds and the keys that mark each (``(("person", ("z",)), ("circle",
        ("x", "/")))`` in the thesis); empty: the preset ``thesis2009``'s.
    factors : tuple of (str, str)
        The trial's level of each extra factor of the protocol (``[[factors]]``), ``(factor, level)``;
        empty without them.
    """

    phase: str
    trial: int
    training_pass: int | None
    video_id: str
    number: int | None
    display: str
    task: str
    fps: float
    frames: int
    targets: pd.DataFrame
    tones: tuple[dict, ...]
    questions: tuple[tuple[str, int], ...] = ()
    pitches: tuple[str, ...] | None = None
    target_keys: tuple[tuple[str, tuple[str, ...]], ...] = ()
    factors: tuple[tuple[str, str], ...] = ()

    def keys_of(self, kind: str) -> tuple[str, ...]:
        """The keys that mark ``kind`` (empty for a kind the protocol does not have)."""
        if not self.target_keys:
            return preset_targets().keys_of(kind)
        return dict(self.target_keys).get(kind, ())


@dataclass(frozen=True)
class KeyPress:
    """A key the agent presses during a video, ``video_t_s`` seconds after its first frame."""

    video_t_s: float
    key: str


@dataclass(frozen=True)
class PostVideoAnswers:
    """The post-video questions (confidences 0-4, 0 = most confident, as in Table 3.2).

    ``extra`` holds the answers to the protocol's own post-video questions by key
    (:attr:`TrialContext.questions`); the runner refuses an answer that is missing.
    The tone fields are not asked for a task without tones.
    """

    missed_reported: int
    marked_all_confidence: int
    high_tones_reported: int | None
    low_tones_reported: int | None
    tone_confidence: int | None
    extra: tuple[tuple[str, int], ...] = ()

