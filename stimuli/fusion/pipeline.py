"""The presentation frames of a calibrated visible + IR mount (thesis 2.3.2): the fused frame
(Eq. 2.6 with the IR warped by the calibration), the visible frame as shown (flicker's off frames),
side-by-side (Fig. 3.1) and the checkerboard composite (Fig. 2.7).

:meth:`FramePipeline.fused` is exactly ``fuse(visible, pipeline.aligned_ir(ir_raw))``, bit for bit,
but it only resamples the IR frame where it can be hot (:mod:`stimuli.fusion.tiles`). The maps are
:mod:`stimuli.fusion.geometry`'s; the pipeline decides an adaptive threshold on the raw IR frame (its
own pixels), keeping the scene threshold's window of past frames.
"""

from __future__ import annotations

import statistics
from collections import deque
from typing import TYPE_CHECKING

import cv2
import numpy as np

from wisar_common.formats.calibration import Calibration
from stimuli.fusion.equations import (_check_bgr, _packed_table, _prepare_out, _same_or_separate, _scene_hot,
                                      as_grey, frame_statistics, scene_statistics, scene_threshold,
                                      threshold_for_frame)
from stimuli.fusion.geometry import _ir_max_radius, _shown, _shown_to_ir, geometry_for
from stimuli.fusion.settings import (THESIS_FUSION, ThresholdSpec, _check_alpha, _check_hue, celsius_threshold,
                                     global_parameters, parse_threshold, scene_parameters)
from stimuli.fusion.tiles import _HotTileFuser

if TYPE_CHECKING:  # only for annotations: stimuli.ir_input imports stimuli.fusion
    from stimuli.ir_input import IrInput


class FramePipeline:
    """Presentation frames of a calibrated visible + IR mount, fast enough for 30 fps.

    Parameters
    ----------
    calibration : wisar_common.formats.calibration.Calibration
        The mount. Frames must have its image sizes (visible (W, H) =
        ``calibration.visible.image_size``, IR ``calibration.ir.image_size``).
    threshold : int or str
        t of Eq. 2.5 (strict: I > t), 0-255, or ``"otsu"`` / ``"pNN"``
        decided per frame on the raw IR frame.
    alpha : float
        Overlay opacity, 0-1.
    hue_deg : float
        Overlay hue in degrees, 0-360.
    undistort_visible : bool
        False (default): frames are shown as the visible camera recorded them,
        only the IR frame is resampled. True: both are shown undistorted (a
        full-frame remap of the visible frame, slower).
    ir_input : stimuli.ir_input.IrInput, optional
        How raw IR frames become the 8-bit grey of Eq. 2.5 (gain from 16-bit
        counts) and, for radiometric cameras, degrees Celsius. Needed for
        16-bit frames and temperature thresholds.

    Notes
    -----
    The maps are computed by the first pipeline of a process with these cameras
    and W (about 0.1 s for 640x480, a few seconds for 4K); later ones share
    them, read-only. A pipeline keeps work buffers: use one pipeline per thread.
    Methods accept the raw IR frame as (h, w) grey or (h, w, 3) BGR uint8,
    or (h, w) uint16 counts with ``ir_input``. A scene threshold over N > 1
    frames keeps the last N frames' statistics, updated by :meth:`fused`
    (one call per shown frame); :meth:`reset` forgets them (a new video).
    """

    def __init__(self, calibration: Calibration, *, threshold: ThresholdSpec = THESIS_FUSION.threshold,
                 alpha: float = THESIS_FUSION.alpha, hue_deg: float = THESIS_FUSION.hue_deg,
                 undistort_visible: bool = False, ir_input: "IrInput | None" = None) -> None:
        self._threshold = parse_threshold(threshold)
        self._alpha = _check_alpha(alpha)
        self._hue_deg = _check_hue(hue_deg)
        self._ir_input = ir_input
        self._check_threshold_input()
        self._geo = geometry_for(calibration, bool(undistort_visible))  # built once per process per mount
        self._calibration = calibration
        self._init_runtime()

    def _check_threshold_input(self) -> None:
        if celsius_threshold(self._threshold) is not None and (
                self._ir_input is None or not self._ir_input.radiometric):
            raise ValueError(f"threshold {self._threshold!r} is a temperature: it needs radiometric IR input "
                             f"(an ir_input with 'planck' or 'linear' counts -> degrees C); use a grey level, "
                             f"'scene' or 'pNN' otherwise")

    def _init_runtime(self) -> None:
        """The per-pipeline state beside the shared geometry: work buffers, masks, the scene window."""
        self._fuser = _HotTileFuser(self._geo, self._alpha, _packed_table(self._hue_deg))
        self._checker_masks: dict[int, np.ndarray] = {}
        self._local_work: dict[str, np.ndarray] = {}  # the scene threshold's frame-size buffers
        self._scene = scene_parameters(self._threshold)    # (K, N) of the scene rule, or None
        self._global = global_parameters(self._threshold)  # (K, N) of the frame-wide rule, or None
        relative = self._scene or self._global
        # the last N frames' statistics ((m, s, s_warm) for scene, (m, s_warm) for global)
        self._scene_window: deque | None = deque(maxlen=relative[1]) if relative and relative[1] > 1 else None

    def replace(self, *, threshold: ThresholdSpec | None = None, alpha: float | None = None,
                hue_deg: float | None = None) -> "FramePipeline":
        """A pipeline with other options that shares this one's maps (no recomputation)."""
        new = object.__new__(FramePipeline)
        new._threshold = parse_threshold(self._threshold if threshold is None else threshold)
        new._alpha = _check_alpha(self._alpha if alpha is None else alpha)
        new._hue_deg = _check_hue(self._hue_deg if hue_deg is None else hue_deg)
        new._ir_input = self._ir_input
        new._check_threshold_input()
        new._geo = self._geo
        new._calibration = self._calibration
        new._init_runtime()
        return new

    def reset(self) -> None:
        """Forget the scene threshold's window of past frames (call at the start of each video)."""
        if self._scene_window is not None:
            self._scene_window.clear()

    def _grey(self, ir_raw: np.ndarray, name: str = "ir_raw") -> np.ndarray:
        """The raw IR frame as (h, w) uint8 grey: through ``ir_input``'s gain if there is one."""
        if self._ir_input is not None:
            return self._ir_input.to_grey(ir_raw, name=name, size=self._geo.ir_size)
        if isinstance(ir_raw, np.ndarray) and ir_raw.dtype == np.uint16:
            raise ValueError(f"{name} is 16-bit (raw counts) but this pipeline has no ir_input to bring it to "
                             f"8-bit grey; give ir_input (a stimulus set's 'ir_input' with a gain)")
        return as_grey(ir_raw, name, self._geo.ir_size)

    def _frame_threshold(self, ir: np.ndarray, ir_raw: np.ndarray, *, update: bool) -> tuple[np.ndarray, int]:
        """(grey frame, t) for this frame: t fixed, adaptive on ``ir``, over the scene window, or a temperature's.

        For a temperature the grey frame is :meth:`stimuli.ir_input.IrInput.temperature_grey`'s, whose
        ``I > t`` is exactly the pixels warmer than it; for the per-pixel ``scene:K:N`` it is
        :func:`~stimuli.fusion.equations.local_hot_grey`'s.
        """
        grey, t, _, _ = self._paint(ir, ir_raw, update=update)
        return grey, t

    def _paint(self, ir: np.ndarray, ir_raw: np.ndarray, *, update: bool) -> tuple[np.ndarray, int, int | None, float]:
        """(grey, t, painted pixels or None when not counted yet, the rule's value before the 0-254 clamp).

        The statistics of an adaptive rule are computed once here, for the overlay and for what it
        paints alike; ``update`` adds them to the window of a rule over N frames.
        """
        spec = self._threshold
        if type(spec) is int:
            return ir, spec, None, float(spec)
        if self._scene is not None:
            k, _ = self._scene
            stats = None
            if self._scene_window is not None:
                own = frame_statistics(ir)
                window = [*self._scene_window, own]
                if update:
                    self._scene_window.append(own)
                # statistics.median: for a short window np.median's call overhead is more than the work
                stats = tuple(float(statistics.median(v[i] for v in window)) for i in range(3))
            return _scene_hot(ir, k, self._local_work, stats)
        celsius = celsius_threshold(spec)
        if celsius is not None:
            grey, t = self._ir_input.temperature_grey(ir, ir_raw, celsius)
            return grey, t, None, float(t)
        if self._global is not None:
            k, _ = self._global
            stats = scene_statistics(ir)
            if self._scene_window is not None:
                window = [*self._scene_window, stats]
                if update:
                    self._scene_window.append(stats)
                stats = (float(statistics.median(m for m, _ in window)),
                         float(statistics.median(v for _, v in window)))
            wanted = float(stats[0]) + k * float(stats[1])
            return ir, scene_threshold(stats[0], stats[1], k), None, wanted
        t = threshold_for_frame(ir, spec)
        return ir, t, None, float(t)

    def painted(self, ir_raw: np.ndarray, *, advance: bool = False) -> tuple[float, int, float]:
        """What the threshold paints of this raw IR frame; the scene window advanced only with ``advance``.

        For a frame that is also fused, :meth:`fused_painted` gives both from one computation of the
        threshold. ``advance=True`` adds the frame to the window as :meth:`fused` would (for a pass
        that does not fuse, such as ``wisar check``), from the statistics computed here once.

        Returns
        -------
        share : float
            Fraction of the IR frame's pixels painted (0-1).
        threshold : int
            t for this frame (for the per-pixel ``scene`` rule, one less than its coolest painted pixel).
        wanted : float
            The rule's own value before t is clamped to 0-254 (``median + K sigma`` for ``global``,
            the lowest per-pixel threshold for ``scene``, else t): above 254 only saturated pixels
            are painted.
        """
        grey, t, count, wanted = self._paint(self._grey(ir_raw), ir_raw, update=advance)
        return self._share(grey, t, count), int(t), wanted

    @staticmethod
    def _share(grey: np.ndarray, t: int, count: int | None) -> float:
        if count is None:
            count = cv2.countNonZero(cv2.compare(grey, t, cv2.CMP_GT))
        return float(count) / grey.size

    def advance(self, ir_raw: np.ndarray) -> None:
        """Add this frame to the scene window as :meth:`fused` would, without fusing (a no-op for other thresholds)."""
        if self._scene_window is not None:
            ir = self._grey(ir_raw)
            self._scene_window.append(frame_statistics(ir) if self._scene is not None else scene_statistics(ir))

    # read-only options
    calibration = property(lambda self: self._calibration)
    threshold = property(lambda self: self._threshold)
    ir_input = property(lambda self: self._ir_input)
    alpha = property(lambda self: self._alpha)
    hue_deg = property(lambda self: self._hue_deg)
    undistort_visible = property(lambda self: self._geo.undistort_visible)
    visible_size = property(lambda self: self._geo.vis_size, doc="(W, H) of the visible frames, pixels.")
    ir_size = property(lambda self: self._geo.ir_size, doc="(w, h) of the raw IR frames, pixels.")

    @property
    def maps(self) -> tuple[np.ndarray, np.ndarray]:
        """(map_x, map_y), each (H, W) float32: the raw IR (x, y) read at each shown visible pixel.

        Pixels the IR camera does not see hold -1000. Read-only views.
        """
        mx, my = self._geo.map_x.view(), self._geo.map_y.view()
        mx.flags.writeable = False
        my.flags.writeable = False
        return mx, my

    def ir_coordinates(self, points_xy: np.ndarray) -> np.ndarray:
        """Raw IR pixel positions of visible pixel positions, by the same model as the maps.

        Parameters
        ----------
        points_xy : array_like, (N, 2)
            (x, y) positions in the visible frame as shown (distorted, or
            undistorted with ``undistort_visible``).

        Returns
        -------
        ndarray, (N, 2) float64
            (x, y) in the raw IR frame; NaN where the IR camera does not see.
        """
        g = self._geo
        return _shown_to_ir(points_xy, g.calibration, g.undistort_visible, _ir_max_radius(g.calibration))

    # ------------------------------------------------------------ frames

    def _inputs(self, visible: np.ndarray, ir_raw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        g = self._geo
        return _check_bgr(visible, "visible", g.vis_size), self._grey(ir_raw)

    def shown_visible(self, visible: np.ndarray, *, out: np.ndarray | None = None) -> np.ndarray:
        """The visible frame as this pipeline shows it, without overlay (flicker's off frames).

        Returns
        -------
        ndarray, (H, W, 3) uint8
            A copy of ``visible`` (undistorted with ``undistort_visible``),
            or ``out`` filled with it.
        """
        visible = _check_bgr(visible, "visible", self._geo.vis_size)
        return _shown(self._geo, visible, None if out is None else _prepare_out(out, visible))

    def resolve_threshold(self, ir_raw: np.ndarray) -> int:
        """The grey level t :meth:`fused` would use for this raw IR frame now (the window is not updated).

        For the per-pixel ``scene:K:N``, one less than the coolest painted pixel's level (when none is,
        the frame's lowest threshold): the hot pixels are those of :meth:`thresholded`'s frame above it.
        """
        return self._frame_threshold(self._grey(ir_raw), ir_raw, update=False)[1]

    def thresholded(self, ir_raw: np.ndarray) -> tuple[np.ndarray, int]:
        """(grey, t): the raw IR frame as (h, w) uint8 grey whose pixels above t are the ones :meth:`fused` paints.

        The frame's own grey and :meth:`resolve_threshold` for a frame-wide threshold; for a temperature or
        ``scene:K:N``, the grey frame that threshold is applied to (the window is not updated; a copy, not
        the pipeline's work buffer).
        """
        grey, t = self._frame_threshold(self._grey(ir_raw), ir_raw, update=False)
        return (grey.copy() if grey is self._local_work.get("grey") else grey), t

    def aligned_ir(self, ir_raw: np.ndarray) -> np.ndarray:
        """The raw IR frame resampled onto the visible frame as shown.

        Returns
        -------
        ndarray, (H, W) uint8
            0 where the IR camera does not see.
        """
        ir = self._grey(ir_raw)
        return cv2.remap(ir, self._geo.map_x, self._geo.map_y, cv2.INTER_LINEAR,
                         borderMode=cv2.BORDER_CONSTANT, borderValue=0)

    def hot_region(self, ir_raw: np.ndarray) -> np.ndarray:
        """The visible pixels :meth:`fused` resamples and blends for this IR frame.

        Every visible pixel whose aligned IR value is above the threshold is
        in it: the tiles with a hot IR pixel in their IR footprint (or next to
        it, for footprints smaller than nearly all).

        Returns
        -------
        ndarray, (H, W) bool
        """
        ir = self._grey(ir_raw)
        return self._fuser.region(*self._frame_threshold(ir, ir_raw, update=False))

    def fused(self, visible: np.ndarray, ir_raw: np.ndarray, *, out: np.ndarray | None = None) -> np.ndarray:
        """Eq. 2.6 on the visible frame and the raw IR frame, aligned by the calibration.

        Parameters
        ----------
        visible : ndarray, (H, W, 3) uint8
            BGR visible frame as recorded.
        ir_raw : ndarray, (h, w) or (h, w, 3) uint8
            Raw IR frame as recorded.
        out : ndarray, (H, W, 3) uint8, optional
            Where to write the frame; may be ``visible`` itself (or a view of
            all of it): fused in place, only hot pixels are touched, the
            fastest way.

        Returns
        -------
        ndarray, (H, W, 3) uint8
            Equal to ``fuse(base, self.aligned_ir(ir_raw), threshold=t)``
            with t = :meth:`resolve_threshold` and base the visible frame
            (undistorted with ``undistort_visible``).
        """
        spec = self._threshold
        if out is None and type(spec) is int and self._ir_input is None and type(visible) is np.ndarray \
                and type(ir_raw) is np.ndarray:
            # The common case (a fixed grey level, grey 8-bit IR, a new frame) checked in one test: what
            # _inputs and _frame_threshold would check and return, without their calls (at 640x480 a frame's
            # Python overhead is about a third of its time).
            (W, H), (w, h) = self._geo.vis_size, self._geo.ir_size
            if visible.shape == (H, W, 3) and ir_raw.shape == (h, w) and visible.dtype == np.uint8 \
                    and ir_raw.dtype == np.uint8:
                return self._fuser.fused(visible, ir_raw, spec, None)
        return self.fused_painted(visible, ir_raw, out=out)[0]

    def fused_painted(self, visible: np.ndarray, ir_raw: np.ndarray, *,
                      out: np.ndarray | None = None) -> tuple[np.ndarray, tuple[float, int, float]]:
        """:meth:`fused` and :meth:`painted` of the same frame, the threshold computed once.

        Returns
        -------
        frame : ndarray, (H, W, 3) uint8
            :meth:`fused`'s frame (the scene window advanced, as by :meth:`fused`).
        painted : tuple
            (share, t, wanted) as :meth:`painted` returns them before the window advances.
        """
        visible, ir = self._inputs(visible, ir_raw)
        if out is not None:
            out = _same_or_separate(_prepare_out(out, visible), visible)
        grey, t, count, wanted = self._paint(ir, ir_raw, update=True)
        frame = self._fuser.fused(visible, grey, t, out)
        return frame, (self._share(grey, t, count), int(t), wanted)

    def side_by_side(self, visible: np.ndarray, ir_raw: np.ndarray) -> np.ndarray:
        """Fig. 3.1: visible on the left, IR on the right, at one height, aspect kept.

        Returns
        -------
        ndarray, (H, W + w * H / h rounded, 3) uint8
            The IR frame (grey, as BGR) scaled with ``cv2.INTER_LINEAR`` to
            the visible height. With ``undistort_visible`` both are undistorted.
        """
        visible, ir = self._inputs(visible, ir_raw)
        g = self._geo
        base = _shown(self._geo, visible, None) if g.undistort_visible else visible
        if g.undistort_visible:
            ir = cv2.remap(ir, g.ir_undist_x, g.ir_undist_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
        W, H = g.vis_size
        w, h = g.ir_size
        width = max(1, int(round(w * H / h)))
        right = cv2.cvtColor(cv2.resize(ir, (width, H), interpolation=cv2.INTER_LINEAR), cv2.COLOR_GRAY2BGR)
        return cv2.hconcat([base, right])

    def checkerboard(self, visible: np.ndarray, ir_raw: np.ndarray, squares: int = 8) -> np.ndarray:
        """Fig. 2.7: squares of the visible frame and of the aligned IR frame, alternating.

        Parameters
        ----------
        squares : int
            Squares across the frame width (square side ``ceil(W / squares)``
            pixels); the top-left square shows the visible frame.

        Returns
        -------
        ndarray, (H, W, 3) uint8
            Misalignment shows as edges that break at square borders.
        """
        if isinstance(squares, bool) or not isinstance(squares, (int, np.integer)) or squares < 1:
            raise ValueError(f"squares must be a positive int (squares across the width), got {squares!r}")
        visible, ir = self._inputs(visible, ir_raw)
        W, H = self._geo.vis_size
        mask = self._checker_masks.get(int(squares))
        if mask is None:
            side = -(-W // int(squares))
            yy, xx = np.mgrid[0:H, 0:W]
            mask = np.where(((yy // side) + (xx // side)) % 2 == 1, 255, 0).astype(np.uint8)
            self._checker_masks[int(squares)] = mask
        out = _shown(self._geo, visible, None)
        ir_bgr = cv2.cvtColor(self.aligned_ir(ir), cv2.COLOR_GRAY2BGR)
        cv2.copyTo(ir_bgr, mask, out)
        return out
