"""A keyboard source with event time stamps: Psychtoolbox's keyboard queue (``psychtoolbox.hid``, as PsychoPy uses).

SDL's event queue (:class:`study.agents.KeyboardSource`, the fallback) only
tells the runner that a key was pressed some time since the last poll. The
Psychtoolbox keyboard queue runs its own thread that reads the X server's
input devices (XInput 2) and stamps each press when it arrives, so a press's
time does not depend on when the runner's main loop gets round to reading
it (a slow flip, a long frame): the loop can be behind and the time is still
right.

Times: Psychtoolbox stamps with its ``GetSecs`` clock; each poll maps them to
session time with the offset ``GetSecs() - clock.now()`` measured by reading
both clocks back to back (the best of three readings). A row's
``uncertainty_s`` is :data:`EVENT_UNCERTAINTY_S` (the queue thread's stamping
delay) plus the mapping's half-width. Measured under Xvfb with keys from one
persistent ``xdotool -`` (benchmarks/presentation.py --real-window
--keyboard ptb): median 0.33 ms after the send, with the main loop far
behind; but with both cores busy (load average ~10) the queue thread itself
is sometimes scheduled late: p99 16.7 ms. The stated 5 ms is the bound on a
machine that is not overloaded (docs/study.md, "Key times").

Key names: Psychtoolbox gives X key codes + 1 and the character typed
("CookedKey"); :func:`key_name` turns them into the names ``study.forms``
uses (pygame's: ``"return"``, ``"space"``, ``"z"``), with ``ctrl+``/``alt+``/
``shift+`` prefixes tracked from the modifier keys' own press and release
events. The X key codes of the non-printing keys are the evdev codes + 8
(the Linux kernel's input-event-codes.h, which every X server on Linux uses);
they are listed here by hand because ``psychtoolbox.hid`` has no name lookup.

SDL's events are still read on every poll (so the window stays responsive
and closing it still gives ``"quit"``), but their key presses are dropped:
each press would otherwise be counted twice.
"""

from __future__ import annotations

from typing import Any

from wisar_common.errors import InputError
from study.agent_api import FormItem, TrialContext
from study.agents import KeyboardSource
from study.forms import KeyInput
from study.interfaces import Clock, Display, InputSource

#: Seconds: how late the queue's own stamp may be (measured, see the module docstring; rounded up).
EVENT_UNCERTAINTY_S = 0.005

# X key code (evdev + 8) -> pygame key name, for keys whose CookedKey is not their name
_NAMED = {9: "escape", 22: "backspace", 23: "tab", 36: "return", 65: "space", 104: "return",
          111: "up", 113: "left", 114: "right", 116: "down", 110: "home", 115: "end", 119: "delete",
          112: "page up", 117: "page down"}
_CTRL = {37, 105}
_SHIFT = {50, 62}
_ALT = {64, 108}
#: X key codes of keys that only modify others (Ctrl, Shift, Alt, Super, Caps/Num Lock, AltGr, Menu).
_MODIFIERS = _CTRL | _SHIFT | _ALT | {133, 134, 66, 77, 92, 135, 203, 204, 205, 206, 207}


def key_name(x_keycode: int, cooked: int, *, ctrl: bool = False, alt: bool = False,
             shift: bool = False) -> tuple[str, str] | None:
    """(key name, typed character) of one press, or None for a modifier key on its own.

    Parameters
    ----------
    x_keycode : int
        The X server's key code (Psychtoolbox's ``Keycode`` - 1).
    cooked : int
        Psychtoolbox's ``CookedKey``: the character code typed (0 if none;
        1-26 for Ctrl + a letter).
    ctrl, alt, shift : bool
        Modifiers held at the time.
    """
    if x_keycode in _MODIFIERS:
        return None
    char = chr(cooked) if cooked > 0 else ""
    if x_keycode in _NAMED:
        name = _NAMED[x_keycode]
        char = {"return": "\r", "space": " ", "backspace": "\b", "tab": "\t"}.get(name, "")
    elif 1 <= cooked <= 26 and ctrl:
        name = chr(96 + cooked)  # Ctrl + a letter types a control character
    elif char.isprintable() and char:
        name = char.lower()
    else:
        name = f"keycode {x_keycode}"
    if ctrl or alt:
        name = ("ctrl+" if ctrl else "") + ("alt+" if alt else "") + ("shift+" if shift else "") + name
    return name, char


class PtbKeyboardSource:
    """Key presses from every X keyboard through Psychtoolbox's keyboard queues, with event time stamps.

    Parameters
    ----------
    display : study.display.Display
        Its SDL events are still read (window close -> ``"quit"``).
    clock : study.interfaces.Clock
        The session clock; must be real time.

    Raises
    ------
    InputError
        If psychtoolbox is not installed, finds no keyboard, or the clock is virtual.
    """

    name = "human"
    keyboard = "ptb"

    def __init__(self, display: Display, clock: Clock) -> None:
        if getattr(clock, "name", "") != "real":
            raise InputError("--keyboard ptb needs the real clock (its time stamps are wall-clock times)")
        try:
            from psychtoolbox import GetSecs, hid  # optional (the keyboard extra): imported only when asked for
        except Exception as exc:  # ImportError, or its native library failing to load
            raise InputError(f"--keyboard ptb: psychtoolbox is not usable here ({exc}); install it with "
                             f"'pip install psychtoolbox' or use --keyboard sdl") from None
        self._display = display
        self._clock = clock
        self._getsecs = GetSecs
        try:
            indices, names, _ = hid.get_keyboard_indices()
            self._queues = []
            for i in indices:
                kb = hid.Keyboard(i)
                kb.queue_start()
                self._queues.append(kb)
        except Exception as exc:
            raise InputError(f"--keyboard ptb: cannot open the keyboard queue ({exc}); is an X server running "
                             f"(DISPLAY set)? use --keyboard sdl otherwise") from None
        if not self._queues:
            raise InputError("--keyboard ptb: psychtoolbox finds no keyboard on this X server; use --keyboard sdl")
        self.devices = list(names)
        self._ctrl: set[int] = set()
        self._shift: set[int] = set()
        self._alt: set[int] = set()
        self.offset_s, self.offset_error_s = self._offset()

    def _offset(self) -> tuple[float, float]:
        """GetSecs - session time, and the half-width of the best of three back-to-back readings."""
        best = None
        for _ in range(3):
            a = self._clock.now()
            g = self._getsecs()
            b = self._clock.now()
            if best is None or b - a < best[1]:
                best = (g - (a + b) / 2, b - a)
        return best[0], best[1] / 2

    def poll(self, now_s: float) -> list[KeyInput]:
        """Presses queued since the last poll, stamped with their own time (mapped to session seconds)."""
        out = [k for k in self._display.poll_keys(now_s) if k.key == "quit"]
        self.offset_s, self.offset_error_s = self._offset()
        unc = EVENT_UNCERTAINTY_S + self.offset_error_s
        events: list[tuple[float, dict[str, Any]]] = []
        for kb in self._queues:
            while True:
                ev, _ = kb.queue_get_event()
                if not isinstance(ev, dict):
                    break
                events.append((float(ev["Time"]), ev))
        events.sort(key=lambda e: e[0])  # several keyboards: one time order
        for t, ev in events:
            code = int(ev["Keycode"]) - 1
            pressed = bool(ev["Pressed"])
            for group, codes in ((self._ctrl, _CTRL), (self._shift, _SHIFT), (self._alt, _ALT)):
                if code in codes:
                    (group.add if pressed else group.discard)(code)
            if not pressed:
                continue
            named = key_name(code, int(ev.get("CookedKey", 0)), ctrl=bool(self._ctrl), alt=bool(self._alt),
                             shift=bool(self._shift))
            if named is None:
                continue
            # a stamp a hair after the poll's own time (mapping error) is clamped: never in the future
            t_s = min(t - self.offset_s, now_s)
            out.append(KeyInput(key=named[0], char=named[1], t_s=t_s, uncertainty_s=unc, source="ptb"))
        return out

    def next_due_s(self) -> float | None:
        return None

    def hold_until(self, t_s: float) -> None:
        """Nothing to hold: a person's early presses are discarded by the runner instead."""

    def close(self) -> None:
        for kb in self._queues:
            try:
                kb.queue_stop()
                kb._release_queue()
            except Exception:  # closing must not hide the session's own error
                pass
        self._queues = []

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


KEYBOARDS = ("auto", "sdl", "ptb")


def open_keyboard(kind: str, display: Display, clock: Clock) -> InputSource:
    """The participant's keyboard source for ``--keyboard``.

    ``sdl``: :class:`study.agents.KeyboardSource`; ``ptb``:
    :class:`PtbKeyboardSource` (an error if it cannot open); ``auto``: ``ptb``
    on a real X11 window with the real clock when it opens, else ``sdl``.
    """
    if kind not in KEYBOARDS:
        raise InputError(f"--keyboard must be one of {', '.join(KEYBOARDS)}, got {kind!r}")
    if kind == "sdl":
        return KeyboardSource(display)
    if kind == "ptb":
        return PtbKeyboardSource(display, clock)
    if getattr(display, "driver", "") == "x11" and getattr(clock, "name", "") == "real":
        try:
            return PtbKeyboardSource(display, clock)
        except InputError:
            pass
    return KeyboardSource(display)
