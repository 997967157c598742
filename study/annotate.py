"""Marking the targets of a stimulus-set video: the model behind ``wisar annotate`` (no pygame here).

A target is marked by *key frames* (a box drawn by the user at a frame) and
*spans* (the frames from it entering the view to it leaving, marked
explicitly). Every frame of a span gets a box:

- ``linear`` fill: each coordinate of the box interpolated linearly between
  the key frames around the frame (``numpy.interp``; before the first and
  after the last key frame the nearest key box is held, so put key frames at
  the enter and leave frames);
- ``track`` fill: the target followed from each key frame to the next by
  template matching (``cv2.matchTemplate``, normalised correlation, in a
  window around the last position), the leftover error at the next key frame
  spread linearly back over the frames in between, so key frames stay exact.
  Template matching, because the trackers OpenCV's pip wheel
  (opencv-python-headless 4.x) carries without a downloaded model are only
  MIL (slow, and it drifts on 15-pixel targets); CSRT and KCF are in the
  contrib build only.

``detectable_in`` is proposed from the pixels: a target is *hot* when its box,
mapped into the raw IR frame through the set's calibration (the same model
as the fusion's aligned IR, :meth:`stimuli.fusion.FramePipeline.ir_coordinates`),
holds a grey level above the threshold (strict, as Eq. 2.5) in at least half
the sampled frames; the user confirms whether it is visible. ``ir`` + visible
= ``both``.

The targets CSV (:data:`stimuli.stimulus_set.TARGET_COLUMNS`) is written
atomically (temporary file, fsync, rename; the previous file is kept once as
``<name>.bak``). An existing file is read back as key frames: the fewest rows
that reproduce every row within 0.5 px by linear interpolation, so what was
there is kept exactly when nothing is changed.
"""

from __future__ import annotations

import copy
import math
import os
import threading
from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterator

import cv2
import numpy as np

from wisar_common.errors import InputError
from wisar_common.outputs import fsync_dir

Box = tuple[float, float, float, float]  # x, y, w, h in visible-frame pixels; (x, y) the top-left corner

#: Variants offered by the variant key, in order (the synthetic set's, thesis 3.4); loaded ones are added.
VARIANT_PRESETS = ("white_blanket", "dark_warm", "dark_cold", "red_warm", "red_cold")
#: The presets of each kind (the variant key offers a target those of its kind).
KIND_PRESETS = {"person": ("white_blanket", "dark_warm", "dark_cold"), "circle": ("red_warm", "red_cold")}
DEFAULT_THRESHOLD = 150  # thesis 2.3: the study threshold on IR grey levels


@dataclass(frozen=True)
class AnnotateConfig:
    """Options of the annotation tool.

    Attributes
    ----------
    threshold : int or str
        When an IR pixel counts as hot (strict, Eq. 2.5): a grey level 0-255
        or an adaptive option of :func:`stimuli.fusion.parse_threshold`
        (``"otsu"``, ``"pNN"``, ``"scene:K:N"``), resolved per sampled frame
        by the set's fusion pipeline. Default 150, the thesis' study
        threshold; ``wisar annotate`` uses the set's ``fusion.threshold``.
    hot_fraction : float
        A target is proposed ``ir`` when hot in at least this fraction of
        the sampled frames.
    samples : int
        Frames sampled per target for the proposal.
    search_px : int
        Template matching searches this far beyond the box around the last
        position, in visible pixels.
    cache_frames : int
        Decoded frame pairs kept for stepping back and forth.
    """

    threshold: int | str = DEFAULT_THRESHOLD
    hot_fraction: float = 0.5
    samples: int = 12
    search_px: int = 24
    cache_frames: int = 48

    def __post_init__(self) -> None:
        from stimuli.fusion import celsius_threshold, parse_threshold

        try:
            spec = parse_threshold(self.threshold)
        except ValueError as exc:
            raise ValueError(f"AnnotateConfig.threshold: {exc}") from None
        if celsius_threshold(spec) is not None:
            raise ValueError(f"AnnotateConfig.threshold: a temperature ({spec}) needs radiometric raw IR, which "
                             f"the annotation tool does not read; give a grey level or 'scene'/'pNN'/'otsu'")
        object.__setattr__(self, "threshold", spec)
        if not 0 < self.hot_fraction <= 1:
            raise ValueError(f"AnnotateConfig.hot_fraction: expected 0 < f <= 1, got {self.hot_fraction!r}")
        if self.samples < 1 or self.search_px < 1 or self.cache_frames < 2:
            raise ValueError("AnnotateConfig: samples, search_px must be >= 1 and cache_frames >= 2")


@dataclass
class Target:
    """One target being marked (mutable: the editor changes it; undo keeps copies).

    Attributes
    ----------
    keys : dict of int -> Box
        Key frames.
    spans : list of [enter, leave]
        Frames in view, inclusive, sorted, not overlapping.
    fill : str
        ``linear`` or ``track``.
    tracked : dict of int -> Box
        Boxes found by the tracker (used with ``fill == 'track'``).
    ir_hot : bool or None
        The proposal from the pixels (None: not proposed yet).
    visible : bool or None
        Whether the user confirmed it visible by eye (None: not said yet; saving asks for it).
    hot_frames : (int, int) or None
        Sampled frames hot and sampled (None: not measured here, e.g. read back from a CSV).
    """

    target_id: str
    kind: str = "person"
    variant: str = "person"
    keys: dict = field(default_factory=dict)
    spans: list = field(default_factory=list)
    fill: str = "linear"
    tracked: dict = field(default_factory=dict)
    ir_hot: bool | None = None
    visible: bool | None = None
    hot_frames: tuple[int, int] | None = None

    @property
    def detectable_in(self) -> str | None:
        """``both``, ``ir``, ``visible``, or None while it is neither hot nor confirmed visible."""
        ir = bool(self.ir_hot)
        if ir and self.visible:
            return "both"
        if ir:
            return "ir"
        return "visible" if self.visible else None

    def in_view(self, frame: int) -> bool:
        return any(a <= frame <= b for a, b in self.spans)

    def frames_in_view(self) -> Iterator[int]:
        for a, b in self.spans:
            yield from range(a, b + 1)

    def key_box_interp(self, frame: int) -> Box | None:
        if not self.keys:
            return None
        ks = sorted(self.keys)
        arr = np.array([self.keys[k] for k in ks], float)
        return tuple(float(np.interp(frame, ks, arr[:, c])) for c in range(4))  # type: ignore[return-value]

    def box(self, frame: int) -> Box | None:
        """The box at ``frame`` (None when the target is not in view there)."""
        if not self.in_view(frame):
            return None
        if frame in self.keys:
            return tuple(self.keys[frame])  # type: ignore[return-value]
        if self.fill == "track" and frame in self.tracked:
            return tuple(self.tracked[frame])  # type: ignore[return-value]
        return self.key_box_interp(frame)

    def add_frame_to_spans(self, frame: int) -> None:
        """Grow the nearest span (or start one) so that ``frame`` is in view."""
        if self.in_view(frame):
            return
        if not self.spans:
            self.spans.append([frame, frame])
            return
        # the span whose end is nearest
        best = min(self.spans, key=lambda s: min(abs(s[0] - frame), abs(s[1] - frame)))
        best[0], best[1] = min(best[0], frame), max(best[1], frame)
        self._merge()

    def _merge(self) -> None:
        spans = sorted([list(s) for s in self.spans if s[0] <= s[1]])
        out: list = []
        for s in spans:
            if out and s[0] <= out[-1][1] + 1:
                out[-1][1] = max(out[-1][1], s[1])
            else:
                out.append(s)
        self.spans = out
        self.keys = {k: v for k, v in self.keys.items() if self.in_view(k)}

    def set_enter(self, frame: int) -> None:
        """The target enters the view at ``frame``: the span holding it, or the next one, starts there."""
        for s in self.spans:
            if s[0] <= frame <= s[1] or frame < s[0]:
                s[0] = frame
                self._merge()
                return
        self.spans.append([frame, frame])
        self._merge()

    def set_leave(self, frame: int) -> None:
        """The target leaves the view after ``frame``: the span holding it, or the previous one, ends there."""
        for s in reversed(self.spans):
            if s[0] <= frame <= s[1] or frame > s[1]:
                s[1] = frame
                self._merge()
                return
        self.spans.insert(0, [frame, frame])
        self._merge()


class Annotation:
    """The targets of one video, with undo.

    Parameters
    ----------
    n_frames : int
        Frames in the video.
    image_size : (int, int)
        (width, height) of the visible frames; boxes are clipped to it.
    targets : list of Target
    kinds : tuple of str
        The target kinds the kind key cycles through: the protocol's ``[[targets]]`` kinds (the thesis'
        ``person``, ``circle`` by default); a kind of a loaded target that is not one of them is added
        after them (so it is kept, and ``wisar check`` names it).
    """

    def __init__(self, n_frames: int, image_size: tuple[int, int], targets: list[Target] | None = None, *,
                 kinds: tuple[str, ...] = ("person", "circle")) -> None:
        self.n_frames = int(n_frames)
        self.image_size = (int(image_size[0]), int(image_size[1]))
        self.targets: list[Target] = list(targets or [])
        self.kinds: tuple[str, ...] = tuple(dict.fromkeys((*kinds, *(t.kind for t in self.targets))))
        if not self.kinds:
            raise ValueError("Annotation: expected at least one target kind")
        self._undo: list[list[Target]] = []
        self.changed = False
        self._written: set[Path] = set()  # files this annotation wrote (a .bak keeps the file from before them)

    # -------------------------------------------------------------- undo
    def checkpoint(self) -> None:
        """Remember the state before a change (call before every edit)."""
        self._undo.append(copy.deepcopy(self.targets))
        if len(self._undo) > 200:
            del self._undo[0]
        self.changed = True

    def undo(self) -> bool:
        if not self._undo:
            return False
        self.targets = self._undo.pop()
        self.changed = True
        return True

    # -------------------------------------------------------------- edits
    def target(self, target_id: str) -> Target:
        for t in self.targets:
            if t.target_id == target_id:
                return t
        raise KeyError(target_id)

    def next_kind(self, kind: str) -> str:
        """The kind after ``kind`` in :attr:`kinds`, cyclically (the first for a kind not among them)."""
        i = self.kinds.index(kind) if kind in self.kinds else -1
        return self.kinds[(i + 1) % len(self.kinds)]

    def new_target(self, kind: str = "person") -> Target:
        prefix = kind[0]  # p1, c1 for the thesis' kinds; v1 for a vehicle
        used = {t.target_id for t in self.targets}
        n = 1
        while f"{prefix}{n}" in used:
            n += 1
        # the variant of the last target of this kind (a set's targets are often alike), else the kind itself:
        # never a synthetic preset the footage may not have (B and E change it)
        same = [x.variant for x in self.targets if x.kind == kind]
        t = Target(target_id=f"{prefix}{n}", kind=kind, variant=same[-1] if same else kind)
        self.targets.append(t)
        return t

    def clip(self, box: Box) -> Box | None:
        """The part of ``box`` inside the image (None if less than a pixel is left)."""
        W, H = self.image_size
        x0, y0 = max(0.0, box[0]), max(0.0, box[1])
        x1, y1 = min(float(W), box[0] + box[2]), min(float(H), box[1] + box[3])
        if x1 - x0 < 1 or y1 - y0 < 1:
            return None
        return (x0, y0, x1 - x0, y1 - y0)

    def set_key(self, target: Target, frame: int, box: Box) -> None:
        clipped = self.clip(box)
        if clipped is None:
            raise ValueError(f"the box {box} lies outside the {self.image_size[0]}x{self.image_size[1]} image")
        target.keys[int(frame)] = clipped
        target.add_frame_to_spans(int(frame))
        target.tracked = {}
        target.ir_hot = None

    # -------------------------------------------------------------- rows and files
    def rows(self):
        """The targets table: a DataFrame with :data:`stimuli.stimulus_set.TARGET_COLUMNS`, one row per target
        per frame in view, boxes clipped to the image and rounded to 0.01 px."""
        import pandas as pd

        from stimuli.stimulus_set import TARGET_COLUMNS

        out = []
        for t in self.targets:
            det = t.detectable_in
            if t.visible is None:
                raise InputError(f"target {t.target_id}: say whether it is visible by eye (V: yes / no) before "
                                 f"saving")
            if det is None:
                raise InputError(f"target {t.target_id}: neither hot in the IR nor confirmed visible; confirm it "
                                 f"visible (V) or delete it")
            for f in t.frames_in_view():
                if not 0 <= f < self.n_frames:
                    continue
                b = t.box(f)
                b = None if b is None else self.clip(b)
                if b is None:
                    continue
                out.append((t.target_id, t.kind, t.variant, det, f) + tuple(round(v, 2) for v in b))
        return pd.DataFrame(out, columns=list(TARGET_COLUMNS))

    def save(self, path: str | Path) -> int:
        """Write the targets CSV atomically; the previous file is kept once as ``<name>.bak``. Rows written."""
        path = Path(path)
        df = self.rows()
        path.parent.mkdir(parents=True, exist_ok=True)
        bak = path.with_name(path.name + ".bak")
        # the file as it was before this tool wrote it, once: never a copy of our own earlier save
        if path.exists() and not bak.exists() and path.resolve() not in self._written:
            bak.write_bytes(path.read_bytes())
        tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
        try:
            with open(tmp, "w", encoding="utf-8", newline="") as fh:
                df.to_csv(fh, index=False)
                fh.flush()
                os.fsync(fh.fileno())
            os.replace(tmp, path)
        finally:
            if tmp.exists():
                tmp.unlink()
        fsync_dir(path.parent)
        self._written.add(path.resolve())
        self.changed = False
        return len(df)

    @classmethod
    def from_csv(cls, path: str | Path, *, n_frames: int, image_size: tuple[int, int],
                 kinds: tuple[str, ...] = ("person", "circle")) -> "Annotation":
        """Read a targets CSV back as key frames and spans (raises InputError on a malformed file);
        ``kinds`` as for :class:`Annotation`."""
        from stimuli.stimulus_set import load_targets

        df = load_targets(path)
        targets = []
        for tid, g in df.groupby("target_id", sort=False):
            g = g.sort_values("frame")
            frames = g["frame"].to_numpy()
            boxes = g[["x", "y", "w", "h"]].to_numpy(float)
            det = g["detectable_in"].iloc[0]
            t = Target(target_id=str(tid), kind=g["kind"].iloc[0], variant=g["variant"].iloc[0],
                       ir_hot=det in ("ir", "both"), visible=det in ("visible", "both"))
            # contiguous runs of frames are spans
            breaks = np.flatnonzero(np.diff(frames) > 1)
            starts = np.r_[0, breaks + 1]
            ends = np.r_[breaks, len(frames) - 1]
            for a, b in zip(starts, ends):
                t.spans.append([int(frames[a]), int(frames[b])])
                for k in _key_frames(frames[a:b + 1], boxes[a:b + 1]):
                    t.keys[int(frames[a + k])] = tuple(float(v) for v in boxes[a + k])
            targets.append(t)
        return cls(n_frames, image_size, targets, kinds=kinds)


def _key_frames(frames: np.ndarray, boxes: np.ndarray, tol_px: float = 0.5) -> list[int]:
    """Indices of the fewest rows from which linear interpolation gives every row within ``tol_px``.

    Ramer-Douglas-Peucker on the box coordinates over frame number: keep the
    ends, split at the worst row while any row is off by more than ``tol_px``.
    """
    n = len(frames)
    if n <= 2:
        return list(range(n))
    keep = {0, n - 1}
    stack = [(0, n - 1)]
    while stack:
        a, b = stack.pop()
        if b - a < 2:
            continue
        seg = np.arange(a + 1, b)
        frac = (frames[seg] - frames[a]) / (frames[b] - frames[a])
        interp = boxes[a] + frac[:, None] * (boxes[b] - boxes[a])
        err = np.abs(interp - boxes[seg]).max(axis=1)
        k = int(np.argmax(err))
        if err[k] > tol_px:
            m = int(seg[k])
            keep.add(m)
            stack += [(a, m), (m, b)]
    return sorted(keep)


class PairSource:
    """Frames of a visible + IR pair by number, with a cache for stepping back and forth.

    Parameters
    ----------
    visible, ir : path-like
    cache_frames : int
        Decoded pairs kept (least recently used dropped first).

    Notes
    -----
    Reading the next frame decodes one frame; any other frame is a seek
    (``CAP_PROP_POS_FRAMES``) then a decode. IR frames are returned grey.
    """

    def __init__(self, visible: str | Path, ir: str | Path, *, cache_frames: int = 48,
                 fps: float | None = None) -> None:
        from stimuli.video import open_capture

        self._paths = (Path(visible), Path(ir))
        self._caps = []
        infos = []
        for p in self._paths:
            cap, info = open_capture(p, fps=fps)  # a video file or a frame sequence (fps: the manifest's)
            self._caps.append(cap)
            infos.append(info)
        self.visible_size, self.ir_size = infos[0].size, infos[1].size
        self.fps = infos[0].fps
        self._next = [0, 0]
        self._cache: OrderedDict[int, tuple[np.ndarray, np.ndarray]] = OrderedDict()
        self._cache_frames = int(cache_frames)
        # one lock over the captures and the cache: a read-ahead thread may call get() too
        self._lock = threading.RLock()

    def _read(self, i: int, frame: int) -> np.ndarray:
        cap = self._caps[i]
        if self._next[i] != frame:
            cap.set(cv2.CAP_PROP_POS_FRAMES, frame)
        ok, img = cap.read()
        if not ok:
            self._next[i] = -1
            raise InputError(f"{self._paths[i]}: cannot decode frame {frame}")
        self._next[i] = frame + 1
        if i == 1 and img.ndim == 3:
            img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
        return img

    def get(self, frame: int) -> tuple[np.ndarray, np.ndarray]:
        """(visible BGR (H, W, 3), IR grey (h, w)) uint8 of frame number ``frame``. Thread-safe."""
        with self._lock:
            hit = self._cache.get(frame)
            if hit is not None:
                self._cache.move_to_end(frame)
                return hit
            pair = (self._read(0, frame), self._read(1, frame))
            self._cache[frame] = pair
            if len(self._cache) > self._cache_frames:
                self._cache.popitem(last=False)
            return pair

    def close(self) -> None:
        with self._lock:
            for c in self._caps:
                c.release()


# ---------------------------------------------------------------------------------------------- tracking


def _match(grey: np.ndarray, template: np.ndarray, centre: tuple[float, float], search: int) -> tuple[float, float]:
    """Centre (x, y) of the best normalised-correlation match of ``template`` near ``centre``."""
    th, tw = template.shape
    H, W = grey.shape
    x0 = int(max(0, math.floor(centre[0] - tw / 2 - search)))
    y0 = int(max(0, math.floor(centre[1] - th / 2 - search)))
    x1 = int(min(W, math.ceil(centre[0] + tw / 2 + search)))
    y1 = int(min(H, math.ceil(centre[1] + th / 2 + search)))
    if x1 - x0 < tw + 2 or y1 - y0 < th + 2:
        return centre
    res = cv2.matchTemplate(grey[y0:y1, x0:x1], template, cv2.TM_CCOEFF_NORMED)
    _, _, _, (mx, my) = cv2.minMaxLoc(res)
    dx = dy = 0.0
    # sub-pixel: a parabola through the peak and its neighbours, per axis
    if 0 < mx < res.shape[1] - 1:
        a, b, c = res[my, mx - 1], res[my, mx], res[my, mx + 1]
        den = a - 2 * b + c
        dx = 0.5 * (a - c) / den if den < 0 else 0.0
    if 0 < my < res.shape[0] - 1:
        a, b, c = res[my - 1, mx], res[my, mx], res[my + 1, mx]
        den = a - 2 * b + c
        dy = 0.5 * (a - c) / den if den < 0 else 0.0
    return (x0 + mx + dx + tw / 2, y0 + my + dy + th / 2)


def _template(grey: np.ndarray, box: Box) -> np.ndarray | None:
    x, y, w, h = (int(round(v)) for v in box)
    t = grey[max(0, y):y + h, max(0, x):x + w]
    return t if t.size >= 9 and t.shape[0] >= 3 and t.shape[1] >= 3 else None


class TrackingCancelled(Exception):
    """Raised by :func:`track_target` when its ``cancelled`` callable says so."""


def track_target(target: Target, source: PairSource, *, search_px: int = 24,
                 progress: Callable[[int, int], None] | None = None,
                 cancelled: Callable[[], bool] | None = None) -> dict[int, Box]:
    """Boxes for every frame in view, following the target between its key frames.

    From each key frame to the next one, the key frame's patch is searched
    for in every frame (a window ``search_px`` around the last position); the
    box size is interpolated. At the next key frame the tracked position is
    off by some error e; the frames in between are corrected by the fraction
    of e of their position in the interval, so the track meets both key
    frames. Before the first and after the last key frame it tracks from
    that key frame without correction.

    Parameters
    ----------
    progress : callable(done, total) or None
        Called after each frame searched (``total``: all the frames it will search).
    cancelled : callable() -> bool or None
        Asked before each frame; True stops the search with :class:`TrackingCancelled`.

    Returns
    -------
    dict of int -> Box
    """
    out: dict[int, Box] = {}
    total = 0
    for a, b in target.spans:
        ks = sorted(k for k in target.keys if a <= k <= b)
        total += (b - a + 1 - 1) if ks else 0  # every frame of the span but its first key frame is searched
    done = [0]

    def step() -> None:
        if cancelled is not None and cancelled():
            raise TrackingCancelled(f"{target.target_id}: tracking cancelled after {done[0]} of {total} frames")
        done[0] += 1
        if progress is not None:
            progress(done[0], total)

    def run(key: int, frames: range) -> dict[int, tuple]:
        return _track_run(target, source, key, frames, search_px, step)

    for a, b in target.spans:
        ks = sorted(k for k in target.keys if a <= k <= b)
        if not ks:
            continue
        segments = [(ks[i], ks[i + 1]) for i in range(len(ks) - 1)]
        for k0, k1 in segments:
            path = run(k0, range(k0 + 1, k1 + 1))
            ex = np.subtract(_centre(target.keys[k1]), path[k1])
            for f in range(k0 + 1, k1):
                frac = (f - k0) / (k1 - k0)
                cx, cy = np.add(path[f], frac * ex)
                w, h = target.key_box_interp(f)[2:]
                out[f] = (cx - w / 2, cy - h / 2, w, h)
        for first, frames in ((ks[-1], range(ks[-1] + 1, b + 1)), (ks[0], range(ks[0] - 1, a - 1, -1))):
            if len(frames):
                path = run(first, frames)
                w, h = target.keys[first][2:]
                for f in frames:
                    out[f] = (path[f][0] - w / 2, path[f][1] - h / 2, w, h)
    return out


def _centre(box: Box) -> tuple[float, float]:
    return (box[0] + box[2] / 2, box[1] + box[3] / 2)


def _track_run(target: Target, source: PairSource, key: int, frames: range, search_px: int,
               step: Callable[[], None]) -> dict[int, tuple]:
    grey0 = cv2.cvtColor(source.get(key)[0], cv2.COLOR_BGR2GRAY)
    template = _template(grey0, target.keys[key])
    pos = _centre(target.keys[key])
    path = {}
    for f in frames:
        step()
        if template is not None:
            grey = cv2.cvtColor(source.get(f)[0], cv2.COLOR_BGR2GRAY)
            pos = _match(grey, template, pos, search_px)
        path[f] = pos
    return path


# ---------------------------------------------------------------------------------------------- detectable_in


def propose_ir(target: Target, source: PairSource, pipeline, *, threshold: int | str = DEFAULT_THRESHOLD,
               samples: int = 12, hot_fraction: float = 0.5) -> tuple[bool, int, int]:
    """Whether the target is hot in the IR: (hot, frames hot, frames sampled).

    Parameters
    ----------
    target : Target
    source : PairSource
    pipeline : stimuli.fusion.FramePipeline
        Of the set's calibration; maps the visible box into the raw IR frame.
    threshold : int or str
        Grey level; hot means above it (strict), as the fusion's Eq. 2.5. An
        adaptive option (``"scene"``, ``"global"``, ``"pNN"``, ``"otsu"``) is resolved on
        each sampled IR frame by ``pipeline.thresholded`` (the pipeline
        must have been made with that threshold).
    samples : int
        Frames in view sampled (evenly).
    hot_fraction : float
        Hot when at least this fraction of the samples is.
    """
    frames = list(target.frames_in_view())
    if not frames:
        return False, 0, 0
    pick = sorted({frames[int(i)] for i in np.linspace(0, len(frames) - 1, min(samples, len(frames)))})
    hot = 0
    n = 0
    for f in pick:
        box = target.box(f)
        if box is None:
            continue
        x, y, w, h = box
        xs = np.linspace(x, x + w, 5)
        ys = np.linspace(y, y + h, 5)
        pts = np.array([(u, v) for u in xs for v in ys], float)
        ir_pts = pipeline.ir_coordinates(pts)
        ok = np.isfinite(ir_pts).all(axis=1)
        if not ok.any():
            continue
        _, ir = source.get(f)
        ih, iw = ir.shape
        x0, y0 = np.floor(ir_pts[ok].min(axis=0)).astype(int)
        x1, y1 = np.ceil(ir_pts[ok].max(axis=0)).astype(int)
        # an adaptive threshold on the grey it applies to (the per-pixel 'scene' rule's frame is not ir)
        grey, t = (ir, threshold) if isinstance(threshold, int) else pipeline.thresholded(ir)
        patch = grey[max(0, y0):min(ih, y1 + 1), max(0, x0):min(iw, x1 + 1)]
        if patch.size == 0:
            continue
        n += 1
        hot += int(patch.max() > t)
    return (n > 0 and hot >= hot_fraction * n), hot, n
