"""The tile accelerator: Eq. 2.6 on only the part of a frame that can be hot, bit for bit the
full-frame result.

The overlay changes only hot pixels, and whether a visible pixel can be hot
is decided at IR resolution: a bilinear sample is never brighter than its
four source pixels, so a visible pixel can be hot only if one of the IR
pixels around its map position is. The visible frame is split into tiles
(:mod:`stimuli.fusion.geometry` precomputes for each tile the IR pixel box its
map reads from), and per frame the raw IR frame is dilated (a maximum filter)
by the size of nearly all boxes, so that one byte per tile says whether a hot
pixel lies in the window of that size at the corner of its box (larger than
the box for the smaller boxes: a tile more, never one less; the few larger
boxes have a byte for each window of a grid that covers them). Only the hot tiles are remapped
and blended, stacked into one image so that each step is one OpenCV
call (the cv2.remap of a pixel does not depend on where it sits, so the result
is the full remap's); the rest of the frame is a plain copy, or untouched when
fusing in place. The tiles' visible pixels are gathered and scattered as whole
tile rows (one numpy take/put of opaque tw-pixel items). When most tiles are
hot, one full-frame pass is cheaper and is used instead.

``benchmarks/fusion.py`` measures it (``benchmarks/HISTORY.md``: what was
tried); OpenCV's thread count (``cv2.setNumThreads``) is process-wide and left
to the caller.
"""

from __future__ import annotations

import cv2
import numpy as np

from stimuli.fusion.equations import _blend, _overlay_colours
from stimuli.fusion.geometry import _Geometry, _shown, _tile_grid

#: Pixels per band of the full-frame pass (intermediates of ~0.5 MB stay in cache).
_BAND_PIXELS = 65536
#: Pixels of stacked hot tiles processed at once.
_STACK_PIXELS = 131072
#: Stacked tiles of up to this many pixels are remapped on one thread, as one-row images of at most
#: _REMAP_ROW_PIXELS (cv2.remap needs fewer than SHRT_MAX columns); larger stacks as one image that
#: OpenCV may split between threads.
_SERIAL_REMAP_PIXELS = 65536
_REMAP_ROW_PIXELS = 32000
#: Most tiles stacked into one image (cv2.remap needs fewer than SHRT_MAX rows).
_MAX_STACK_ROWS = 32000
#: With more than this fraction of the tiles hot, one full-frame pass is cheaper than the tiles.
_FULL_FRAME_FRACTION = 0.6
#: ``mode`` of every numpy take into a work buffer: with the default ``"raise"`` numpy buffers ``out`` (a
#: temporary the size of the result, then a copy: numpy.take's documentation), which made the per-frame
#: takes 2-10x slower. The indices are the geometry's own (tiles, tile rows, integral-image corners),
#: always in range, so clipping never changes one.
_TAKE = "clip"
#: No hot tile.
_NO_TILES = np.empty(0, np.intp)
_NO_TILES.flags.writeable = False


class _Scratch:
    """Per-pipeline work buffers, so a frame allocates little.

    ``ir``, ``mask``, ``colour``, ``packed`` are frame-sized (or views into
    frame-sized buffers); ``tile_mx``/``tile_my`` hold stacked tile maps, ``tile_idx``
    their pixel rows' indices and ``tile_vis`` their visible pixels.
    """

    def __init__(self, vis_size: tuple[int, int], tile: tuple[int, int] = (1, 1), n_tiles: int = 0) -> None:
        W, H = vis_size
        self.ir = np.empty((H, W), np.uint8)
        self.mask = np.empty((H, W), np.uint8)
        self.colour = np.empty((H, W, 3), np.uint8)
        self.packed = np.empty((H, W), np.int32)
        tw, th = tile
        rows = n_tiles  # tiles stacked at most per chunk
        self.tile_mx = np.empty((rows, th * tw), np.float32)
        self.tile_my = np.empty((rows, th * tw), np.float32)
        self.tile_idx = np.empty((rows, th), np.intp)
        self.tile_vis = np.empty((rows, th * tw, 3), np.uint8)
        self.stacked = _Stack(np.empty((rows, th * tw), np.uint8), np.empty((rows, th * tw), np.uint8),
                              np.empty((rows, th * tw, 3), np.uint8), np.empty((rows, th * tw), np.int32))

    def view(self, y0: int, y1: int, x0: int, x1: int) -> "_Scratch":
        """Views of the frame buffers on a rectangle (end exclusive)."""
        v = object.__new__(_Scratch)
        v.ir = self.ir[y0:y1, x0:x1]
        v.mask = self.mask[y0:y1, x0:x1]
        v.colour = self.colour[y0:y1, x0:x1]
        v.packed = self.packed[y0:y1, x0:x1]
        return v

    def stack(self, rows: int) -> "_Stack":
        """Contiguous buffers for ``rows`` stacked tiles, one tile per row."""
        s = self.stacked
        return _Stack(s.ir[:rows], s.mask[:rows], s.colour[:rows], s.packed[:rows])


class _Stack:
    """Work buffers of stacked tiles (a plain class: created every frame, so cheap)."""

    __slots__ = ("ir", "mask", "colour", "packed")

    def __init__(self, ir: np.ndarray, mask: np.ndarray, colour: np.ndarray, packed: np.ndarray) -> None:
        self.ir, self.mask, self.colour, self.packed = ir, mask, colour, packed


class _HotTileFuser:
    """Eq. 2.6 with one geometry, opacity and colour table, resampling and blending only the hot tiles.

    Holds the work buffers: one per pipeline (and so per thread).

    Parameters
    ----------
    geo : _Geometry
        The maps and tiles (shared between pipelines).
    alpha : float
        Overlay opacity, 0-1 (checked by the caller).
    packed_table : ndarray, (256,) int32
        :func:`stimuli.fusion.equations._packed_table` of the hue.
    """

    def __init__(self, geo: _Geometry, alpha: float, packed_table: np.ndarray) -> None:
        self.geo, self.alpha, self.table = geo, alpha, packed_table
        (tw, th), (ntx, nty) = geo.tile, geo.tiles
        # tiles stacked per chunk: about _STACK_PIXELS pixels, so intermediates stay in cache
        self.stack_tiles = max(1, min(_MAX_STACK_ROWS, _STACK_PIXELS // (tw * th)))
        self.scratch = _Scratch(geo.vis_size, geo.tile, min(ntx * nty, self.stack_tiles))
        w, h = geo.ir_size
        self.ir_hot = np.empty((h, w), np.uint8)            # for the strips: the thresholded raw IR frame
        self.ir_hot_sum = np.empty((h + 1, w + 1), np.int32)  # and its integral image
        self.ir_hot_sum_flat = self.ir_hot_sum.reshape(-1)    # (a view: cv2.integral writes into the buffer)
        # a tile row (tw BGR pixels) as one opaque item, for 1-D take/put
        self.row_item = np.dtype((np.void, 3 * tw))
        # Set up once what hot_tiles reads per frame (at 640x480 a frame's Python overhead is a third of its
        # time): each tile's window in the dilated IR frame, the strips' integral-image corners, the buffers.
        n_tiles = ntx * nty
        self.n_tiles = n_tiles
        self.hot_kernel, self.tile_window, self.extra_window, self.extra_tile = _tile_windows(
            geo.box_index[:, :n_tiles], geo.ir_size)
        # the dilated IR frame, flat, with one cell more that is never hot (0: the window of unseen tiles)
        self.ir_near_flat = np.zeros(h * w + 1, np.uint8)
        self.ir_near = self.ir_near_flat[: h * w].reshape(h, w)
        self.tile_near = np.empty(n_tiles, np.uint8)
        self.tile_hot = np.empty(n_tiles, bool)
        self.strip_box = np.ascontiguousarray(geo.box_index[:, n_tiles:])
        self.full_frame_tiles = _FULL_FRAME_FRACTION * n_tiles
        self.one_chunk_layout = not geo.undistort_visible and ntx * tw == geo.vis_size[0]
        self.tile_pixels = tw * th
        # one-row views of the stacked buffers, for the one-chunk path (cv2.remap of one row stays on one
        # thread, see _remap_tiles); the colours' int32 buffer also as 4 bytes per pixel (B, G, R, 0)
        sc = self.scratch
        self.row_mx, self.row_my = sc.tile_mx.reshape(1, -1), sc.tile_my.reshape(1, -1)
        st = sc.stacked
        self.row_ir, self.row_mask = st.ir.reshape(1, -1), st.mask.reshape(1, -1)
        self.row_packed, self.row_colour = st.packed.reshape(1, -1), st.colour.reshape(1, -1, 3)
        self.row_bgra = st.packed.view(np.uint8).reshape(1, -1, 4)
        self.row_vis = sc.tile_vis.reshape(1, -1, 3)
        self.tile_items = sc.tile_vis.reshape(-1).view(self.row_item)

    # ------------------------------------------------------------ which tiles

    def hot_tiles(self, ir: np.ndarray, t: int) -> tuple[np.ndarray, list[tuple[int, int, int, int]]]:
        """Indices of the whole tiles (row-major) and the strips that can hold hot pixels (``ir > t``)."""
        if t >= 255 or ir.max() <= t:  # nothing hot: the maximum costs a seventh of the dilation
            return _NO_TILES, []
        # A tile can be hot only if its IR box holds a pixel above t; nearly every box fits in the kernel's
        # window at its top-left corner, so the IR frame dilated by the kernel (a maximum filter anchored there)
        # is above t at that corner for every such tile (and for a few whose box, smaller than the kernel, is
        # only near such a pixel). One dilation and one byte per tile: half the time of the boxes' sums from an
        # integral image of the thresholded frame, and no full-frame threshold.
        cv2.dilate(ir, self.hot_kernel, dst=self.ir_near, anchor=(0, 0))
        near = self.ir_near_flat.take(self.tile_window, out=self.tile_near, mode=_TAKE)
        hot_tile = np.greater(near, t, out=self.tile_hot)
        if self.extra_window.size:  # the few boxes larger than the kernel: their further windows
            hot_tile[self.extra_tile[self.ir_near_flat.take(self.extra_window) > t]] = True
        # the method nonzero() of the 1-D array, as np.flatnonzero's wrapper costs as much as the work here
        tiles = hot_tile.nonzero()[0]
        if not self.strip_box.shape[1]:
            return tiles, []
        # the strips (right and bottom remainders, rare): their boxes' sums, non-zero where d - b != c - a
        hot = cv2.compare(ir, t, cv2.CMP_GT, dst=self.ir_hot)
        cv2.integral(hot, sum=self.ir_hot_sum, sdepth=cv2.CV_32S)
        a, b, c, d = self.ir_hot_sum_flat.take(self.strip_box)
        strips = self.geo.strips
        return tiles, [strips[i] for i in np.flatnonzero(np.not_equal(d - b, c - a)).tolist()]

    def region(self, ir: np.ndarray, t: int) -> np.ndarray:
        """(H, W) bool: the visible pixels :meth:`fused` resamples and blends."""
        g = self.geo
        tiles, strips = self.hot_tiles(ir, t)
        W, H = g.vis_size
        (tw, th), (ntx, _) = g.tile, g.tiles
        region = np.zeros((H, W), bool)
        for i in tiles.tolist():
            ty, tx = divmod(i, ntx)
            region[ty * th:(ty + 1) * th, tx * tw:(tx + 1) * tw] = True
        for x0, y0, x1, y1 in strips:
            region[y0:y1, x0:x1] = True
        return region

    # ------------------------------------------------------------ the frame

    def fused(self, visible: np.ndarray, ir: np.ndarray, t: int, out: np.ndarray | None) -> np.ndarray:
        """Eq. 2.6 of ``visible`` (H, W, 3) and the raw grey ``ir`` (h, w) at threshold ``t``.

        ``out`` is None, ``visible`` itself or an array that shares no memory with it (the caller
        checks). Returns the frame: ``out``, or a new array when ``out`` is None.
        """
        tiles, strips = self.hot_tiles(ir, t)
        if not tiles.size and not strips:  # nothing hot: the frame as shown
            return _shown(self.geo, visible, out)
        n = tiles.size
        if n > self.full_frame_tiles:
            return self._fused_full_frame(visible, ir, t, out)
        if not strips and 0 < n <= self.stack_tiles and self.one_chunk_layout and visible.flags.c_contiguous:
            return self._fused_one_chunk(visible, ir, t, tiles, out)
        base = self._fused_tiles(visible, ir, t, tiles, out)
        self._fused_strips(base, ir, t, strips)
        return base

    def _fused_full_frame(self, visible: np.ndarray, ir: np.ndarray, t: int, out: np.ndarray | None) -> np.ndarray:
        """Mostly hot: one full-frame pass (and no preliminary copy)."""
        g, sc, alpha = self.geo, self.scratch, self.alpha
        src = _shown(g, visible, None) if g.undistort_visible else visible
        if out is None:
            out = src if g.undistort_visible else np.empty_like(visible)
        # In bands of rows, so the intermediate images stay in the CPU
        # cache (the full-frame version is memory bound at 4K).
        W, H = g.vis_size
        rows = max(1, _BAND_PIXELS // W)
        for y0 in range(0, H, rows):
            y1 = min(H, y0 + rows)
            band = sc.view(0, y1 - y0, 0, W)
            ir_v = cv2.remap(ir, g.map_x[y0:y1], g.map_y[y0:y1], cv2.INTER_LINEAR, dst=band.ir,
                             borderMode=cv2.BORDER_CONSTANT, borderValue=0)
            o = _overlay_colours(ir_v, self.table, band)
            src_b, out_b = src[y0:y1], out[y0:y1]
            if out is src:
                cv2.addWeighted(src_b, 1.0 - alpha, o, alpha, 0.0, dst=o)
                cv2.copyTo(o, cv2.compare(ir_v, t, cv2.CMP_GT, dst=band.mask), out_b)
            else:
                cv2.addWeighted(src_b, 1.0 - alpha, o, alpha, 0.0, dst=out_b)
                cv2.copyTo(src_b, cv2.compare(ir_v, t, cv2.CMP_LE, dst=band.mask), out_b)
        return out

    def _fused_one_chunk(self, visible: np.ndarray, ir: np.ndarray, t: int, tiles: np.ndarray,
                         out: np.ndarray | None) -> np.ndarray:
        """:meth:`_fused_tiles` when the hot ``tiles`` fit in one chunk, the frame is shown as recorded, is
        C-contiguous and its tiles span its width: the common case at 640x480, with the per-frame steps
        inlined (no chunk loop, no layout tests: a frame's Python overhead is about a third of its time)."""
        sc, g = self.scratch, self.geo
        k = tiles.size
        n = k * self.tile_pixels
        if n > _REMAP_ROW_PIXELS:
            ir_v = self._remap_tiles(ir, tiles).reshape(1, n)
        else:  # _remap_tiles' one-piece case, inlined, on the one-row views of the buffers
            g.tile_map_x.take(tiles, axis=0, out=sc.tile_mx[:k], mode=_TAKE)
            g.tile_map_y.take(tiles, axis=0, out=sc.tile_my[:k], mode=_TAKE)
            ir_v = self.row_ir[:, :n]
            cv2.remap(ir, self.row_mx[:, :n], self.row_my[:, :n], cv2.INTER_LINEAR, dst=ir_v,
                      borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        rows = g.tile_rows.take(tiles, axis=0, out=sc.tile_idx[:k], mode=_TAKE).reshape(-1)
        items = self.tile_items[: rows.size]
        visible.reshape(-1).view(self.row_item).take(rows, out=items, mode=_TAKE)
        # _blend inlined on the one-row views (the same calls; no test for "nothing hot": then the scatter
        # below writes back the pixels it read)
        flat = self.row_vis[:, :n]
        # I > t as 255 (cv2.threshold: the same mask as cv2.compare(CMP_GT), a microsecond less a call)
        mask = cv2.threshold(ir_v, t, 255, cv2.THRESH_BINARY, dst=self.row_mask[:, :n])[1]
        cv2.LUT(ir_v, self.table, dst=self.row_packed[:, :n])
        o = cv2.cvtColor(self.row_bgra[:, :n], cv2.COLOR_BGRA2BGR, dst=self.row_colour[:, :n])
        cv2.addWeighted(flat, 1.0 - self.alpha, o, self.alpha, 0.0, dst=o)
        cv2.copyTo(o, mask, flat)
        # the output copy after the blend, so the scatter finds it in the cache (see _fused_tiles)
        if out is None:
            base = visible.copy()
        elif out is visible:
            base = visible
        else:
            base = _shown(g, visible, out)
        if base.flags.c_contiguous:
            base.reshape(-1).view(self.row_item).put(rows, items)
        else:
            self._scatter(base, tiles, sc.tile_vis[:k], None)
        return base

    def _fused_tiles(self, visible: np.ndarray, ir: np.ndarray, t: int, tiles: np.ndarray,
                     out: np.ndarray | None) -> np.ndarray:
        """The frame as shown with the hot ``tiles`` blended (the strips not yet): ``out`` or a new array.

        The hot tiles are stacked as the rows of one (k, th * tw) image, so each step is one OpenCV
        call however many tiles are hot, in chunks of about _STACK_PIXELS, so the intermediates stay
        in cache.
        """
        g, sc = self.geo, self.scratch
        n = int(tiles.size)
        step = self.stack_tiles
        # The tiles are read from the frame as shown. When they fit in one chunk and the frame is shown
        # as recorded, they are read from `visible` and the output copy is made after the blend, just before
        # the scatter into it, which then finds the output in the cache; with several chunks copying first
        # is faster (benchmarks/HISTORY.md).
        base = None if n and n <= step and not g.undistort_visible else _shown(g, visible, out)
        src = visible if base is None else base
        by_rows = n > 0 and src.flags.c_contiguous and g.tiles[0] * g.tile[0] == g.vis_size[0]
        for start in range(0, n, step):
            chunk = tiles[start:start + step]
            k = int(chunk.size)
            ir_v = self._remap_tiles(ir, chunk)
            flat, rows = self._gather(src, chunk, by_rows)
            if not _blend(flat, ir_v, t, self.alpha, self.table, flat, sc.stack(k)):
                continue
            if base is None:
                base = _shown(g, visible, out)
            self._scatter(base, chunk, flat, rows)
        if base is None:
            base = _shown(g, visible, out)
        return base

    def _fused_strips(self, base: np.ndarray, ir: np.ndarray, t: int,
                      strips: list[tuple[int, int, int, int]]) -> None:
        """Blend the hot ``strips`` (right and bottom remainders) of ``base`` in place."""
        g, sc = self.geo, self.scratch
        for x0, y0, x1, y1 in strips:
            view = sc.view(y0, y1, x0, x1)
            ir_v = cv2.remap(ir, g.map_x[y0:y1, x0:x1], g.map_y[y0:y1, x0:x1], cv2.INTER_LINEAR, dst=view.ir,
                             borderMode=cv2.BORDER_CONSTANT, borderValue=0)
            block = base[y0:y1, x0:x1]
            _blend(block, ir_v, t, self.alpha, self.table, block, view)

    # ------------------------------------------------------------ the stacked tiles

    def _remap_tiles(self, ir: np.ndarray, chunk: np.ndarray) -> np.ndarray:
        """The aligned IR of the tiles ``chunk`` (k,), stacked: (k, th * tw) uint8, a view of scratch."""
        g, sc = self.geo, self.scratch
        k = chunk.size
        mx = g.tile_map_x.take(chunk, axis=0, out=sc.tile_mx[:k], mode=_TAKE)
        my = g.tile_map_y.take(chunk, axis=0, out=sc.tile_my[:k], mode=_TAKE)
        dst = sc.stacked.ir[:k]
        pixels = k * mx.shape[1]
        if pixels > _SERIAL_REMAP_PIXELS:
            return cv2.remap(ir, mx, my, cv2.INTER_LINEAR, dst=dst, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        if pixels <= _REMAP_ROW_PIXELS:  # one piece (the common case, without the loop's slicing)
            cv2.remap(ir, mx.reshape(1, -1), my.reshape(1, -1), cv2.INTER_LINEAR, dst=dst.reshape(1, -1),
                      borderMode=cv2.BORDER_CONSTANT, borderValue=0)
            return dst
        # A small remap: cv2.remap of a pixel does not depend on the image's shape, so the stacked tiles
        # are remapped as images of one row (at most _REMAP_ROW_PIXELS wide, as cv2.remap needs fewer than
        # SHRT_MAX columns). OpenCV splits a remap between threads by rows, and for a remap this small the
        # hand-off to a second thread costs more than it saves; one row is also a little faster on one
        # thread than many short rows (benchmarks/HISTORY.md).
        per = max(1, _REMAP_ROW_PIXELS // mx.shape[1])
        for i in range(0, k, per):
            j = min(k, i + per)
            cv2.remap(ir, mx[i:j].reshape(1, -1), my[i:j].reshape(1, -1), cv2.INTER_LINEAR,
                      dst=dst[i:j].reshape(1, -1), borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        return dst

    def _gather(self, src: np.ndarray, chunk: np.ndarray, by_rows: bool) -> tuple[np.ndarray, np.ndarray | None]:
        """The visible pixels of the tiles ``chunk`` (k,) of ``src``, stacked: ((k, th * tw, 3) uint8, a view
        of scratch; the tile rows' indices (k * th,) when gathered ``by_rows``, else None)."""
        g, sc = self.geo, self.scratch
        k = int(chunk.size)
        flat = sc.tile_vis[:k]
        if by_rows:
            # The frame seen as a 1-D array of tile rows (tw pixels each, one opaque item): a 1-D take/put
            # gathers and scatters the tiles' pixel rows faster than numpy's 2-index fancy indexing
            # grid[ty, :, tx] (OpenCV has no call for either).
            rows = g.tile_rows.take(chunk, axis=0, out=sc.tile_idx[:k], mode=_TAKE).reshape(-1)
            src.reshape(-1).view(self.row_item).take(rows, out=flat.reshape(-1).view(self.row_item), mode=_TAKE)
            return flat, rows
        (tw, th), (ntx, _) = g.tile, g.tiles
        ty, tx = np.divmod(chunk, ntx)
        flat.reshape(k, th, tw, 3)[...] = _tile_grid(src, g)[ty, :, tx]
        return flat, None

    def _scatter(self, base: np.ndarray, chunk: np.ndarray, flat: np.ndarray, rows: np.ndarray | None) -> None:
        """Write the stacked tiles ``flat`` back into their places in ``base`` (the inverse of :meth:`_gather`)."""
        if rows is not None and base.flags.c_contiguous:
            base.reshape(-1).view(self.row_item).put(rows, flat.reshape(-1).view(self.row_item))
            return
        g = self.geo
        (tw, th), (ntx, _) = g.tile, g.tiles
        ty, tx = np.divmod(chunk, ntx)
        _tile_grid(base, g)[ty, :, tx] = flat.reshape(-1, th, tw, 3)


def _tile_windows(box_index: np.ndarray, ir_size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray, np.ndarray,
                                                                          np.ndarray]:
    """The dilation kernel and each tile's windows that together answer "is a hot IR pixel in its box".

    Parameters
    ----------
    box_index : ndarray, (4, n) intp
        The tiles' boxes as flat integral-image corners (a, b, c, d) in an image of (h + 1, w + 1)
        (:attr:`stimuli.fusion.geometry._Geometry.box_index`).
    ir_size : tuple of int
        (w, h) of the IR frame, pixels.

    Returns
    -------
    kernel : ndarray, (ky, kx) uint8
        All ones, as wide and as high as 99 % of the boxes, IR pixels (a few boxes at the edges of a
        strongly distorted lens are larger: they get more windows).
    window : ndarray, (n,) intp
        Flat index into the (h, w) IR frame dilated by ``kernel`` anchored at its top-left corner: the
        box's top-left pixel, whose dilated value is the maximum over the kernel-sized window there;
        ``h * w`` (one past the frame, a cell that holds 0, never hot) for a box that is empty (a tile
        the IR camera does not see).
    extra_window, extra_tile : ndarray, (m,) intp
        The further windows of the boxes larger than the kernel (the kernel-sized windows at
        ``x0, x0 + kx, ..., x1 - kx`` by ``y0, y0 + ky, ..., y1 - ky`` cover the box), and their tiles.
    """
    w, h = ir_size
    y0, x0 = np.divmod(box_index[0], w + 1)
    x1 = box_index[1] % (w + 1)
    y1 = box_index[2] // (w + 1)
    empty = (x1 <= x0) | (y1 <= y0)
    bw, bh = (x1 - x0)[~empty], (y1 - y0)[~empty]
    kx = int(np.ceil(np.percentile(bw, 99))) if bw.size else 1
    ky = int(np.ceil(np.percentile(bh, 99))) if bh.size else 1
    window = np.where(empty, h * w, y0 * w + x0).astype(np.intp)
    extra_window, extra_tile = [], []
    for i in np.flatnonzero(~empty & ((x1 - x0 > kx) | (y1 - y0 > ky))).tolist():
        xs = sorted({*range(int(x0[i]), int(x1[i]) - kx, kx), max(int(x0[i]), int(x1[i]) - kx)})
        ys = sorted({*range(int(y0[i]), int(y1[i]) - ky, ky), max(int(y0[i]), int(y1[i]) - ky)})
        extra = [y * w + x for y in ys for x in xs if (x, y) != (x0[i], y0[i])]
        extra_window += extra
        extra_tile += [i] * len(extra)
    return (np.ones((ky, kx), np.uint8), window, np.array(extra_window, np.intp),
            np.array(extra_tile, np.intp))
