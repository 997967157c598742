"""Live frame sources for ``wisar live``: a V4L2 device, any stream FFmpeg reads, or a video file
replayed at its own frame rate; each read on its own thread, every frame stamped on arrival.

A :class:`StreamReader` keeps the last :data:`HISTORY_FRAMES` frames it received (a ring: nothing
grows when the display falls behind) with their arrival stamps (``time.monotonic()``, seconds);
the display takes the newest pair whenever it is ready and counts the frames it never showed as
skipped. A stream that stops (no frame for ``stall_s``, or the decoder gives up) is marked stopped,
its last frame stays readable (the display shows it frozen and marked), and the reader reopens it
every ``retry_s`` until frames come again. A file source plays to its end, then starts again (a
replayed flight loops), its frames paced by the file's frame rate.

Frames are what OpenCV decodes: (H, W, 3) uint8 BGR (an IR stream in a colour container comes as
three equal channels; the fusion pipeline takes it as grey), or (H, W) / uint16 for a V4L2 device
that gives grey or raw counts.
"""

from __future__ import annotations

import math
import os
import re
import threading
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import cv2
import numpy as np

#: Frames kept per stream for pairing by time and the lag estimate's look-back (about 2 s at 30 fps).
HISTORY_FRAMES = 64
#: FFmpeg options for live streams: no input buffering, low-delay decoding (OpenCV's
#: ``OPENCV_FFMPEG_CAPTURE_OPTIONS``, key;value pairs separated by |).
FFMPEG_LOW_DELAY = "fflags;nobuffer|flags;low_delay"

_URL_RE = re.compile(r"^[a-zA-Z][a-zA-Z0-9+.-]*://")


@dataclass(frozen=True)
class SourceSpec:
    """Where a stream comes from.

    Attributes
    ----------
    text : str
        As given on the command line.
    kind : str
        ``"device"`` (V4L2: ``/dev/videoN`` or a bare index ``N``), ``"url"`` (anything with a
        ``scheme://``: udp, rtp, rtsp, http, srt ...) or ``"file"`` (a video file, replayed at its own rate).
    """

    text: str
    kind: str

    @classmethod
    def parse(cls, text: str) -> "SourceSpec":
        text = str(text).strip()
        if _URL_RE.match(text):
            return cls(text, "url")
        if text.isdigit() or text.startswith("/dev/video"):
            return cls(text, "device")
        return cls(text, "file")

    @property
    def is_live(self) -> bool:
        """True for a device or URL (frames come at the sender's pace), False for a replayed file."""
        return self.kind != "file"


def open_source(spec: SourceSpec, *, open_timeout_s: float = 4.0, read_timeout_s: float = 2.0) -> cv2.VideoCapture:
    """Open a source with OpenCV: V4L2 for a device, FFmpeg for a URL or a file.

    Returns the capture, or raises ``OSError`` saying why it could not be opened (no device, nothing
    arrived within ``open_timeout_s``, a file OpenCV cannot read).
    """
    params = [cv2.CAP_PROP_OPEN_TIMEOUT_MSEC, int(open_timeout_s * 1000),
              cv2.CAP_PROP_READ_TIMEOUT_MSEC, int(read_timeout_s * 1000)]
    if spec.kind == "device":
        path = spec.text if not spec.text.isdigit() else f"/dev/video{spec.text}"
        if not os.path.exists(path):
            raise OSError(f"no such video device {path}; list the cameras with 'v4l2-ctl --list-devices' "
                          f"(or ls /dev/video*)")
        cap = cv2.VideoCapture(path, cv2.CAP_V4L2)
    elif spec.kind == "url":
        os.environ.setdefault("OPENCV_FFMPEG_CAPTURE_OPTIONS", FFMPEG_LOW_DELAY)
        cap = cv2.VideoCapture(spec.text, cv2.CAP_FFMPEG, params)
    else:
        if not Path(spec.text).is_file():
            raise OSError(f"no such file {spec.text}; give a video file, a URL (udp://HOST:PORT, rtsp://...) "
                          f"or a device (/dev/videoN)")
        cap = cv2.VideoCapture(spec.text, cv2.CAP_FFMPEG, params)
    if not cap.isOpened():
        cap.release()
        what = {"device": "the device could not be opened (busy, or not a capture device?)",
                "url": f"no stream arrived within {open_timeout_s:g} s; is the sender running and the "
                       f"address right?",
                "file": "OpenCV cannot read it as a video"}[spec.kind]
        raise OSError(f"cannot open {spec.text}: {what}")
    return cap


@dataclass(frozen=True)
class Frame:
    """One frame as it arrived.

    Attributes
    ----------
    index : int
        Number within the stream (0, 1, 2, ... over reconnections; a replayed file's frames skipped to
        keep its rate leave gaps).
    stamp_s : float
        ``time.monotonic()`` when the decoder handed it over, seconds.
    image : ndarray
        (H, W, 3) uint8 BGR, (H, W) uint8 grey or (H, W) uint16 raw counts.
    """

    index: int
    stamp_s: float
    image: np.ndarray


class StreamReader:
    """Reads one source on a daemon thread, keeping its newest frames and counts.

    Parameters
    ----------
    spec : SourceSpec
    name : str
        ``"visible"`` or ``"ir"`` (for messages and the stats).
    on_frame : callable, optional
        Called on the reader thread with each :class:`Frame` (the recorder); must not block.
    stall_s : float
        A live stream that gives no frame for this long is marked stopped.
    retry_s : float
        Pause between attempts to reopen a stopped stream.
    clock : callable
        The stamp clock, seconds (``time.monotonic``).

    Notes
    -----
    ``first_frame(timeout_s)`` waits for the first frame (the command checks its size and colours
    before the window opens). The reader never blocks on the display: the newest frames live in a
    ring of :data:`HISTORY_FRAMES`.
    """

    def __init__(self, spec: SourceSpec, name: str, *, on_frame: Callable[[Frame], None] | None = None,
                 stall_s: float = 1.0, retry_s: float = 0.5, clock: Callable[[], float] = time.monotonic,
                 cap: cv2.VideoCapture | None = None) -> None:
        self.spec = spec
        self.name = name
        self.on_frame = on_frame
        self.stall_s = float(stall_s)
        self.retry_s = float(retry_s)
        self.clock = clock
        self._cap = cap
        self._lock = threading.Lock()
        self._arrived = threading.Condition(self._lock)
        self._history: deque[Frame] = deque(maxlen=HISTORY_FRAMES)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.received = 0
        self._seq = 0  # the next frame's index: frames received, plus those a replay skipped
        self.replay_skipped = 0  # frames of a replayed file skipped undecoded to keep its rate
        self.received_since_open = 0  # frames read since the source was last (re)opened
        self.reconnects = 0
        self.stopped_since: float | None = None  # stamp when the stream was last seen stopping; None: running
        self.fps = 0.0  # the source's nominal rate (container / device), 0 when it says none
        self.error = ""  # why the stream is stopped, for the status line

    # ------------------------------------------------------------ thread
    def start(self) -> "StreamReader":
        self._thread = threading.Thread(target=self._run, name=f"wisar-live-{self.name}", daemon=True)
        self._thread.start()
        return self

    def close(self, timeout_s: float = 3.0) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout_s)
        if self._cap is not None:
            self._cap.release()

    def _open(self) -> cv2.VideoCapture | None:
        try:
            cap = open_source(self.spec, open_timeout_s=2.0, read_timeout_s=max(self.stall_s, 0.5))
        except OSError as exc:
            self.error = str(exc)
            return None
        return cap

    def _run(self) -> None:
        cap = self._cap
        while not self._stop.is_set():
            if cap is None:
                cap = self._open()
                if cap is None:
                    self._stop.wait(self.retry_s)
                    continue
                if self.stopped_since is not None:
                    self.reconnects += 1
            self._cap = cap
            fps = cap.get(cv2.CAP_PROP_FPS)
            self.fps = float(fps) if math.isfinite(fps) and 0 < fps < 1000 else 0.0
            self._read_until_it_stops(cap)
            cap.release()
            cap = self._cap = None
            with self._lock:
                if self.stopped_since is None:
                    self.stopped_since = self.clock()
            if not self.spec.is_live:
                continue  # a replayed file loops: open it again at once
            self._stop.wait(self.retry_s)

    def _read_until_it_stops(self, cap: cv2.VideoCapture) -> None:
        pace = self.fps if not self.spec.is_live and self.fps > 0 else 0.0
        t0 = self.clock()
        n = 0  # frames of this opening, read or skipped
        while not self._stop.is_set():
            if pace:
                # a file replayed at its own rate: frame n is due n / fps after the first; a reader
                # more than a frame behind skips frames undecoded (grab), as a live stream would lose them
                delay = t0 + n / pace - self.clock()
                if delay > 0:
                    self._stop.wait(delay)
                elif delay < -1.0 / pace:
                    if not cap.grab():
                        self.error = "the stream ended"
                        return
                    n += 1
                    self._seq += 1
                    self.replay_skipped += 1
                    continue
            ok, image = cap.read()
            if not ok or image is None:
                self.error = "the stream ended" if not self.spec.is_live else f"no frame for {self.stall_s:g} s"
                return
            stamp = self.clock()
            n += 1
            with self._lock:
                self.received_since_open = n
                frame = Frame(self._seq, stamp, image)
                self._seq += 1
                self.received += 1
                self._history.append(frame)
                self.stopped_since = None
                self.error = ""
                self._arrived.notify_all()
            if self.on_frame is not None:
                self.on_frame(frame)

    # ------------------------------------------------------------ the display's side
    def first_frame(self, timeout_s: float) -> Frame | None:
        """The first frame received, waiting up to ``timeout_s`` for it (None if none came)."""
        deadline = self.clock() + timeout_s
        with self._lock:
            while not self._history:
                left = deadline - self.clock()
                if left <= 0:
                    return None
                self._arrived.wait(min(left, 0.1))
            return self._history[0]

    def history(self) -> list[Frame]:
        """The frames kept, oldest first (a copy of the ring; the images are shared, not copied)."""
        with self._lock:
            return list(self._history)

    def newest_index(self) -> int:
        """Index of the newest frame received, -1 before the first."""
        with self._lock:
            return self._history[-1].index if self._history else -1

    def is_stopped(self, now_s: float | None = None) -> bool:
        """True when the stream has stopped: the reader lost it, or a live one gave nothing for ``stall_s``."""
        now = self.clock() if now_s is None else now_s
        with self._lock:
            if self.stopped_since is not None:
                return True
            return bool(self._history) and self.spec.is_live and now - self._history[-1].stamp_s > self.stall_s
