"""Reading and writing video files with OpenCV, with errors that name the file.

Every stage that touches video files goes through here, so codec choice and
the checks on what OpenCV can and cannot decode live in one place.

Codecs: ``.mp4`` is written as MPEG-4 part 2 (``mp4v``, small, lossy),
``.mkv`` as FFV1 (lossless, large), ``.avi`` as MJPG. OpenCV's pip wheels
carry FFmpeg, so these work without system codecs.

Frame sizes: OpenCV's FFmpeg writers (all three codecs, measured with
OpenCV 5.1) silently drop the last column and row of an odd width or height
(1343x1009 is stored as 1342x1008). :class:`VideoWriter` therefore refuses an
odd size (``InputError`` naming the file and the size), or with
``pad_odd=True`` pads each frame with one black column / row at the right /
bottom and says so in :attr:`VideoWriter.padding_note`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import os

import cv2
import numpy as np

from wisar_common.errors import InputError

FOURCC_BY_SUFFIX = {".mp4": "mp4v", ".mkv": "FFV1", ".avi": "MJPG"}

# FFmpeg's own log lines ("moov atom not found") would reach the user's terminal beside our one-line
# message; OpenCV reads this variable when it first opens a file with FFmpeg. A user's own setting wins.
os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")

#: File signatures of still images, which OpenCV's FFmpeg backend "opens" as a one-frame video.
_IMAGE_MAGIC = {b"\x89PNG\r\n\x1a\n": "PNG", b"\xff\xd8\xff": "JPEG", b"BM": "BMP", b"II*\x00": "TIFF",
                b"MM\x00*": "TIFF", b"GIF8": "GIF"}


def still_image_kind(path: str | Path) -> str:
    """'PNG', 'JPEG', ... when the file is a still image whatever its suffix, else ''."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(8)
    except OSError:
        return ""
    for magic, kind in _IMAGE_MAGIC.items():
        if head.startswith(magic):
            return kind
    return ""


def unreadable_reason(path: str | Path) -> str:
    """Why OpenCV cannot open ``path`` as a video, with what to do (for messages)."""
    kind = still_image_kind(path)
    if kind:
        return (f"is a {kind} image, not a video (a renamed file?); give the video file, or make a video "
                f"from the images first")
    try:
        size = os.path.getsize(path)
    except OSError:
        size = -1
    if size == 0:
        return "is an empty file, not a video; copy the video again from its source"
    return ("OpenCV cannot open it as a video: the file is damaged or not a video (a truncated .mp4 lacks "
            "its index, the 'moov atom'); copy it again from its source, or re-encode it to .mp4 or .mkv")


@dataclass(frozen=True)
class VideoInfo:
    """What the container says about a video.

    Attributes
    ----------
    frames : int
        Frame count reported by the container (may be an estimate for some
        formats; :func:`count_frames` decodes to be sure).
    fps : float
    size : tuple of int
        (width, height), pixels.
    """

    frames: int
    fps: float
    size: tuple[int, int]


def open_capture(path: str | Path) -> tuple[cv2.VideoCapture, VideoInfo]:
    """Open a video for reading.

    Raises
    ------
    InputError
        If the file is missing or OpenCV cannot decode it.
    """
    from wisar_common.inputs import opencv_path

    path = Path(path)
    if path.is_dir():
        raise InputError(f"{path}: is a folder, not a video file; give the video file itself")
    if not path.is_file():
        raise InputError(f"{path}: video file not found")
    cap = cv2.VideoCapture(opencv_path(path, what="video"))
    if not cap.isOpened() or still_image_kind(path):
        cap.release()
        raise InputError(f"{path}: {unreadable_reason(path)}")
    info = VideoInfo(frames=int(cap.get(cv2.CAP_PROP_FRAME_COUNT)), fps=float(cap.get(cv2.CAP_PROP_FPS)),
                     size=(int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))))
    return cap, info


def video_info(path: str | Path) -> VideoInfo:
    """Container metadata of a video (frame count, fps, size)."""
    cap, info = open_capture(path)
    cap.release()
    return info


def iter_frames(path: str | Path, *, grey: bool = False, start: int = 0) -> Iterator[np.ndarray]:
    """Yield the frames of a video, BGR uint8 (H, W, 3), or (H, W) if ``grey``.

    Parameters
    ----------
    start : int
        First frame index to yield (seeks, then decodes forward).
    """
    cap, _ = open_capture(path)
    try:
        if start:
            cap.set(cv2.CAP_PROP_POS_FRAMES, start)
        while True:
            ok, frame = cap.read()
            if not ok:
                return
            if grey and frame.ndim == 3:
                frame = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
            yield frame
    finally:
        cap.release()


def count_frames(path: str | Path) -> int:
    """Decode the whole video and count its frames (exact, slower than :func:`video_info`)."""
    cap, _ = open_capture(path)
    n = 0
    try:
        while cap.grab():
            n += 1
    finally:
        cap.release()
    return n


def even_size(size: tuple[int, int]) -> tuple[int, int]:
    """(width, height) rounded up to even numbers, the sizes video codecs store unchanged."""
    w, h = int(size[0]), int(size[1])
    return (w + w % 2, h + h % 2)


class VideoWriter:
    """Write frames to a video file; the codec follows the file suffix.

    Parameters
    ----------
    path : path-like
        ``.mp4`` (mp4v), ``.mkv`` (FFV1, lossless) or ``.avi`` (MJPG).
    fps : float
    size : tuple of int
        (width, height) of every frame.
    is_color : bool
        False to write (H, W) grey frames.
    pad_odd : bool
        An odd width or height: False (default) refuses it; True pads every
        frame with black to the next even size (see :attr:`padding_note`).

    Attributes
    ----------
    stored_size : tuple of int
        (width, height) the file holds: ``size``, or the even size padded to.
    padding_note : str
        Empty, or one sentence saying how frames are padded.
    """

    def __init__(self, path: str | Path, *, fps: float, size: tuple[int, int], is_color: bool = True,
                 pad_odd: bool = False) -> None:
        self.path = Path(path)
        fourcc = FOURCC_BY_SUFFIX.get(self.path.suffix.lower())
        if fourcc is None:
            raise InputError(f"{self.path}: unsupported video suffix {self.path.suffix!r}; "
                             f"use one of {', '.join(FOURCC_BY_SUFFIX)}")
        self.size = (int(size[0]), int(size[1]))
        self.stored_size = even_size(self.size)
        self.padding_note = ""
        if self.stored_size != self.size:
            if not pad_odd:
                raise InputError(f"{self.path}: frames of {self.size[0]}x{self.size[1]} pixels cannot be stored "
                                 f"as they are (OpenCV's video writers drop the last column/row of an odd size); "
                                 f"crop or pad the frames to an even size, e.g. "
                                 f"{self.stored_size[0]}x{self.stored_size[1]}")
            self.padding_note = (f"frames of {self.size[0]}x{self.size[1]} padded with black at the right/bottom to "
                                 f"{self.stored_size[0]}x{self.stored_size[1]} (video codecs need even sizes)")
        self.is_color = is_color
        self.frames = 0
        # A full disk makes FFmpeg fail every frame with a warning line each; verify() reports it once instead.
        self._log_level = cv2.utils.logging.getLogLevel()
        cv2.utils.logging.setLogLevel(min(self._log_level, cv2.utils.logging.LOG_LEVEL_ERROR))
        from wisar_common.inputs import opencv_path

        self._w = cv2.VideoWriter(opencv_path(self.path, what="video"), cv2.VideoWriter_fourcc(*fourcc), float(fps), self.stored_size,
                                  is_color)
        if not self._w.isOpened():
            folder = self.path.parent
            if not folder.is_dir():
                raise InputError(f"{self.path}: cannot write it: folder {folder} does not exist; create it first")
            if not os.access(folder, os.W_OK):
                raise InputError(f"{self.path}: cannot write it: folder {folder} is not writable (read-only or "
                                 f"no permission); write to a folder you may write to")
            raise InputError(f"{self.path}: OpenCV cannot write {fourcc} video here; "
                             f"try another suffix ({', '.join(FOURCC_BY_SUFFIX)})")

    def write(self, frame: np.ndarray) -> None:
        """Append one frame, uint8, (H, W, 3) BGR or (H, W) when ``is_color`` is False."""
        h, w = frame.shape[:2]
        if (w, h) != self.size:
            raise ValueError(f"{self.path}: frame is {w}x{h}, the video is {self.size[0]}x{self.size[1]}")
        if frame.dtype != np.uint8:
            raise ValueError(f"{self.path}: frames must be uint8, got {frame.dtype}")
        if self.is_color and frame.ndim == 2:
            frame = cv2.cvtColor(frame, cv2.COLOR_GRAY2BGR)
        if self.stored_size != self.size:
            frame = cv2.copyMakeBorder(frame, 0, self.stored_size[1] - h, 0, self.stored_size[0] - w,
                                       cv2.BORDER_CONSTANT, value=0)
        self._w.write(frame)
        self.frames += 1

    def close(self) -> None:
        self._w.release()
        if self._log_level is not None:
            cv2.utils.logging.setLogLevel(self._log_level)
            self._log_level = None

    def verify(self) -> None:
        """After :meth:`close`: check that the file reads back with every frame written.

        OpenCV does not report failed writes (a full disk, a quota); see
        :func:`check_written`.
        """
        check_written(self.path, self.frames)

    def __enter__(self) -> "VideoWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def check_written(path: str | Path, frames: int) -> None:
    """Check that a video just written reads back with ``frames`` frames (one fewer allowed).

    The container's frame count is used (no decoding), which a truncated file
    lacks; some containers estimate it from the duration, hence the one frame.

    Raises
    ------
    OSError
        ``ENOSPC`` when the disk is (nearly) full, ``EIO`` otherwise, naming the file.
    """
    import errno

    from wisar_common.inputs import opencv_path

    path = Path(path)
    cap = cv2.VideoCapture(opencv_path(path, what="video"))
    try:
        n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) if cap.isOpened() else -1
    finally:
        cap.release()
    if n >= frames - 1:
        return
    try:
        st = os.statvfs(path.parent)
        full = st.f_bavail * st.f_frsize < 1024 * 1024
    except OSError:
        full = False
    got = "cannot be read back" if n < 0 else f"reads back {n} of {frames} frames"
    if full:
        raise OSError(errno.ENOSPC, f"the video written {got}: the disk is full", str(path))
    raise OSError(errno.EIO, f"the video written {got}", str(path))
