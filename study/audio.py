"""The tone task's audio: a sample-accurate tone mixer and the sinks the runner plays tones through.

This is the only module that imports ``sounddevice`` (PortAudio), and only
inside the functions that open a stream, so the rest of the project (and
``--audio none``) works on a machine without PortAudio. ``pygame.mixer`` is
never used: its buffering adds about 100 ms of latency and gives no output
time stamps.

Pieces
------

:class:`ToneMixer`
    Pure numpy. Holds tone onsets in *samples* of an output stream and
    renders any block ``[start_sample, start_sample + n)`` with every tone
    that overlaps it, so rendering in blocks of any size gives the same
    samples as rendering all at once.
:class:`SoundDeviceSink`
    One persistent ``sounddevice.OutputStream`` for the whole session whose
    callback runs the mixer. The runner gives it each trial's tones in
    session-clock seconds; the callback turns each into a sample position
    just before it is due (using the block's ``outputBufferDacTime``), and
    logs each onset at the DAC time of its sample, mapped to the session
    clock.
:class:`NullSink`
    No sound: reports each tone's onset at its scheduled session time once
    the session clock passes it (``--audio none``; virtual clocks, pilot runs).
:func:`open_sink`
    ``--audio auto|sounddevice|none``, with the fix in the message when
    PortAudio or an output device is missing.
:func:`play_test_tone`
    The pre-session rig check (``wisar run --check``).

The sink interface (both sinks; declared as :class:`study.interfaces.ToneSink`)
-------------------------------------------------------------------------------

``name`` (``"sounddevice"`` or ``"none"``, recorded as session.json
``audio``); ``start()`` (before the first participant screen; raises
``InputError`` if the device cannot be opened); ``schedule_trial(tones,
video_start_s)`` with the schedule's ``[{"onset_s", "pitch"}]`` (seconds from
the video's first frame) and the session time of that first frame;
``poll_onsets() -> list[(pitch, onset_session_s)]`` (each tone once, in
onset order, to log as ``tone_onset`` events); ``cancel()`` (drop the tones
not yet finished, for an interrupted or aborted trial); ``stop()`` (stop the
stream); ``close()`` (stop and release the device; idempotent). Sinks are
context managers (``with open_sink(...) as sink`` starts and closes).

Clocks
------

PortAudio time stamps (``stream.time`` and the callback's ``time`` fields)
share one time base, which on Linux/ALSA is the wall clock, not the session
clock. The sink measures ``offset_s = now() - stream.time`` (the reading
with the shortest ``now()`` bracket out of several) when it starts and again
at each ``schedule_trial``, and maps ``session_s = stream_s + offset_s``.
Some PortAudio host APIs report ``outputBufferDacTime`` as 0 (WDM-KS,
PortAudio issue 531); then the sink uses ``currentTime`` plus the stream's
output latency, and failing that the stream start time plus samples played.
"""

from __future__ import annotations

import bisect
import math
import queue
import time
from dataclasses import dataclass
from typing import Any, Callable, Iterable, Mapping, Sequence

import numpy as np

from wisar_common.errors import InputError
from wisar_common.formats.schedule import PITCHES, ToneConfig

#: How to install PortAudio, shown when ``import sounddevice`` fails with OSError.
PORTAUDIO_HELP = ("install PortAudio: 'sudo apt-get install libportaudio2' on Debian/Ubuntu, "
                  "'brew install portaudio' on macOS (Windows: the sounddevice wheel includes it); "
                  "or use '--audio none' for a pilot run without sound")

AUDIO_MODES = ("auto", "sounddevice", "none")


@dataclass(frozen=True)
class ToneShape:
    """One tone: a sine with raised-cosine fade-in and fade-out.

    Attributes
    ----------
    frequency_hz : float
    duration_s : float
        Whole length including the ramps.
    ramp_s : float
        Length of each raised-cosine ramp (0.5 - 0.5 cos) at start and end.
    level : float
        Peak amplitude (full scale 1.0).
    """

    frequency_hz: float
    duration_s: float
    ramp_s: float
    level: float

    def waveform(self, sample_rate_hz: float) -> np.ndarray:
        """The tone's samples, float32 of shape ``(round(duration_s * rate),)``.

        Sample ``i`` is ``level * env(i) * sin(2 pi f i / rate)``: the phase
        is zero at the onset sample, so the tone starts at exactly 0.
        """
        n = int(round(self.duration_s * sample_rate_hz))
        i = np.arange(n, dtype=np.float64)
        wave = self.level * np.sin(2 * np.pi * self.frequency_hz * i / sample_rate_hz)
        n_ramp = int(round(self.ramp_s * sample_rate_hz))
        if n_ramp > 0:
            ramp = 0.5 - 0.5 * np.cos(np.pi * np.arange(n_ramp) / n_ramp)
            wave[:n_ramp] *= ramp
            wave[n - n_ramp:] *= ramp[::-1]
        return wave.astype(np.float32)


def tone_shapes(config: ToneConfig = ToneConfig()) -> dict[str, ToneShape]:
    """The ``high`` and ``low`` tone of a :class:`~wisar_common.formats.schedule.ToneConfig`."""
    return {pitch: ToneShape(frequency_hz=config.high_hz if pitch == "high" else config.low_hz,
                             duration_s=config.tone_duration_s, ramp_s=config.ramp_s, level=config.level)
            for pitch in PITCHES}


class ToneMixer:
    """Mixes scheduled tones into blocks of an output stream, sample-accurately.

    Parameters
    ----------
    sample_rate_hz : float
    shapes : mapping of str to ToneShape
        The tone per pitch name (see :func:`tone_shapes`).
    channels : int
        Output channels; every channel gets the same (mono) signal.

    Notes
    -----
    Sample positions are integers on the stream's timeline (sample 0 = the
    first sample the stream outputs). Rendering sums, for each output sample,
    the overlapping tones' samples in the order of their onsets, so the
    result does not depend on how the timeline is cut into blocks. Not
    thread-safe: the sound device sink uses it from the audio callback only.
    """

    def __init__(self, sample_rate_hz: float, shapes: Mapping[str, ToneShape], *, channels: int = 2) -> None:
        if not (isinstance(sample_rate_hz, (int, float)) and sample_rate_hz > 0):
            raise InputError(f"sample_rate_hz: expected a positive number, got {sample_rate_hz!r}")
        if not isinstance(channels, int) or channels < 1:
            raise InputError(f"channels: expected a positive integer, got {channels!r}")
        self.sample_rate_hz = float(sample_rate_hz)
        self.channels = channels
        self._waves = {p: s.waveform(self.sample_rate_hz) for p, s in shapes.items()}
        self._max_len = max((len(w) for w in self._waves.values()), default=0)
        # Parallel sorted lists: onset sample, insertion number (ties keep insertion order), pitch.
        self._keys: list[tuple[int, int]] = []
        self._pitches: list[str] = []
        self._count = 0

    @property
    def scheduled(self) -> tuple[tuple[int, str], ...]:
        """The tones held, ``(onset_sample, pitch)`` in onset order."""
        return tuple((k[0], p) for k, p in zip(self._keys, self._pitches))

    def tone_length(self, pitch: str) -> int:
        """Length in samples of the tone ``pitch``."""
        return len(self._waves[pitch])

    def add(self, pitch: str, onset_sample: int) -> None:
        """Schedule tone ``pitch`` to start at stream sample ``onset_sample``."""
        if pitch not in self._waves:
            raise InputError(f"pitch: expected one of {sorted(self._waves)}, got {pitch!r}")
        key = (int(onset_sample), self._count)
        self._count += 1
        i = bisect.bisect_right(self._keys, key)
        self._keys.insert(i, key)
        self._pitches.insert(i, pitch)

    def add_s(self, pitch: str, onset_s: float) -> int:
        """Schedule a tone at ``onset_s`` seconds on the stream's timeline (sample 0 = 0 s).

        Returns the onset sample, ``round(onset_s * sample_rate_hz)``.
        """
        sample = int(round(onset_s * self.sample_rate_hz))
        self.add(pitch, sample)
        return sample

    def _overlapping(self, start_sample: int, n: int) -> range:
        lo = bisect.bisect_left(self._keys, (start_sample - self._max_len + 1, -1))
        hi = bisect.bisect_left(self._keys, (start_sample + n, -1))
        return range(lo, hi)

    def render(self, start_sample: int, n: int) -> np.ndarray:
        """The samples ``[start_sample, start_sample + n)``.

        Returns
        -------
        ndarray, float32, shape (n, channels)
        """
        mono = np.zeros(n, dtype=np.float32)
        end = start_sample + n
        for i in self._overlapping(start_sample, n):
            onset = self._keys[i][0]
            wave = self._waves[self._pitches[i]]
            a = max(onset, start_sample)
            b = min(onset + len(wave), end)
            if b > a:
                mono[a - start_sample:b - start_sample] += wave[a - onset:b - onset]
        return np.repeat(mono[:, None], self.channels, axis=1)

    def onsets_in(self, start_sample: int, n: int) -> list[tuple[str, int]]:
        """Tones whose onset sample lies in ``[start_sample, start_sample + n)``: ``(pitch, onset_sample)``."""
        lo = bisect.bisect_left(self._keys, (start_sample, -1))
        hi = bisect.bisect_left(self._keys, (start_sample + n, -1))
        return [(self._pitches[i], self._keys[i][0]) for i in range(lo, hi)]

    def forget_before(self, sample: int) -> None:
        """Drop tones that end at or before ``sample`` (they can no longer sound)."""
        keep = [i for i, k in enumerate(self._keys) if k[0] + len(self._waves[self._pitches[i]]) > sample]
        if len(keep) != len(self._keys):
            self._keys = [self._keys[i] for i in keep]
            self._pitches = [self._pitches[i] for i in keep]

    def clear(self) -> None:
        """Drop every tone."""
        self._keys.clear()
        self._pitches.clear()


def _tone_times(tones: Iterable[Mapping[str, Any]], video_start_s: float) -> list[tuple[float, str]]:
    out = []
    for j, tone in enumerate(tones):
        pitch = tone.get("pitch") if isinstance(tone, Mapping) else None
        onset = tone.get("onset_s") if isinstance(tone, Mapping) else None
        if pitch not in PITCHES or not isinstance(onset, (int, float)) or not math.isfinite(onset):
            raise InputError(f"tones[{j}]: expected {{'onset_s': seconds, 'pitch': one of {PITCHES}}}, got {tone!r}")
        out.append((float(video_start_s) + float(onset), str(pitch)))
    out.sort()
    return out


@dataclass(frozen=True)
class PlayedTone:
    """A tone onset as the sink logged it.

    Attributes
    ----------
    pitch : str
    onset_session_s : float
        Logged onset, session clock seconds.
    scheduled_session_s : float
        When the schedule asked for it, session clock seconds.
    onset_sample : int
        Its first sample on the stream's timeline (NullSink: -1).
    block_start_sample : int
        First sample of the callback block that started it (NullSink: -1).
    block_dac_stream_s : float
        That block's output DAC time, PortAudio stream clock (NullSink: nan).
    """

    pitch: str
    onset_session_s: float
    scheduled_session_s: float
    onset_sample: int = -1
    block_start_sample: int = -1
    block_dac_stream_s: float = math.nan


class NullSink:
    """No sound; tone onsets are reported at their scheduled session times.

    Parameters
    ----------
    now : callable returning float
        The session clock, seconds (real or virtual).

    Notes
    -----
    ``poll_onsets`` returns every scheduled tone whose session time is at or
    before ``now()``, once, in onset order, with the scheduled time as its
    onset. Used for ``--audio none`` (recorded in session.json) and with the
    virtual clock.
    """

    name = "none"

    def __init__(self, *, now: Callable[[], float]) -> None:
        self._now = now
        self._pending: list[tuple[float, str]] = []
        self.history: list[PlayedTone] = []
        self.started = False

    def start(self) -> None:
        self.started = True

    def schedule_trial(self, tones: Sequence[Mapping[str, Any]], video_start_s: float) -> list[tuple[str, float]]:
        """Queue a trial's tones; returns ``(pitch, scheduled_session_s)`` for each, in onset order."""
        times = _tone_times(tones, video_start_s)
        self._pending = sorted(self._pending + times)
        return [(p, t) for t, p in times]

    def poll_onsets(self) -> list[tuple[str, float]]:
        t_now = self._now()
        due = [x for x in self._pending if x[0] <= t_now]
        if due:
            self._pending = self._pending[len(due):]
        for t, p in due:
            self.history.append(PlayedTone(pitch=p, onset_session_s=t, scheduled_session_s=t))
        return [(p, t) for t, p in due]

    def cancel(self) -> None:
        self._pending = []

    def stop(self) -> None:
        self.started = False

    def close(self) -> None:
        self.cancel()
        self.started = False

    def describe(self) -> dict[str, Any]:
        """What to record about the audio path (session.json ``config``)."""
        return {"sink": self.name}

    def __enter__(self) -> "NullSink":
        self.start()
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def _import_sounddevice():
    """``import sounddevice``, turning a missing PortAudio into an InputError with the fix."""
    try:
        import sounddevice  # noqa: PLC0415 - device imports stay inside the function that needs them
    except OSError as exc:  # sounddevice raises OSError when the PortAudio library is not found
        raise InputError(f"audio: PortAudio library not found ({exc}); {PORTAUDIO_HELP}") from None
    except ImportError as exc:
        raise InputError(f"audio: the Python package 'sounddevice' is not installed ({exc}); "
                         "install it with 'pip install sounddevice', or use '--audio none' for a pilot run") from None
    return sounddevice


def _device_listing(sd) -> str:
    try:
        text = str(sd.query_devices()).strip()
    except Exception as exc:  # listing is only for the message; never hide the real problem
        return f"(could not list devices: {exc})"
    return text.replace("\n", " | ") if text else "(PortAudio lists no devices at all)"


def _check_output_device(sd, device: int | str | None) -> dict:
    """The output device's info dict, or InputError saying there is none and listing what there is."""
    try:
        info = sd.query_devices(device, kind="output") if device is None else sd.query_devices(device)
    except (ValueError, sd.PortAudioError) as exc:
        what = "no default audio output device" if device is None else f"audio output device {device!r} not found"
        raise InputError(f"audio: {what} ({exc}); PortAudio lists: {_device_listing(sd)}; connect headphones "
                         "or choose another output device ('python -m sounddevice' lists them), "
                         "or use '--audio none' for a pilot run") from None
    if int(info.get("max_output_channels", 0)) < 1:
        raise InputError(f"audio: device {info.get('name')!r} has no output channels; PortAudio lists: "
                         f"{_device_listing(sd)}; choose an output device ('python -m sounddevice' lists them), "
                         "or use '--audio none' for a pilot run")
    return info


class SoundDeviceSink:
    """Tones through one persistent ``sounddevice.OutputStream`` for the whole session.

    Parameters
    ----------
    now : callable returning float
        The session clock, seconds. Must be a real clock (a virtual clock
        has no relation to the sound card; use :class:`NullSink`).
    config : ToneConfig
        Pitches, duration, ramps and level of the tones.
    device : int or str, optional
        PortAudio output device (index or name substring); default the
        system's default output.
    sample_rate_hz : float, optional
        Default: the device's default sample rate.
    channels : int
        1 or 2 (default 2: the same signal in both ears).
    blocksize : int
        Frames per callback; 0 (default) lets PortAudio choose. Onsets are
        sample-accurate whatever the block size.
    latency : str or float
        PortAudio's suggested latency (``"low"`` by default).
    horizon_s : float
        A tone is given its sample position when it is due within this many
        seconds (0.25), from the freshest block time stamps, so drift between
        the sound card's clock and the session clock does not accumulate.
    tap : callable, optional
        ``tap(start_sample, dac_stream_s, block)`` called from the callback
        with a copy of each output block (float32, shape (n, channels)); for
        tests and diagnostics only.

    Notes
    -----
    A tone whose time has already passed when it comes into the horizon
    (scheduled late) starts at the next block and is logged when it actually
    starts. ``underflows`` counts callback blocks flagged ``output_underflow``.
    """

    name = "sounddevice"

    def __init__(self, *, now: Callable[[], float], config: ToneConfig = ToneConfig(),
                 device: int | str | None = None, sample_rate_hz: float | None = None, channels: int = 2,
                 blocksize: int = 0, latency: str | float = "low", horizon_s: float = 0.25,
                 tap: Callable[[int, float, np.ndarray], None] | None = None) -> None:
        if channels not in (1, 2):
            raise InputError(f"channels: expected 1 or 2, got {channels!r}")
        if not (isinstance(horizon_s, (int, float)) and horizon_s > 0):
            raise InputError(f"horizon_s: expected a positive number of seconds, got {horizon_s!r}")
        self._now = now
        self.config = config
        self.device = device
        self._requested_rate = sample_rate_hz
        self.channels = channels
        self.blocksize = int(blocksize)
        self.latency = latency
        self.horizon_s = float(horizon_s)
        self._tap = tap
        self._stream = None
        self._mixer: ToneMixer | None = None
        self.sample_rate_hz: float | None = None
        self.device_name: str | None = None
        self.output_latency_s: float | None = None
        self.offset_s = math.nan
        self._commands: queue.SimpleQueue = queue.SimpleQueue()
        self._played: queue.SimpleQueue = queue.SimpleQueue()
        self._pending: list[tuple[float, str]] = []
        self._next_sample = 0
        self._start_stream_s = math.nan
        self._error: BaseException | None = None
        self.underflows = 0
        #: how far ahead of real time a block may be computed before the callback waits (:meth:`_pace`), seconds
        self.pace_lead_s = math.nan
        #: callbacks that waited: 0 on a sound card, about every block on a device that never blocks
        self.paced_waits = 0
        self._pace_origin = -math.inf
        self.history: list[PlayedTone] = []

    # -- the parts that do not need a device (used by the callback) -----------------

    def _prepare(self, sample_rate_hz: float) -> None:
        self.sample_rate_hz = float(sample_rate_hz)
        self._mixer = ToneMixer(self.sample_rate_hz, tone_shapes(self.config), channels=self.channels)
        self._next_sample = 0
        # (pitch, onset sample) -> the session time the schedule asked for; filled and emptied by the callback.
        self._scheduled_at: dict[tuple[str, int], float] = {}

    def _process_block(self, outdata: np.ndarray, frames: int, dac_stream_s: float) -> None:
        """Fill one output block (shape (frames, channels)) and log the onsets in it.

        ``dac_stream_s`` is the PortAudio stream time at which the block's
        first sample reaches the DAC.
        """
        mixer = self._mixer
        rate = self.sample_rate_hz
        s = self._next_sample
        while True:
            try:
                cmd = self._commands.get_nowait()
            except queue.Empty:
                break
            if cmd is None:  # cancel
                self._pending = []
                self._scheduled_at.clear()
                mixer.clear()
            else:
                self._pending = sorted(self._pending + cmd)
        offset = self.offset_s
        block_session_s = dac_stream_s + offset
        n_due = 0
        for t_session, pitch in self._pending:
            if t_session - block_session_s >= self.horizon_s:
                break
            onset = s + int(round((t_session - block_session_s) * rate))
            # A tone that is already due (scheduled late) starts now rather than being cut.
            mixer.add(pitch, max(onset, s))
            self._scheduled_at[(pitch, max(onset, s))] = t_session
            n_due += 1
        if n_due:
            self._pending = self._pending[n_due:]
        outdata[:] = mixer.render(s, frames)
        for pitch, onset in mixer.onsets_in(s, frames):
            self._played.put(PlayedTone(pitch=pitch, onset_session_s=dac_stream_s + (onset - s) / rate + offset,
                                        scheduled_session_s=self._scheduled_at.pop((pitch, onset), math.nan),
                                        onset_sample=onset, block_start_sample=s, block_dac_stream_s=dac_stream_s))
        mixer.forget_before(s + frames)
        if self._tap is not None:
            self._tap(s, dac_stream_s, outdata.copy())
        self._next_sample = s + frames

    def _pace(self, frames: int) -> None:
        """Wait, in the callback, until this block is due: a device that never blocks is paced like a sound card.

        A sound card asks for a block only when its buffer has room, so its
        callbacks run at most the stream's latency ahead of real time and this
        never waits. A device that never blocks (ALSA's null device, some
        virtual and network sinks) makes PortAudio call back as fast as it can:
        measured 60 000-82 000 callbacks a second on ALSA's null device here,
        177 times real time, whatever the block size or latency, each callback
        taking Python's GIL from the window's thread (sessions dropped 2-87 % of
        their frames). The block's due time is ``origin + first sample / rate``,
        with ``origin`` the latest time implied by any block so far (so a device
        slower than its nominal rate moves it on and is never held back); the
        callback sleeps (releasing the GIL) while it is more than
        :attr:`pace_lead_s` ahead of that.
        """
        now = time.monotonic()
        position_s = self._next_sample / self.sample_rate_hz
        origin = now - position_s
        if not origin <= self._pace_origin:  # behind (or the first block): start counting from here
            self._pace_origin = origin
            return
        ahead_s = self._pace_origin + position_s - now
        if ahead_s > self.pace_lead_s:
            self.paced_waits += 1
            time.sleep(ahead_s - self.pace_lead_s)

    def _callback(self, outdata, frames, time_info, status) -> None:
        try:
            if status.output_underflow:
                self.underflows += 1
            self._pace(frames)
            dac = time_info.outputBufferDacTime
            if not dac > 0:  # host APIs that leave it 0 (PortAudio issue 531)
                cur = time_info.currentTime
                if cur > 0:
                    dac = cur + (self.output_latency_s or 0.0)
                else:
                    dac = self._start_stream_s + self._next_sample / self.sample_rate_hz
            self._process_block(outdata, frames, dac)
        except BaseException as exc:  # an exception would kill the stream silently: keep it for poll_onsets
            self._error = exc
            outdata.fill(0)
            import sounddevice as sd  # already imported by start()

            raise sd.CallbackAbort from exc

    # -- the interface -----------------------------------------------------------------

    def _measure_offset(self, *, tries: int = 7) -> float:
        """``now() - stream.time`` from the reading with the shortest ``now()`` bracket."""
        best = (math.inf, math.nan)
        for _ in range(tries):
            t0 = self._now()
            st = self._stream.time
            t1 = self._now()
            if t1 - t0 < best[0]:
                best = (t1 - t0, 0.5 * (t0 + t1) - st)
        return best[1]

    def start(self) -> None:
        """Open and start the stream (once per session). Raises InputError if the device cannot be opened."""
        if self._stream is not None:
            if self._stream.stopped:
                self._stream.start()
            return
        sd = _import_sounddevice()
        info = _check_output_device(sd, self.device)
        rate = float(self._requested_rate or info["default_samplerate"])
        self._prepare(rate)
        try:
            stream = sd.OutputStream(samplerate=rate, blocksize=self.blocksize, device=self.device,
                                     channels=self.channels, dtype="float32", latency=self.latency,
                                     callback=self._callback)
        except (sd.PortAudioError, ValueError) as exc:
            raise InputError(f"audio: cannot open output device {info.get('name')!r} at {rate:g} Hz, "
                             f"{self.channels} channel(s) ({exc}); try another output device or sample rate "
                             "('python -m sounddevice' lists them), or use '--audio none' for a pilot run") from None
        self._stream = stream
        self.device_name = str(info.get("name"))
        self.output_latency_s = float(stream.latency)
        # a sound card's callbacks run at most its latency (plus a block) ahead; 0.1 s more is kept as margin
        self.pace_lead_s = self.output_latency_s + 2 * max(self.blocksize, 1024) / rate + 0.1
        self.offset_s = self._measure_offset()
        self._start_stream_s = stream.time + self.output_latency_s
        stream.start()

    def schedule_trial(self, tones: Sequence[Mapping[str, Any]], video_start_s: float) -> list[tuple[str, float]]:
        """Queue a trial's tones (``onset_s`` from the video's first frame, shown at session time
        ``video_start_s``); returns ``(pitch, scheduled_session_s)`` for each, in onset order."""
        if self._stream is None:
            raise RuntimeError("SoundDeviceSink.schedule_trial before start()")
        times = _tone_times(tones, video_start_s)
        self.offset_s = self._measure_offset()
        self._commands.put(times)
        return [(p, t) for t, p in times]

    def poll_onsets(self) -> list[tuple[str, float]]:
        """The onsets played since the last call: ``(pitch, onset_session_s)`` in onset order.

        Raises
        ------
        RuntimeError
            If the audio callback failed (the stream then stops).
        """
        if self._error is not None:
            raise RuntimeError(f"audio callback failed: {self._error!r}") from self._error
        out = []
        while True:
            try:
                tone = self._played.get_nowait()
            except queue.Empty:
                break
            self.history.append(tone)
            out.append((tone.pitch, tone.onset_session_s))
        return out

    def cancel(self) -> None:
        """Silence the tones of the current trial (playing or not yet played)."""
        self._commands.put(None)

    def stop(self) -> None:
        """Stop the stream (no more callbacks); ``start()`` resumes it."""
        if self._stream is not None and not self._stream.stopped:
            self._stream.stop()

    def close(self) -> None:
        """Stop the stream and release the device. Safe to call more than once."""
        if self._stream is not None:
            try:
                self._stream.stop()
            finally:
                self._stream.close()
            self._stream = None

    def describe(self) -> dict[str, Any]:
        """What to record about the audio path (session.json ``config``)."""
        return {"sink": self.name, "device": self.device_name, "sample_rate_hz": self.sample_rate_hz,
                "channels": self.channels, "blocksize": self.blocksize, "output_latency_s": self.output_latency_s,
                "underflows": self.underflows, "paced_waits": self.paced_waits}

    def __enter__(self) -> "SoundDeviceSink":
        self.start()
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def open_sink(mode: str, *, now: Callable[[], float], config: ToneConfig = ToneConfig(),
              device: int | str | None = None, **options: Any):
    """The sink for ``--audio MODE``.

    Parameters
    ----------
    mode : str
        ``none``: a :class:`NullSink`. ``sounddevice`` or ``auto``: a
        :class:`SoundDeviceSink` (not started); both need PortAudio and an
        output device, and fail with the fix when either is missing (``auto``
        never falls back to silence: a study session without tones would be
        worthless).
    now : callable
        The session clock, seconds.
    config : ToneConfig
    device : int or str, optional
        Output device for sounddevice.
    **options
        Passed to :class:`SoundDeviceSink` (``sample_rate_hz``, ``blocksize``,
        ``latency``, ``channels``, ``horizon_s``, ``tap``).

    Raises
    ------
    InputError
        Unknown mode; PortAudio missing (with the install command); no output
        device (with PortAudio's device list).
    """
    if mode not in AUDIO_MODES:
        raise InputError(f"--audio: expected one of {', '.join(AUDIO_MODES)}, got {mode!r}")
    if mode == "none":
        return NullSink(now=now)
    sd = _import_sounddevice()
    _check_output_device(sd, device)
    return SoundDeviceSink(now=now, config=config, device=device, **options)


def play_test_tone(mode: str = "auto", *, now: Callable[[], float] = time.monotonic,
                   config: ToneConfig = ToneConfig(), device: int | str | None = None,
                   pitches: Sequence[str] = ("high", "low"), lead_s: float = 0.3, gap_s: float = 0.6,
                   timeout_s: float = 5.0, **options: Any) -> dict[str, Any]:
    """Play each pitch once through the session's audio path: the pre-session rig check.

    Parameters
    ----------
    mode : str
        ``auto``, ``sounddevice`` or ``none`` (as ``--audio``).
    now : callable
        Clock, seconds (default ``time.monotonic``).
    pitches : sequence of str
        Played in this order, ``gap_s`` apart, the first ``lead_s`` after the
        stream starts.
    timeout_s : float
        Give up waiting for the onsets after this long (real time).

    Returns
    -------
    dict
        ``sink`` (name), ``describe`` (device, rate, latency...), ``tones``:
        one ``{pitch, frequency_hz, scheduled_s, logged_s, error_ms}`` per
        tone (``error_ms`` = logged - scheduled onset: the scheduling error
        as PortAudio's DAC time stamps see it; it does not include the sound
        card's own unreported latency), and ``missing`` (pitches never
        reported before the timeout).

    Raises
    ------
    InputError
        As :func:`open_sink`.
    """
    sink = open_sink(mode, now=now, config=config, device=device, **options)
    with sink:
        start = now() + lead_s
        tones = [{"onset_s": i * gap_s, "pitch": p} for i, p in enumerate(pitches)]
        scheduled = sink.schedule_trial(tones, start)
        return wait_for_tones(sink, scheduled, [], now=now, config=config, timeout_s=timeout_s)


def wait_for_tones(sink, scheduled: Sequence[tuple[str, float]], got: Sequence[tuple[str, float]], *,
                   now: Callable[[], float], config: ToneConfig = ToneConfig(),
                   timeout_s: float = 5.0) -> dict[str, Any]:
    """Wait until each scheduled tone has been reported and has sounded; report each one's onset error.

    Parameters
    ----------
    sink : a started :class:`SoundDeviceSink` or :class:`NullSink`
    scheduled : sequence of (pitch, scheduled session time s), in onset order
    got : sequence of (pitch, onset session time s)
        Onsets already taken from ``sink.poll_onsets()`` (the presentation loop's).
    now : callable
        The session clock, seconds.
    timeout_s : float
        Give up waiting for the onsets after this long (real time).

    Returns
    -------
    dict
        As :func:`play_test_tone`.
    """
    got = list(got)
    end_s = (scheduled[-1][1] if scheduled else now()) + config.tone_duration_s
    deadline = time.monotonic() + timeout_s
    while len(got) < len(scheduled) and time.monotonic() < deadline:
        got.extend(sink.poll_onsets())
        time.sleep(0.005)
    while now() < end_s and time.monotonic() < deadline:  # the last tone sounds to its end
        time.sleep(0.005)
    freq = {"high": config.high_hz, "low": config.low_hz}
    report = {"sink": sink.name, "describe": sink.describe(), "tones": [], "missing": []}
    for (pitch, t_sched), logged in zip(scheduled, got + [None] * (len(scheduled) - len(got))):
        if logged is None:
            report["missing"].append(pitch)
            continue
        report["tones"].append({"pitch": pitch, "frequency_hz": freq[pitch], "scheduled_s": t_sched,
                                "logged_s": logged[1], "error_ms": 1000.0 * (logged[1] - t_sched)})
    return report
