"""The session clock: one monotonic clock of session seconds, real or virtual.

Every time the runner logs (``t_s`` in events.csv, responses.csv,
questionnaire.csv) comes from one clock (:class:`study.interfaces.Clock`). The runner never calls
``time`` itself: it asks the clock for ``now()`` and waits with
``sleep_until(t_s)``. Swapping the clock is what lets a program play a whole
session faster than real time.

- :class:`RealClock`: ``time.perf_counter`` (monotonic, sub-microsecond
  resolution on Linux), shifted so that the session started at 0 s (or at
  ``offset_s`` for a resumed session, so ``t_s`` continues across a resume).
- :class:`VirtualClock`: time moves only when the runner waits;
  ``sleep_until(t)`` jumps to ``t``. With ``real_s_per_s > 0`` every virtual
  wait also sleeps that fraction in real time, which slows a virtual session
  down enough for a test to kill it in the middle of a video.
"""

from __future__ import annotations

import time

from wisar_common.errors import InputError


class RealClock:
    """Wall-clock session time from ``time.perf_counter``.

    Parameters
    ----------
    offset_s : float
        Session time at construction (0 for a new session, the last logged
        ``t_s`` for a resumed one).
    spin_s : float
        The last ``spin_s`` seconds of a wait are spent polling
        ``perf_counter`` instead of in ``time.sleep``, whose wake-up is late by
        up to ~0.1 ms on Linux and more elsewhere. Spinning holds the GIL,
        so keep it short: the decoding thread runs while this one sleeps.
    """

    name = "real"

    def __init__(self, *, offset_s: float = 0.0, spin_s: float = 0.0002) -> None:
        self._origin = time.perf_counter() - float(offset_s)
        self._spin_s = float(spin_s)

    def now(self) -> float:
        return time.perf_counter() - self._origin

    def sleep_until(self, t_s: float) -> None:
        remaining = t_s - self.now()
        if remaining > self._spin_s:
            time.sleep(remaining - self._spin_s)
        while self.now() < t_s:
            pass


class VirtualClock:
    """Session time that advances only when the runner waits.

    Parameters
    ----------
    offset_s : float
        Session time at construction.
    real_s_per_s : float
        Real seconds slept per virtual second waited (0: as fast as the
        machine goes). A test sets e.g. 0.2 to make a 3 s video last 0.6 s of
        real time so it can kill the runner in the middle of it.
    """

    name = "virtual"

    def __init__(self, *, offset_s: float = 0.0, real_s_per_s: float = 0.0) -> None:
        if real_s_per_s < 0:
            raise ValueError(f"real_s_per_s must be >= 0, got {real_s_per_s}")
        self._t_s = float(offset_s)
        self._real_s_per_s = float(real_s_per_s)

    def now(self) -> float:
        return self._t_s

    def sleep_until(self, t_s: float) -> None:
        dt = t_s - self._t_s
        if dt > 0:
            if self._real_s_per_s:
                time.sleep(dt * self._real_s_per_s)
            self._t_s = float(t_s)

    def advance(self, dt_s: float) -> None:
        """Move time on by ``dt_s`` seconds (>= 0)."""
        self.sleep_until(self._t_s + max(0.0, float(dt_s)))


def make_clock(kind: str, *, offset_s: float = 0.0, virtual_real_s_per_s: float = 0.0) -> RealClock | VirtualClock:
    """Build the clock named by ``--clock`` (``real`` or ``virtual``)."""
    if kind == "real":
        return RealClock(offset_s=offset_s)
    if kind == "virtual":
        return VirtualClock(offset_s=offset_s, real_s_per_s=virtual_real_s_per_s)
    raise InputError(f"clock must be 'real' or 'virtual', got {kind!r}")
