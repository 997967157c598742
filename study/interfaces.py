"""What the session runner talks to: the declared interfaces (``typing.Protocol``).

The runner (:mod:`study.session`, :mod:`study.presentation`, the rig check)
is written against these Protocols, not against the concrete classes, so a
test fake, a program playing the participant or another keyboard can stand
in for the real device. Every member listed here is called by the runner;
``tests/test_runner_interfaces.py`` checks that each concrete class provides
every member with a compatible signature, so the Protocols cannot drift from
the implementations.

- :class:`KeySource`: what :func:`study.presentation.play_video` reads keys
  from (any :class:`InputSource`; a test may pass just these two methods).
- :class:`InputSource`: ``study.agents.KeyboardSource`` (SDL),
  ``study.agents.ScriptedSource`` (an :class:`Agent` typing),
  ``study.ptb_keyboard.PtbKeyboardSource``.
- :class:`ToneSink`: ``study.audio.NullSink``, ``study.audio.SoundDeviceSink``.
- :class:`Display`: ``study.display.Display`` (a real window, or headless
  under ``SDL_VIDEODRIVER=dummy``).
- :class:`Clock`: ``study.clock.RealClock``, ``study.clock.VirtualClock``.
- :class:`Agent`: ``study.agents.OracleAgent``, the simulation's ``ModelAgent``.
- :class:`Frames`: ``study.presentation.FrameSource``,
  ``study.rig_check.PatternFrames``.

The data that crosses these interfaces (:class:`study.forms.KeyInput`,
:class:`study.forms.FormView`, and the agent's :class:`study.agent_api.FormItem`,
:class:`~study.agent_api.TrialContext`, ...) are frozen dataclasses defined
beside the code that makes them. Times are session seconds (one
:class:`Clock`) unless a name says otherwise.
"""

from __future__ import annotations

from typing import Any, Mapping, Protocol, Sequence, runtime_checkable

import numpy as np

from study.agent_api import FormAnswer, FormItem, KeyPress, PostVideoAnswers, TrialContext
from study.forms import FormView, KeyInput


@runtime_checkable
class Clock(Protocol):
    """The session clock: every time the runner logs comes from one of these.

    Attributes
    ----------
    name : str
        ``"real"`` or ``"virtual"`` (session.json ``clock``); on a virtual
        clock the runner jumps straight to the next due key or frame.
    """

    name: str

    def now(self) -> float:
        """Session seconds now."""
        ...

    def sleep_until(self, t_s: float) -> None:
        """Return at (or as soon as possible after) session time ``t_s``; at once if it has passed."""
        ...


@runtime_checkable
class KeySource(Protocol):
    """Where the presentation loop reads key presses from."""

    def poll(self, now_s: float) -> list[KeyInput]:
        """Key presses that have happened by ``now_s``, each with its own ``t_s`` (at most ``now_s``)."""
        ...

    def next_due_s(self) -> float | None:
        """Session time of the next scripted key press, or None if not known in advance (a person)."""
        ...


@runtime_checkable
class InputSource(KeySource, Protocol):
    """The participant's input for a whole session: a keyboard, or an :class:`Agent` typing.

    The runner tells the source what is on screen through the ``on_*`` hooks
    (a keyboard's do nothing: a person reads the screen; a scripted source
    asks its agent and queues the answer as key presses), so the session's
    state machine does not know which one it drives.

    Attributes
    ----------
    keyboard : str
        Recorded as session.json ``keyboard``: ``"sdl"``, ``"ptb"`` or ``"script"``.
    """

    keyboard: str

    def stuck(self) -> bool:
        """True when the source will type nothing more and the screen is still waiting (a broken agent)."""
        ...

    def hold_until(self, t_s: float) -> None:
        """Type nothing before session time ``t_s`` (a screen's minimum time); a person's keyboard ignores it."""
        ...

    def close(self) -> None:
        """Release the input device (idempotent)."""
        ...

    def on_text_screen(self, name: str) -> None:
        """A text screen ``name`` (instructions, announcement, examples, thanks) is about to be shown."""
        ...

    def on_form_item(self, item: FormItem) -> None:
        """A questionnaire item is about to be asked."""
        ...

    def on_repeat_offer(self, passes_done: int) -> None:
        """The offer to repeat the training, after ``passes_done`` passes."""
        ...

    def on_video(self, trial: TrialContext) -> None:
        """A trial's video is about to be shown."""
        ...

    def on_video_start(self, start_s: float) -> None:
        """The video's first frame was flipped at session time ``start_s``."""
        ...

    def on_video_end(self) -> None:
        """The video ended (or was aborted)."""
        ...

    def on_post_video(self, trial: TrialContext, tones_presented: dict[str, int]) -> None:
        """The post-video questions follow; ``tones_presented`` counts the tones played per pitch."""
        ...

    def on_number(self, field: str) -> None:
        """The post-video question ``field`` (a :class:`~study.agent_api.PostVideoAnswers` field) is asked."""
        ...


@runtime_checkable
class ToneSink(Protocol):
    """Where the tone task's tones are played and their onsets come from (docs/schedule_audio.md).

    Attributes
    ----------
    name : str
        ``"sounddevice"`` or ``"none"`` (session.json ``audio``).
    """

    name: str

    def start(self) -> None:
        """Open the output (before the first participant screen); ``InputError`` if it cannot."""
        ...

    def schedule_trial(self, tones: Sequence[Mapping[str, Any]], video_start_s: float) -> list[tuple[str, float]]:
        """Queue ``[{"onset_s", "pitch"}]`` (seconds from the video's first frame, flipped at session time
        ``video_start_s``); returns ``(pitch, scheduled_session_s)`` per tone, in onset order."""
        ...

    def poll_onsets(self) -> list[tuple[str, float]]:
        """``(pitch, onset_session_s)`` of the tones started since the last call, each once, in onset order."""
        ...

    def cancel(self) -> None:
        """Silence the current trial's tones (an interrupted or aborted trial)."""
        ...

    def stop(self) -> None:
        """Stop the output; :meth:`start` resumes it."""
        ...

    def close(self) -> None:
        """Stop and release the output (idempotent)."""
        ...

    def describe(self) -> dict[str, Any]:
        """What to record about the audio path (session.json ``audio_details``)."""
        ...

    def __enter__(self) -> ToneSink:
        ...

    def __exit__(self, *exc: Any) -> None:
        ...


@runtime_checkable
class Display(Protocol):
    """The participant's window.

    Attributes
    ----------
    size : (width, height)
        The window's size in pixels.
    driver : str
        SDL's video driver (``"x11"``, ``"dummy"`` headless, ...).
    framebuffer_acceleration : str
        ``SDL_FRAMEBUFFER_ACCELERATION`` as the window was made (``""``: unset; recorded in session.json).
    video_area : (width, height)
        Where a video frame may go: the window minus the confirmation band.
    """

    size: tuple[int, int]
    driver: str
    framebuffer_acceleration: str

    @property
    def video_area(self) -> tuple[int, int]:
        ...

    def poll_keys(self, t_s: float, *, uncertainty_s: float = 0.0) -> list[KeyInput]:
        """The window's pending key presses stamped ``t_s``; closing the window is the key ``"quit"``."""
        ...

    def draw_form(self, view: FormView) -> None:
        """Draw a text screen or form and show it."""
        ...

    def draw_images(self, name: str, title: str, images: Sequence[tuple[str, np.ndarray]], hint: str) -> None:
        """A screen of labelled BGR uint8 images (the target examples), shown."""
        ...

    def draw_frame(self, frame: np.ndarray, *, confirmation: str | None = None) -> None:
        """Draw a BGR (H, W, 3) uint8 video frame and the confirmation text into the back buffer."""
        ...

    def flip(self) -> None:
        """Show what was drawn."""
        ...

    def screenshot(self, name: str) -> Any:
        """Save the window as ``<name>.png`` once per name (when screenshots are on)."""
        ...

    def close(self) -> None:
        ...


@runtime_checkable
class Frames(Protocol):
    """The frames of one video for :func:`study.presentation.play_video`.

    ``play_video`` also uses ``ready()``, ``filled()`` and ``skip_to(index)``
    when a source has them (:class:`study.presentation.FrameSource`: its
    background threads' state); a source without them is never waited for.
    """

    def get(self, index: int) -> np.ndarray | None:
        """Frame ``index`` ready to draw (BGR uint8), frames before it discarded; None past the end."""
        ...


@runtime_checkable
class Agent(Protocol):
    """A program playing the participant (through :class:`study.agents.ScriptedSource`).

    Attributes
    ----------
    name : str
        Logged in session.json ``agent`` (``oracle``, ``model``).
    """

    name: str

    def answer_form(self, item: FormItem) -> FormAnswer:
        """Answer one questionnaire item (consent is an item with the option "I agree")."""
        ...

    def plan_video(self, trial: TrialContext) -> Sequence[KeyPress]:
        """The key presses to make during this trial's video (times from its first frame)."""
        ...

    def post_video(self, trial: TrialContext, tones_presented: dict[str, int]) -> PostVideoAnswers:
        """Answers after the video; ``tones_presented`` counts the tones actually played per pitch."""
        ...

    def repeat_training(self, passes_done: int) -> bool:
        """Whether to go through the training section once more."""
        ...

    # optional: ``on_protocol(protocol)``, called with the session's protocol before its first screen
    # (an agent that derives its answers from the protocol's questions; it may raise InputError)
