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
import re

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


#: Image suffixes read as frame sequences.
FRAME_SUFFIXES = (".png", ".tif", ".tiff")
_NUMBER_RE = re.compile(r"(\d+)(?=\D*\.[^.]+$)")  # the last number of the name (7400v.png, frame_0001.tif)
_PRINTF_RE = re.compile(r"%(0?)(\d*)d")


def is_sequence(path: str | Path) -> bool:
    """True when ``path`` names a frame sequence: a folder of frames, or a pattern such as ``frames/%04dv.png``."""
    return Path(path).is_dir() or bool(_PRINTF_RE.search(Path(path).name))


def frame_files(folder: str | Path) -> list[Path]:
    """The frames of a sequence in order: a folder of ``*.png`` / ``*.tif(f)``, or a ``%04dv.png`` pattern.

    In a folder, each name's last number is its frame number (``frame_000000.png``,
    ``ir-17.tiff``, ``7400v.png``); a pattern names them (``seq/%04dv.png``
    takes ``seq/7400v.png``, ... and no other file). The numbers must run without
    gaps, one suffix for all.

    Raises
    ------
    InputError
        One line naming the folder (and the file) and the fix: no frames, a
        name without a number, two files of one number, mixed suffixes, a gap.
    """
    folder = Path(folder)
    pattern = None
    if not folder.is_dir() and _PRINTF_RE.search(folder.name):
        m = _PRINTF_RE.search(folder.name)
        digits = r"\d{%s}" % m.group(2) if m.group(1) and m.group(2) else r"\d+"
        pattern = re.compile(re.escape(folder.name[:m.start()]) + f"({digits})"
                             + re.escape(folder.name[m.end():]) + "$")
        folder = folder.parent
    if not folder.is_dir():
        raise InputError(f"{folder}: not a folder of frames (nor a video file)")
    if pattern is not None:
        found = [(p, pattern.match(p.name)) for p in folder.iterdir() if p.is_file()]
        files = sorted(p for p, m in found if m)
        if not files:
            raise InputError(f"{folder}: no file matches {pattern.pattern}; check the pattern (e.g. %04dv.png "
                             f"for 7400v.png)")
    else:
        files = sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in FRAME_SUFFIXES)
    if not files:
        raise InputError(f"{folder}: is a folder, not a video file, and holds no PNG or TIFF frames; give a video "
                         f"file, or put the frames there as NAME_000000.png, NAME_000001.png, ...")
    suffixes = sorted({p.suffix.lower().replace(".tiff", ".tif") for p in files})
    if len(suffixes) > 1:
        raise InputError(f"{folder}: frames of mixed types ({', '.join(suffixes)}); keep one format "
                         f"(convert the others)")
    numbered: dict[int, Path] = {}
    for p in files:
        m = pattern.match(p.name) if pattern is not None else _NUMBER_RE.search(p.name)
        if m is None:
            raise InputError(f"{p}: frame file name has no frame number before its suffix; name the frames "
                             f"NAME_000000{p.suffix}, NAME_000001{p.suffix}, ...")
        k = int(m.group(1))
        if k in numbered:
            raise InputError(f"{p}: frame number {k} is also {numbered[k].name}; keep one file per frame")
        numbered[k] = p
    keys = sorted(numbered)
    expected = range(keys[0], keys[0] + len(keys))
    if keys != list(expected):
        missing = sorted(set(range(keys[0], keys[-1] + 1)) - set(keys))
        raise InputError(f"{folder}: frame numbers have gaps (missing {', '.join(map(str, missing[:5]))}"
                         f"{', ...' if len(missing) > 5 else ''} between {keys[0]} and {keys[-1]}); every frame "
                         f"of the video must be there, numbered consecutively (re-export the sequence)")
    return [numbered[k] for k in keys]


class FrameSequence:
    """A frame sequence read like a ``cv2.VideoCapture``: ``read``, ``grab``, ``get``, ``set``, ``release``.

    Frames are decoded with ``cv2.imread`` as 8-bit BGR (a 16-bit frame is
    scaled to 8 bits by OpenCV); the frame rate is the one given (0 if none).
    OpenCV's own image-sequence backend needs a printf pattern and starts at
    a number at most 4 (it cannot open TNO's 7400v.png), hence this class.
    """

    def __init__(self, path: str | Path, fps: float | None = None) -> None:
        self.path = Path(path)
        self.files = frame_files(path)
        self.fps = float(fps or 0.0)
        self.pos = 0
        first = self._load(0)
        self.size = (first.shape[1], first.shape[0])

    def _load(self, k: int) -> np.ndarray:
        img = cv2.imread(str(self.files[k]), cv2.IMREAD_COLOR)
        if img is None:
            raise InputError(f"{self.files[k]}: OpenCV cannot read this image; save the frame as PNG or TIFF")
        return img

    def isOpened(self) -> bool:  # noqa: N802 (cv2.VideoCapture's name)
        return True

    def read(self) -> tuple[bool, np.ndarray | None]:
        if self.pos >= len(self.files):
            return False, None
        img = self._load(self.pos)
        if (img.shape[1], img.shape[0]) != self.size:
            raise InputError(f"{self.files[self.pos]}: frame is {img.shape[1]}x{img.shape[0]} but "
                             f"{self.files[0].name} is {self.size[0]}x{self.size[1]}; every frame of a sequence "
                             f"must have one size (re-export the sequence)")
        self.pos += 1
        return True, img

    def grab(self) -> bool:
        if self.pos >= len(self.files):
            return False
        self.pos += 1
        return True

    def get(self, prop: int) -> float:
        return {cv2.CAP_PROP_FRAME_COUNT: len(self.files), cv2.CAP_PROP_FPS: self.fps,
                cv2.CAP_PROP_FRAME_WIDTH: self.size[0], cv2.CAP_PROP_FRAME_HEIGHT: self.size[1],
                cv2.CAP_PROP_POS_FRAMES: self.pos}.get(prop, 0.0)

    def set(self, prop: int, value: float) -> bool:
        if prop == cv2.CAP_PROP_POS_FRAMES:
            self.pos = int(min(max(value, 0), len(self.files)))
            return True
        return False

    def release(self) -> None:
        self.pos = len(self.files)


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


def open_capture(path: str | Path, *, fps: float | None = None) -> tuple[cv2.VideoCapture, VideoInfo]:
    """Open a recording for reading: a video file, or a frame sequence (:func:`frame_files`).

    Parameters
    ----------
    fps : float, optional
        The frame rate of a frame sequence (which has none of its own; 0 without
        it); for a video file, overrides the container's when given.

    Raises
    ------
    InputError
        If the file is missing or OpenCV cannot decode it.
    """
    from wisar_common.inputs import opencv_path

    path = Path(path)
    if is_sequence(path):
        seq = FrameSequence(path, fps)
        return seq, VideoInfo(frames=len(seq.files), fps=seq.fps, size=seq.size)  # type: ignore[return-value]
    if not path.is_file():
        raise InputError(f"{path}: video file not found")
    cap = cv2.VideoCapture(opencv_path(path, what="video"))
    if not cap.isOpened() or still_image_kind(path):
        cap.release()
        raise InputError(f"{path}: {unreadable_reason(path)}")
    info = VideoInfo(frames=int(cap.get(cv2.CAP_PROP_FRAME_COUNT)), fps=float(cap.get(cv2.CAP_PROP_FPS)),
                     size=(int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))))
    if fps:
        info = VideoInfo(frames=info.frames, fps=float(fps), size=info.size)
    return cap, info


def video_info(path: str | Path, *, fps: float | None = None) -> VideoInfo:
    """Container metadata of a video (frame count, fps, size), or a frame sequence's (fps as given)."""
    cap, info = open_capture(path, fps=fps)
    cap.release()
    return info


def iter_frames(path: str | Path, *, grey: bool = False, start: int = 0,
                fps: float | None = None) -> Iterator[np.ndarray]:
    """Yield the frames of a video or frame sequence, BGR uint8 (H, W, 3), or (H, W) if ``grey``.

    Parameters
    ----------
    start : int
        First frame index to yield (seeks, then decodes forward).
    fps : float, optional
        As :func:`open_capture`.
    """
    cap, _ = open_capture(path, fps=fps)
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


def size_problem(size: tuple[int, int], cam_size: tuple[int, int], *, camera: str, calibration: str) -> str | None:
    """Why frames of ``size`` cannot be used with a calibration of ``cam_size`` (None when they match).

    The one rule ``wisar check``, ``wisar fuse`` and ``wisar live`` apply: frames must have the calibrated size.
    """
    if tuple(size) == tuple(cam_size):
        return None
    return (f"is {size[0]}x{size[1]} pixels but the calibration's {camera}.image_size is {cam_size[0]}x"
            f"{cam_size[1]} ({calibration}); calibrate the mount at the video's resolution")


def frame_count_problem(visible_frames: int, ir_frames: int) -> str | None:
    """Why a visible and an IR stream do not pair up frame by frame (None when the counts are equal)."""
    if visible_frames == ir_frames:
        return None
    return (f"the visible video has {visible_frames} frames and the IR video {ir_frames}; the pair must have equal "
            f"frame counts (trim the longer one so frame k of both was taken at the same moment)")
