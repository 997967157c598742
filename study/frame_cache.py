"""Composed video frames shared between simulated sessions: each video composed once, not once per participant.

On the virtual clock the presentation loop never drops a frame, so a trial
composes every frame of its video in order, from a freshly reset pipeline
(:func:`study.composer.frame_composer`): what it shows is a function of the
video files, the display method, the window's video area, the combined
display's settings and the calibration, the same for every participant. A
:class:`FrameCache` composes such a video once, through the runner's own
:class:`study.presentation.FrameSource` (so the frames are byte for byte the
ones a session without the cache composes), stores them as one ``.npy`` file
in its folder, and hands each later trial a :class:`CachedFrames` that reads
them memory-mapped (the page cache shares them between processes).

Safe across processes: the first process to want a video composes it while
holding an exclusive ``fcntl.flock`` on the video's lock file, and publishes
it by an atomic rename; the others wait on the lock and then map the finished
file. A real clock never uses the cache (frames dropped under load change
which frames are composed, and so the scene threshold's window).

Used by ``wisar simulate`` and ``wisar demo`` (:mod:`wisar.simulation.driver`)
with a temporary folder removed when the sessions are done.
"""

from __future__ import annotations

import fcntl
import hashlib
import os
import shutil
from pathlib import Path
from typing import Callable

import numpy as np

from study.presentation import FrameSource

#: Share of the cache folder's free disk space a video's frames may take; a larger video is composed
#: per trial as without the cache (``wisar demo --duration-s 600`` must not fill the disk).
MAX_FREE_SPACE_SHARE = 0.25


class CachedFrames:
    """The frames of one video from a :class:`FrameCache` (``study.interfaces.Frames``).

    Parameters
    ----------
    frames : ndarray, (N, H, W, 3) uint8
        Composed frames (a read-only memory map).
    """

    def __init__(self, frames: np.ndarray) -> None:
        self._frames = frames

    def get(self, index: int) -> np.ndarray | None:
        """Frame ``index`` (H, W, 3) uint8, C-contiguous and read-only; None past the end."""
        return self._frames[index] if 0 <= index < len(self._frames) else None

    def close(self) -> None:
        """Nothing to stop (the memory map is released with the last reference)."""


def _file_identity(path: Path) -> tuple:
    st = path.stat()
    return str(path.resolve()), st.st_size, st.st_mtime_ns


class FrameCache:
    """A folder of composed videos shared by the sessions of one simulated study.

    Parameters
    ----------
    folder : path-like
        Created if missing. The caller removes it when the sessions are done.
    """

    def __init__(self, folder: str | os.PathLike) -> None:
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.composed = 0  # videos this process composed into the cache (the others were mapped)

    def key(self, *, visible: Path, ir: Path, n_frames: int, **what) -> str:
        """The file name stem of one composed video: a hash of its files and of everything composing depends on.

        ``what`` holds the rest (display method, area, settings, calibration), as values whose ``repr``
        is stable; a folder of IR frames is identified by its listing.
        """
        ir = Path(ir)
        ir_id = (_file_identity(ir) if ir.is_file()
                 else (str(ir.resolve()), tuple(_file_identity(p) for p in sorted(ir.iterdir()))))
        text = repr((_file_identity(Path(visible)), ir_id, int(n_frames), sorted(what.items())))
        return hashlib.sha256(text.encode("utf-8")).hexdigest()[:32]

    def frames(self, key: str, *, visible: Path, ir: Path, n_frames: int,
               compose: Callable[[int, np.ndarray, np.ndarray], np.ndarray]) -> CachedFrames | None:
        """The video ``key`` (:meth:`key`), composed with ``compose`` by the first process that asks.

        Returns None when the video cannot be cached: shorter than ``n_frames`` (``wisar check``
        reports that; the trial then plays it through :class:`FrameSource` as usual) or larger than
        :data:`MAX_FREE_SPACE_SHARE` of the free disk space.
        """
        path = self.folder / f"{key}.npy"
        with open(self.folder / f"{key}.lock", "a+b") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)  # released when the file closes (also if this process dies)
            if not path.exists() and not (self.folder / f"{key}.none").exists():
                self._compose(path, visible=visible, ir=ir, n_frames=n_frames, compose=compose)
        if not path.exists():
            return None
        return CachedFrames(np.load(path, mmap_mode="r"))

    def _compose(self, path: Path, *, visible: Path, ir: Path, n_frames: int, compose) -> None:
        source = FrameSource(visible, ir, compose=compose, n_frames=n_frames, reserve_cpu=False)
        tmp = path.with_name(f"{path.stem}.{os.getpid()}.tmp.npy")
        out = None
        try:
            for i in range(n_frames):
                frame = source.get(i)
                if frame is None:
                    break
                if out is None:
                    need = n_frames * frame.nbytes
                    if need > MAX_FREE_SPACE_SHARE * shutil.disk_usage(self.folder).free:
                        break
                    out = np.lib.format.open_memmap(tmp, mode="w+", dtype=np.uint8, shape=(n_frames, *frame.shape))
                out[i] = frame
            else:
                if out is not None:
                    out.flush()
                    del out
                    out = None
                    os.replace(tmp, path)
                    self.composed += 1
                    return
        finally:
            source.close()
            del out
            tmp.unlink(missing_ok=True)
        (path.with_suffix(".none")).touch()  # not cacheable: the other sessions do not try again


class UnseenFrames:
    """Frames of a video nobody sees (``study.interfaces.Frames``): one black frame of the composed size.

    For ``run_session(draw_videos=False)``: the presentation loop runs as usual (its waits, flips,
    key and tone rows), but no frame is decoded, composed or blitted.

    Parameters
    ----------
    n_frames : int
    shape : tuple of int
        (H, W, 3) of the frames the composer would make.
    """

    def __init__(self, n_frames: int, shape: tuple[int, ...]) -> None:
        self._n = int(n_frames)
        self._frame = np.zeros(shape, np.uint8)
        self._frame.flags.writeable = False

    def get(self, index: int) -> np.ndarray | None:
        """The black frame for ``0 <= index < n_frames``; None past the end."""
        return self._frame if 0 <= index < self._n else None

    def close(self) -> None:
        """Nothing to stop."""


class UnseenVideoDisplay:
    """A display during a video nobody sees: ``draw_frame`` and ``flip`` do nothing, the rest is ``display``'s.

    Parameters
    ----------
    display : study.interfaces.Display
    """

    def __init__(self, display) -> None:
        self._display = display

    def draw_frame(self, frame: np.ndarray, *, confirmation: str | None = None) -> None:
        """Nothing: no frame is drawn."""

    def flip(self) -> None:
        """Nothing: the screen is not updated."""

    def __getattr__(self, name: str):
        return getattr(self._display, name)
