"""Input sources for the runner, and the oracle agent.

- :class:`KeyboardSource`: a person at the keyboard (pygame events through
  ``study.display.Display.poll_keys``).
- :class:`ScriptedSource`: plays an :class:`study.interfaces.Agent` through
  the real runner. The runner tells the source what is on screen
  (``on_*`` hooks); the source asks the agent and turns the answer into key
  presses that the real form handlers and presentation loop consume: a
  choice becomes its number key and Enter, a number its digits and Enter,
  a video plan key presses due at ``video start + video_t_s``.
- :class:`OracleAgent`: presses the right key 0.5 s after each target enters
  view and answers with the truth, so scoring can be tested end to end.

Both sources implement :class:`study.interfaces.InputSource` (the same
hooks), so the session state machine does not know which one it drives;
the keyboard's hooks do nothing.
"""

from __future__ import annotations

import collections
from typing import Callable, Mapping, Sequence

from wisar_common.errors import InputError
from wisar_common.formats.protocol import preset_targets
from study.agent_api import FormAnswer, FormItem, KeyPress, PostVideoAnswers, TrialContext
from study.interfaces import Agent, Display
from study.forms import CONTINUE_KEYS, KeyInput, keys_for_choice, keys_for_number


class KeyboardSource:
    """Key presses from the participant's keyboard, through SDL's event queue (the fallback source).

    SDL's events carry no usable time stamp here, so a press is stamped with
    the time of the poll that read it and its ``uncertainty_s`` is the time
    since the previous poll: the press happened between the two.
    """

    name = "human"
    keyboard = "sdl"

    def __init__(self, display: Display) -> None:
        self._display = display
        self._last_poll_s: float | None = None

    def poll(self, now_s: float) -> list[KeyInput]:
        since = self._last_poll_s
        self._last_poll_s = now_s
        # the first poll cannot know when the queue was last read: its presses may be from any time before
        unc = (now_s - since) if since is not None and now_s >= since else float("inf")
        return self._display.poll_keys(now_s, uncertainty_s=unc)

    def next_due_s(self) -> float | None:
        return None

    def hold_until(self, t_s: float) -> None:
        """Nothing to hold: a person's early presses are discarded by the runner instead."""

    def close(self) -> None:
        """Nothing to release: the display owns SDL's event queue."""

    # hooks: a person reads the screen
    def on_text_screen(self, name: str) -> None: ...
    def on_form_item(self, item: FormItem) -> None: ...
    def on_repeat_offer(self, passes_done: int) -> None: ...
    def on_video(self, trial: TrialContext) -> None: ...
    def on_video_start(self, start_s: float) -> None: ...
    def on_video_end(self) -> None: ...
    def on_post_video(self, trial: TrialContext, tones_presented: dict[str, int]) -> None: ...
    def on_number(self, field: str) -> None: ...
    def stuck(self) -> bool:
        return False


class ScriptedSource:
    """Key presses typed by an :class:`Agent` into the real runner.

    Parameters
    ----------
    agent : Agent
    display : Display or None
        If given, its window events are read too (so the window stays
        responsive) but only the experimenter's abort and "quit" pass through.
    abort_keys : sequence of str, optional
        The protocol's abort chord and ``quit`` (``Protocol.targets.abort_keys``); None: the preset's.
    """

    keyboard = "script"

    def __init__(self, agent: Agent, *, display: Display | None = None,
                 abort_keys: Sequence[str] | None = None) -> None:
        self.agent = agent
        self._abort_keys = tuple(preset_targets().abort_keys if abort_keys is None else abort_keys)
        self.name = getattr(agent, "name", type(agent).__name__)
        self._display = display
        self._typed: collections.deque[KeyInput] = collections.deque()
        self._plan: list[KeyPress] = []
        self._timed: collections.deque[tuple[float, str]] = collections.deque()
        self._post: PostVideoAnswers | None = None
        self._hold_until_s = -float("inf")

    # ---- input
    def poll(self, now_s: float) -> list[KeyInput]:
        out: list[KeyInput] = []
        if self._display is not None:
            out += [k for k in self._display.poll_keys(now_s) if k.key in self._abort_keys]
        while self._timed and self._timed[0][0] <= now_s:
            _, key = self._timed.popleft()
            out.append(KeyInput(key=key, char=key if len(key) == 1 else "", t_s=now_s, source="script"))
        if self._typed and now_s >= self._hold_until_s:  # one typed key per poll, as a person types
            k = self._typed.popleft()
            out.append(KeyInput(key=k.key, char=k.char, t_s=now_s, source="script"))
        return out

    def hold_until(self, t_s: float) -> None:
        """Type nothing before session time ``t_s`` (a screen's minimum time: its keys would be discarded)."""
        self._hold_until_s = float(t_s)

    def next_due_s(self) -> float | None:
        due = [t for t in (self._timed[0][0] if self._timed else None,
                           self._hold_until_s if self._typed else None) if t is not None]
        return min(due) if due else None

    def stuck(self) -> bool:
        """True when the agent has typed everything it meant to and the screen is still waiting."""
        return not self._typed and not self._timed

    def close(self) -> None:
        """Nothing to release (the display is closed by the runner)."""

    # ---- hooks
    def on_text_screen(self, name: str) -> None:
        self._typed.append(KeyInput(key=CONTINUE_KEYS[0], char=" "))

    def on_form_item(self, item: FormItem) -> None:
        answer = self.agent.answer_form(item)
        self._typed.extend(keys_for_choice(item, answer))

    def on_repeat_offer(self, passes_done: int) -> None:
        again = bool(self.agent.repeat_training(passes_done))
        choice = "1" if again else "2"  # the offer's options: repeat, then start the study (forms.repeat_item)
        self._typed.extend([KeyInput(key=choice, char=choice), KeyInput(key="return", char="\r")])

    def on_video(self, trial: TrialContext) -> None:
        self._plan = sorted(self.agent.plan_video(trial), key=lambda k: k.video_t_s)

    def on_video_start(self, start_s: float) -> None:
        self._timed = collections.deque((start_s + float(k.video_t_s), k.key) for k in self._plan)

    def on_video_end(self) -> None:
        self._timed.clear()  # presses planned after the last frame are not made
        self._plan = []

    def on_post_video(self, trial: TrialContext, tones_presented: dict[str, int]) -> None:
        self._post = self.agent.post_video(trial, dict(tones_presented))

    def on_number(self, field: str) -> None:
        if self._post is None:
            raise RuntimeError("on_number before on_post_video")
        extra = dict(self._post.extra)
        if not hasattr(self._post, field) and field not in extra:
            raise ValueError(f"agent {self.name}: post-video question {field!r} of the protocol has no answer "
                             f"(PostVideoAnswers.extra)")
        value = extra[field] if field in extra else getattr(self._post, field)
        if value is None:
            raise ValueError(f"agent {self.name}: post-video answer {field} is None but the form asks for it")
        self._typed.extend(keys_for_number(int(value)))


class OracleAgent:
    """The participant who knows the truth.

    Presses its kind's first key (the protocol's: 'z' person, 'x' red circle) ``delay_s`` after each target
    first enters view (its first frame in the targets CSV, at ``frame / fps``
    seconds), reports no missed objects, full confidence (0) and the exact
    tone counts it is told were played, of each pitch the trial's task plays (the protocol's
    ``pitches``; a count of a pitch the task does not play is no answer, None). A protocol's own
    post-video question (a new responses.csv column) has no truth to tell: the oracle answers its
    scale's minimum, 0. Answers the questionnaires with the
    first option ("No" on Appendix B item 1; a number item: its minimum) and declines to repeat training.

    Parameters
    ----------
    delay_s : float
    """

    name = "oracle"

    def __init__(self, *, delay_s: float = 0.5) -> None:
        self.delay_s = float(delay_s)

    def answer_form(self, item: FormItem) -> FormAnswer:
        if item.kind == "number":
            return FormAnswer(answer=str(item.minimum))
        if item.free_text or not item.options:
            return FormAnswer(answer="", text="")
        return FormAnswer(answer=item.options[0])

    def plan_video(self, trial: TrialContext) -> Sequence[KeyPress]:
        t = trial.targets
        if len(t) == 0:
            return []
        first = t.groupby("target_id", sort=False).agg(frame=("frame", "min"), kind=("kind", "first"))
        duration_s = trial.frames / trial.fps
        presses = []
        for _, row in first.sort_values("frame").iterrows():
            at = float(row["frame"]) / trial.fps + self.delay_s
            # a target entering in the last half second is pressed just before the end
            at = min(at, duration_s - 0.5 / trial.fps)
            keys = trial.keys_of(row["kind"])
            if keys:  # the protocol's first key of the kind (a kind it lacks has none to press)
                presses.append(KeyPress(video_t_s=at, key=keys[0]))
        return presses

    def post_video(self, trial: TrialContext, tones_presented: dict[str, int]) -> PostVideoAnswers:
        pitches = trial.pitches if trial.pitches is not None else \
            tuple(p for p in ("high", "low") if any(t["pitch"] == p for t in trial.tones))
        counts = {p: int(tones_presented.get(p, 0)) if p in pitches else None for p in ("high", "low")}
        return PostVideoAnswers(missed_reported=0, marked_all_confidence=0,
                                high_tones_reported=counts["high"], low_tones_reported=counts["low"],
                                tone_confidence=0 if pitches else None,
                                extra=tuple((key, 0) for key, _ in trial.questions))

    def repeat_training(self, passes_done: int) -> bool:
        return False


def make_agent(name: str, *, run: int, seed: int | None = None,
               factories: Mapping[str, Callable[..., Agent]] | None = None) -> Agent | None:
    """The agent for ``wisar run --agent NAME``.

    Parameters
    ----------
    name : str
        ``human`` (None: a person at the keyboard), ``oracle`` (:class:`OracleAgent`), or a key of
        ``factories``.
    run, seed : int
        Passed to a factory as ``factory(run=run, seed=seed)`` (seed 0 when None).
    factories : mapping of str to callable, optional
        Agents of the layers above the lab, handed in by the application (``wisar.cli`` gives
        ``model``: the simulated participant of ``wisar.simulation``).
    """
    if name == "human":
        return None
    if name == "oracle":
        return OracleAgent()
    factory = (factories or {}).get(name)
    if factory is not None:
        return factory(run=run, seed=0 if seed is None else seed)
    known = ", ".join(("human", "oracle", *(factories or {})))
    raise InputError(f"--agent must be one of {known}, got {name!r}")
