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

import pandas as pd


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
    """

    form: str
    item: str
    question: str
    options: tuple[str, ...] = ()
    text_option: str | None = None
    free_text: bool = False


@dataclass(frozen=True)
class FormAnswer:
    """An agent's answer to a :class:`FormItem`: the chosen option's text and free text."""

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
        The protocol's own post-video questions, ``(key, max)``: the agent's
        :class:`PostVideoAnswers` must answer each in ``extra``.
    pitches : tuple of str or None
        The task level's pitches (the protocol's); None: the pitches of ``tones``.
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

