"""``wisar live --record DIR``: both raw streams as they arrived, in segments, with per-frame stamps.

Layout of DIR (``"format": "wisar-live-recording/1"`` in ``recording.json``, written first)::

    recording.json                 format, streams (size, fps, frames_per_segment), started (UTC)
    visible_00000.mkv, ...         FFV1 (lossless) segments of frames_per_segment frames each
    ir_00000.mkv, ...
    visible_stamps.csv, ir_stamps.csv   n,index,stamp_s: recorded frame n (segment n // frames_per_segment,
                                   frame n % frames_per_segment in it), its arrival index in the stream
                                   and its arrival stamp (time.monotonic(), seconds)

Each segment is a plain video (OpenCV and FFmpeg read it; its container's frame rate is the stream's
nominal rate, the stamps are the truth), so ``wisar sync visible_00000.mkv ir_00000.mkv``, ``wisar cut``
and ``wisar annotate`` take it as it is.

Crash safety: the frames go to an ``ffmpeg`` process per stream (its segment muxer, Matroska clusters
of at most one second). If ``wisar live`` is killed, ffmpeg reads what was already in its pipe and
closes the segment properly; if both are killed, the Matroska file stays readable up to its last
complete cluster (at most the last second is lost). The stamp files are flushed every row and
fsynced once a second. A full disk (or any write error) stops the recording with a message; the
display goes on. Frames the encoder could not keep up with are dropped from the recording, counted.
"""

from __future__ import annotations

import datetime as _dt
import os
import queue
import shutil
import subprocess
import threading
import time
from pathlib import Path

import numpy as np

from wisar_common.outputs import dump_json

RECORDING_FORMAT = "wisar-live-recording/1"
#: Frames waiting for the encoder per stream before new ones are dropped from the recording.
QUEUE_FRAMES = 90


def ffmpeg_command(out_pattern: Path, *, size: tuple[int, int], pix_fmt: str, fps: float,
                   frames_per_segment: int) -> list[str]:
    """The ffmpeg line that encodes raw frames from stdin into FFV1 Matroska segments."""
    return ["ffmpeg", "-hide_banner", "-loglevel", "error", "-y",
            "-f", "rawvideo", "-pix_fmt", pix_fmt, "-s", f"{size[0]}x{size[1]}", "-framerate", f"{fps:.6g}",
            "-i", "pipe:0", "-c:v", "ffv1", "-level", "3", "-g", "1",
            "-f", "segment", "-segment_frames",
            ",".join(str(k * frames_per_segment) for k in range(1, 2000)),
            "-segment_format", "matroska", "-segment_format_options", "cluster_time_limit=1000",
            "-reset_timestamps", "1", str(out_pattern)]


class StreamRecorder:
    """Records one stream: a bounded queue, a writer thread, an ffmpeg process, a stamps CSV.

    Call :meth:`add` from the reader thread (never blocks); :meth:`close` at the end.
    """

    def __init__(self, folder: Path, name: str, *, size: tuple[int, int], grey: bool, fps: float,
                 frames_per_segment: int, on_error) -> None:
        self.folder, self.name = folder, name
        self.size, self.grey = size, grey
        self.frames_per_segment = frames_per_segment
        self.on_error = on_error
        self.written = 0
        self.dropped = 0
        self.error = ""
        self._q: queue.Queue = queue.Queue(maxsize=QUEUE_FRAMES)
        self._stamps = open(folder / f"{name}_stamps.csv", "w", encoding="utf-8", newline="")
        self._stamps.write("n,index,stamp_s\n")
        self._stamps.flush()
        cmd = ffmpeg_command(folder / f"{name}_%05d.mkv", size=size, pix_fmt="gray" if grey else "bgr24",
                             fps=fps, frames_per_segment=frames_per_segment)
        # its own session: a Ctrl+C in the terminal reaches us, and we close its pipe so it finishes the segment
        self._proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.DEVNULL,
                                      stderr=subprocess.PIPE, start_new_session=True)
        self._thread = threading.Thread(target=self._run, name=f"wisar-record-{name}", daemon=True)
        self._thread.start()

    def add(self, index: int, stamp_s: float, image: np.ndarray) -> None:
        if self.error:
            return
        try:
            self._q.put_nowait((index, stamp_s, image))
        except queue.Full:
            self.dropped += 1

    def _run(self) -> None:
        last_sync = time.monotonic()
        while True:
            item = self._q.get()
            if item is None:
                return
            if self.error:
                continue
            index, stamp, image = item
            img = image
            if self.grey and img.ndim == 3:
                img = img[:, :, 0]
            if img.dtype != np.uint8:
                img = (img >> 8).astype(np.uint8)  # raw counts: the top 8 bits (FFV1 gray16 would need its own path)
            try:
                self._proc.stdin.write(np.ascontiguousarray(img).data)
                self._stamps.write(f"{self.written},{index},{stamp:.6f}\n")
                self._stamps.flush()
                if time.monotonic() - last_sync >= 1.0:
                    os.fsync(self._stamps.fileno())
                    last_sync = time.monotonic()
                self.written += 1
            except (OSError, ValueError) as exc:
                self._fail(exc)

    def _fail(self, exc: BaseException) -> None:
        detail = ""
        if self._proc.poll() is not None and self._proc.stderr is not None:
            try:
                detail = self._proc.stderr.read().decode(errors="replace").strip().splitlines()[-1:]
                detail = detail[0] if detail else ""
            except (OSError, ValueError):
                detail = ""
        reason = detail or getattr(exc, "strerror", None) or str(exc)
        free = shutil.disk_usage(self.folder).free if self.folder.exists() else 0
        if free < 4 * self.size[0] * self.size[1] * 3:
            reason = f"the disk is full ({reason})"
        self.error = f"recording of {self.name} stopped after {self.written} frames: {reason}"
        self.on_error(self.error)

    def close(self, timeout_s: float = 20.0) -> None:
        self._q.put(None)
        self._thread.join(timeout_s)
        try:
            self._proc.stdin.close()
        except OSError:
            pass
        try:
            self._proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self._proc.kill()
        try:
            self._stamps.flush()
            os.fsync(self._stamps.fileno())
        except OSError:
            pass
        self._stamps.close()

    def state(self) -> dict:
        return {"written": self.written, "dropped": self.dropped, "error": self.error}


class Recorder:
    """Both streams' :class:`StreamRecorder` s and ``recording.json``.

    Parameters
    ----------
    folder : path
        Created if missing; must not hold a recording already.
    streams : dict
        ``{"visible": (size, grey, fps), "ir": (size, grey, fps)}``.
    segment_s : float
        Segment length, seconds of the stream's nominal rate.
    """

    def __init__(self, folder: str | Path, streams: dict, *, segment_s: float = 60.0) -> None:
        self.folder = Path(folder)
        self.messages: list[str] = []
        self.folder.mkdir(parents=True, exist_ok=True)
        meta = {"format": RECORDING_FORMAT,
                "started_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
                "clock": "time.monotonic, seconds", "streams": {}}
        self.streams: dict[str, StreamRecorder] = {}
        for name, (size, grey, fps) in streams.items():
            per = max(1, int(round(segment_s * fps)))
            meta["streams"][name] = {"size": list(size), "fps": fps, "frames_per_segment": per,
                                     "segments": f"{name}_NNNNN.mkv", "stamps": f"{name}_stamps.csv"}
        tmp = self.folder / ".recording.json.tmp"
        with open(tmp, "w", encoding="utf-8") as fh:
            dump_json(meta, fh, indent=1)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, self.folder / "recording.json")
        for name, (size, grey, fps) in streams.items():
            self.streams[name] = StreamRecorder(self.folder, name, size=size, grey=grey, fps=fps,
                                                frames_per_segment=meta["streams"][name]["frames_per_segment"],
                                                on_error=self.messages.append)

    def add(self, name: str, index: int, stamp_s: float, image: np.ndarray) -> None:
        self.streams[name].add(index, stamp_s, image)

    def close(self) -> None:
        for r in self.streams.values():
            r.close()

    def state(self) -> dict:
        return {"folder": str(self.folder), **{n: r.state() for n, r in self.streams.items()}}
