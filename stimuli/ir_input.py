"""IR input as cameras give it: 8-bit grey video, 16-bit grey frames (a folder of PNG/TIFF, or a
16-bit video OpenCV decodes, e.g. FFV1 gray16), the gain from raw counts to the 8-bit grey of
Eq. 2.5, counts -> degrees Celsius for radiometric cameras, and the refusal of palette-coloured IR.

The stimulus set's ``manifest.json`` (format ``wisar-stimuli/2``) describes it under ``"ir_input"``::

    "ir_input": {
      "bits": 16,                                        8 (grey video, the default) or 16
      "gain": {"mode": "fixed", "counts": [2600, 2750]}  or {"mode": "auto", "percentiles": [1, 99]}
      "planck": {"R1": 364058, "B": 1428, "F": 1, "O": -228, "R2": 1}     optional, radiometric
      "linear": {"counts": [2650, 2730], "celsius": [21.5, 23.0]}        optional, radiometric
    }

Gain (counts -> grey)
---------------------
``grey = clip(round((c - lo) * 255 / (hi - lo)), 0, 255)`` (float64, rounded half to even, as
``np.rint``). ``fixed``: lo, hi from the manifest, the same for every frame (a temperature keeps its
grey level through the video). ``auto``: lo, hi are the frame's ``percentiles`` (numpy's
``inverted_cdf`` over the frame's counts; ``[0, 100]`` is min-max), recomputed per frame, as a
camera's automatic gain does. 8-bit frames without a gain are used as they are.

Counts -> degrees Celsius
-------------------------
``planck``: the camera's published constants (FLIR files carry them: ``exiftool -Planck*``), apparent
temperature at emissivity 1 without atmospheric correction:
``T = B / ln(R1 / (R2 (c - O)) + F) - 273.15``. ``linear``: a least-squares line through the given
(counts, degrees C) pairs (at least two distinct counts), e.g. two reference temperatures read in the
camera's software at the scene's coldest and warmest points; it is exact only within that range.
:meth:`IrInput.describe` says which one is in use.

Palette IR
----------
A frame meant to be grey whose channels differ by more than :data:`PALETTE_SPREAD` grey levels on
more than :data:`PALETTE_FRACTION` of its pixels is a palette (rainbow, ironbow, ...) rendering:
its grey level is not the scene's temperature order, so it is refused (:func:`palette_problem`).
Lossy compression of a grey video leaves at most a few levels of spread (3 measured on mp4v).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import cv2
import numpy as np

from wisar_common.errors import InputError
from stimuli.video import FRAME_SUFFIXES, frame_files, is_sequence  # noqa: F401 (sequences read as every recording)

#: Channel spread (max - min of B, G, R) above which a pixel counts as coloured, grey levels.
PALETTE_SPREAD = 16
#: Fraction of coloured pixels above which a frame is a palette rendering.
PALETTE_FRACTION = 0.05
KELVIN = 273.15
_EXPORT_HINT = ("export the IR as grey frames (FLIR Tools/Thermal Studio: palette 'Grey' or 'White hot'; "
                "DJI Thermal Analysis Tool: 'White hot') or, better, the raw 16-bit counts "
                "(exiftool -b -RawThermalImage FILE.jpg > FILE_raw.tiff) as a folder of PNG/TIFF frames "
                "with an 'ir_input' of 16 bits")


# --------------------------------------------------------------------- radiometry

@dataclass(frozen=True)
class Planck:
    """FLIR's Planck constants (``exiftool -Planck* FILE``): counts <-> apparent temperature.

    Attributes
    ----------
    R1, B, F, O, R2 : float
        ``T[K] = B / ln(R1 / (R2 (counts - O)) + F)``; emissivity 1, no atmosphere.
    """

    R1: float
    B: float
    F: float
    O: float
    R2: float

    def __post_init__(self) -> None:
        for name in ("R1", "B", "F", "O", "R2"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"planck.{name} must be a finite number, got {v!r}")
        if self.R1 <= 0 or self.B <= 0 or self.R2 <= 0:
            raise ValueError(f"planck R1, B and R2 must be > 0 (as exiftool prints them), got "
                             f"R1={self.R1} B={self.B} R2={self.R2}")

    def celsius(self, counts: np.ndarray | float) -> np.ndarray:
        """Apparent temperature of raw counts, degrees C (NaN where counts <= O)."""
        c = np.asarray(counts, dtype=np.float64)
        with np.errstate(divide="ignore", invalid="ignore"):
            return self.B / np.log(self.R1 / (self.R2 * (c - self.O)) + self.F) - KELVIN

    def counts(self, celsius: float) -> float:
        """Raw counts of an apparent temperature (the inverse of :meth:`celsius`)."""
        return float(self.R1 / (self.R2 * (math.exp(self.B / (float(celsius) + KELVIN)) - self.F)) + self.O)

    def describe(self) -> str:
        return (f"Planck (R1 {self.R1:g}, B {self.B:g}, F {self.F:g}, O {self.O:g}, R2 {self.R2:g}; "
                f"apparent temperature, emissivity 1)")


@dataclass(frozen=True)
class LinearCelsius:
    """``T = slope * counts + offset``, a least-squares line through reference (counts, degrees C) pairs.

    Attributes
    ----------
    counts, celsius : tuple of float
        The reference pairs (at least two distinct counts).
    """

    counts: tuple[float, ...]
    celsius: tuple[float, ...]

    def __post_init__(self) -> None:
        c, t = tuple(float(v) for v in self.counts), tuple(float(v) for v in self.celsius)
        if len(c) != len(t) or len(set(c)) < 2 or not all(map(math.isfinite, c + t)):
            raise ValueError(f"linear needs 'counts' and 'celsius' lists of equal length with at least two "
                             f"distinct finite counts, got counts {list(self.counts)} celsius {list(self.celsius)}")
        slope, _ = np.polyfit(c, t, 1)
        if slope <= 0:
            raise ValueError(f"linear: degrees C must rise with counts (a warmer pixel reads more counts), "
                             f"got a slope of {slope:g} C/count from counts {list(c)} celsius {list(t)}")
        object.__setattr__(self, "counts", c)
        object.__setattr__(self, "celsius", t)

    @property
    def line(self) -> tuple[float, float]:
        """(slope degrees C per count, offset degrees C)."""
        slope, offset = np.polyfit(self.counts, self.celsius, 1)
        return float(slope), float(offset)

    def celsius_of(self, counts: np.ndarray | float) -> np.ndarray:
        slope, offset = self.line
        return np.asarray(counts, dtype=np.float64) * slope + offset

    def counts_of(self, celsius: float) -> float:
        slope, offset = self.line
        return (float(celsius) - offset) / slope

    def describe(self) -> str:
        slope, offset = self.line
        return (f"linear fit over {len(self.counts)} reference points, {min(self.counts):g}-{max(self.counts):g} "
                f"counts ({slope:.6g} C/count, {offset:.6g} C at 0 counts)")


# --------------------------------------------------------------------------- gain

@dataclass(frozen=True)
class IrGain:
    """Raw counts -> 8-bit grey: ``clip(round((c - lo) 255 / (hi - lo)), 0, 255)``.

    Attributes
    ----------
    mode : {"fixed", "auto"}
    counts : tuple of float, optional
        (lo, hi) for ``fixed``, lo < hi.
    percentiles : tuple of float
        (low, high) percentiles of each frame for ``auto``, 0 <= low < high <= 100.
    """

    mode: str
    counts: tuple[float, float] | None = None
    percentiles: tuple[float, float] = (1.0, 99.0)

    def __post_init__(self) -> None:
        if self.mode == "fixed":
            c = self.counts
            if (not isinstance(c, (tuple, list)) or len(c) != 2
                    or not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in c)
                    or not c[0] < c[1]):
                raise ValueError(f"gain 'fixed' needs 'counts': [lo, hi] with lo < hi (the raw counts shown as "
                                 f"black and white), got {c!r}")
            object.__setattr__(self, "counts", (float(c[0]), float(c[1])))
        elif self.mode == "auto":
            p = self.percentiles
            if (not isinstance(p, (tuple, list)) or len(p) != 2
                    or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in p)
                    or not 0 <= p[0] < p[1] <= 100):
                raise ValueError(f"gain 'auto' needs 'percentiles': [low, high] with 0 <= low < high <= 100 "
                                 f"(e.g. [1, 99]; [0, 100] is min-max), got {p!r}")
            object.__setattr__(self, "percentiles", (float(p[0]), float(p[1])))
        else:
            raise ValueError(f"gain 'mode' must be 'fixed' or 'auto', got {self.mode!r}")

    def range_of(self, frame: np.ndarray) -> tuple[float, float]:
        """(lo, hi) counts for this frame (hi > lo; a flat frame gets hi = lo + 1)."""
        if self.mode == "fixed":
            return self.counts
        flat = frame.ravel()
        if self.percentiles == (0.0, 100.0):
            lo, hi = float(flat.min()), float(flat.max())
        else:
            # inverted_cdf percentiles from the counts' histogram (exact for integers; ~10x np.percentile)
            hist = np.bincount(flat, minlength=1) if flat.dtype.kind == "u" else None
            if hist is None:
                lo, hi = (float(v) for v in np.percentile(flat, self.percentiles, method="inverted_cdf"))
            else:
                cum = np.cumsum(hist)
                n = int(flat.size)
                lo, hi = (float(np.searchsorted(cum, max(1, math.ceil(n * q / 100)))) for q in self.percentiles)
        return (lo, hi if hi > lo else lo + 1.0)

    def to_grey(self, frame: np.ndarray) -> np.ndarray:
        """The frame's grey levels, (h, w) uint8: the formula above in float64, rounded half to even."""
        lo, hi = self.range_of(frame)
        # A 65536-entry table (or 256 for 8-bit frames) and one np.take: exact in float64 and faster than the
        # float arithmetic per pixel (cv2.addWeighted rounds in float32: 1.5 % of a real frame off by one level).
        return _gain_table(lo, hi, 65536 if frame.dtype == np.uint16 else 256).take(frame)

    def describe(self) -> str:
        if self.mode == "fixed":
            return f"fixed gain {self.counts[0]:g}-{self.counts[1]:g} counts -> 0-255"
        lo, hi = self.percentiles
        return f"automatic gain per frame, {lo:g}th-{hi:g}th percentile of the counts -> 0-255"


@functools.lru_cache(maxsize=8)
def _gain_table(lo: float, hi: float, levels: int) -> np.ndarray:
    c = np.arange(levels, dtype=np.float64)
    table = np.clip(np.rint((c - lo) * 255.0 / (hi - lo)), 0, 255).astype(np.uint8)
    table.flags.writeable = False
    return table


# ------------------------------------------------------------------------ the input

@dataclass(frozen=True)
class IrInput:
    """What a stimulus set's IR frames are and how they become Eq. 2.5's grey levels.

    Attributes
    ----------
    bits : {8, 16}
        8: grey (or grey-as-BGR) frames used as they are (unless ``gain``); 16: raw counts, ``gain`` required.
    gain : IrGain or None
    planck : Planck or None
    linear : LinearCelsius or None
        At most one of ``planck`` and ``linear``; either makes the input radiometric.
    """

    bits: int = 8
    gain: IrGain | None = None
    planck: Planck | None = None
    linear: LinearCelsius | None = None

    def __post_init__(self) -> None:
        if self.bits not in (8, 16) or isinstance(self.bits, bool):
            raise ValueError(f"'bits' must be 8 or 16, got {self.bits!r}")
        if self.bits == 16 and self.gain is None:
            raise ValueError("16-bit IR needs a 'gain': {'mode': 'fixed', 'counts': [lo, hi]} or "
                             "{'mode': 'auto', 'percentiles': [1, 99]}")
        if self.planck is not None and self.linear is not None:
            raise ValueError("give either 'planck' or 'linear' for counts -> degrees C, not both")

    @property
    def radiometric(self) -> bool:
        return self.planck is not None or self.linear is not None

    # -- manifest form ---------------------------------------------------------------------
    @classmethod
    def from_dict(cls, data: object, *, source: str = "ir_input") -> "IrInput":
        """From the manifest's ``"ir_input"`` object.

        Raises
        ------
        ValueError
            ``"<source>: field 'ir_input...' ..."``, naming the field, what was expected and what came.
        """
        if not isinstance(data, dict):
            raise ValueError(f"{source}: field 'ir_input' must be an object (bits, gain, planck or linear), "
                             f"got {data!r:.80}")
        unknown = sorted(set(data) - {"bits", "gain", "planck", "linear"})
        if unknown:
            raise ValueError(f"{source}: field 'ir_input' has unknown keys {unknown}; "
                             f"expected some of ['bits', 'gain', 'planck', 'linear']")
        try:
            gain = data.get("gain")
            if gain is not None:
                if not isinstance(gain, dict):
                    raise ValueError(f"'gain' must be an object, got {gain!r:.60}")
                gain = IrGain(mode=gain.get("mode"), counts=_tuple(gain.get("counts")),
                              percentiles=_tuple(gain.get("percentiles", (1.0, 99.0))))
            planck = data.get("planck")
            if planck is not None:
                if not isinstance(planck, dict) or set(planck) != {"R1", "B", "F", "O", "R2"}:
                    raise ValueError(f"'planck' must be an object with R1, B, F, O, R2, got {planck!r:.80}")
                planck = Planck(**planck)
            linear = data.get("linear")
            if linear is not None:
                if not isinstance(linear, dict) or set(linear) != {"counts", "celsius"}:
                    raise ValueError(f"'linear' must be an object with 'counts' and 'celsius' lists, got {linear!r:.80}")
                if not all(isinstance(v, list) for v in linear.values()):
                    raise ValueError(f"'linear' counts and celsius must be lists of numbers, got {linear!r:.80}")
                linear = LinearCelsius(tuple(linear["counts"]), tuple(linear["celsius"]))
            return cls(bits=data.get("bits", 8), gain=gain, planck=planck, linear=linear)
        except (ValueError, TypeError) as exc:
            raise ValueError(f"{source}: field 'ir_input' {exc}") from None

    def to_dict(self) -> dict:
        out: dict = {"bits": self.bits}
        if self.gain is not None:
            out["gain"] = ({"mode": "fixed", "counts": list(self.gain.counts)} if self.gain.mode == "fixed"
                           else {"mode": "auto", "percentiles": list(self.gain.percentiles)})
        if self.planck is not None:
            out["planck"] = {k: getattr(self.planck, k) for k in ("R1", "B", "F", "O", "R2")}
        if self.linear is not None:
            out["linear"] = {"counts": list(self.linear.counts), "celsius": list(self.linear.celsius)}
        return out

    def describe(self) -> str:
        """One line: bits, gain, and which counts -> degrees C mapping is used."""
        parts = [f"{self.bits}-bit IR"]
        parts.append(self.gain.describe() if self.gain else "grey levels used as recorded")
        if self.planck is not None:
            parts.append("degrees C by " + self.planck.describe())
        elif self.linear is not None:
            parts.append("degrees C by " + self.linear.describe())
        return ", ".join(parts)

    # -- frames ------------------------------------------------------------------------------
    def to_grey(self, frame: np.ndarray, *, name: str = "ir", size: tuple[int, int] | None = None) -> np.ndarray:
        """The frame as (h, w) uint8 grey (Eq. 2.5's I).

        Parameters
        ----------
        frame : ndarray, (h, w) uint16 counts, or (h, w) / (h, w, 3) uint8
        size : tuple of int, optional
            Expected (width, height).

        Raises
        ------
        ValueError
            On another dtype or size, or a 16-bit frame where 8 bits were declared (and the reverse).
        """
        from stimuli.fusion import as_grey

        if not isinstance(frame, np.ndarray):
            raise ValueError(f"{name} must be a numpy array, got {type(frame).__name__}")
        if size is not None and (frame.shape[1], frame.shape[0]) != tuple(size):
            raise ValueError(f"{name} is {frame.shape[1]}x{frame.shape[0]}, expected {size[0]}x{size[1]} "
                             f"(the calibrated image size)")
        if frame.dtype == np.uint16:
            if self.bits != 16:
                raise ValueError(f"{name} is 16-bit but the set's ir_input says {self.bits} bits; set 'bits': 16 "
                                 f"and a 'gain'")
            if frame.ndim != 2:
                raise ValueError(f"{name}: 16-bit IR must be one channel (h, w), got shape {frame.shape}")
            return self.gain.to_grey(frame)
        if self.bits == 16:
            raise ValueError(f"{name} is {frame.dtype} but the set's ir_input says 16 bits; give the raw 16-bit "
                             f"frames or set 'bits': 8")
        grey = as_grey(frame, name)
        return grey if self.gain is None else self.gain.to_grey(grey)

    def celsius(self, counts: np.ndarray | float) -> np.ndarray:
        """Degrees C of raw counts (radiometric inputs only)."""
        if self.planck is not None:
            return self.planck.celsius(counts)
        if self.linear is not None:
            return self.linear.celsius_of(counts)
        raise ValueError("this IR input is not radiometric: add 'planck' or 'linear' to the set's ir_input")

    def counts_of(self, celsius: float) -> float:
        if self.planck is not None:
            return self.planck.counts(celsius)
        if self.linear is not None:
            return self.linear.counts_of(celsius)
        raise ValueError("this IR input is not radiometric: add 'planck' or 'linear' to the set's ir_input")

    def grey_threshold(self, celsius: float, frame: np.ndarray) -> int:
        """The grey level t (hot: ``I > t``) of a temperature under this frame's gain.

        ``t = floor((c0 - lo) 255 / (hi - lo))`` clipped to 0-255, with c0 the counts of ``celsius``:
        a pixel is painted when its temperature is above ``celsius``, to within one grey level
        (the rounding of the gain). Colder than the frame's lo: t = 0; warmer than hi: 255 (nothing).
        """
        c0 = self.counts_of(celsius)
        if not math.isfinite(c0):
            return 255
        if self.gain is None:
            lo, hi = 0.0, 255.0
        else:
            raw = frame if frame.dtype == np.uint16 else np.asarray(frame)
            lo, hi = self.gain.range_of(raw if raw.ndim == 2 else cv2.cvtColor(raw, cv2.COLOR_BGR2GRAY))
        g0 = (c0 - lo) * 255.0 / (hi - lo)
        return int(min(255, max(0, math.floor(g0))))


    def temperature_grey(self, grey: np.ndarray, frame: np.ndarray, celsius: float) -> tuple[np.ndarray, int]:
        """(grey', t) such that ``grey' > t`` is exactly the pixels whose temperature exceeds ``celsius``.

        t is :meth:`grey_threshold` (at most 254); pixels warmer than ``celsius`` are raised to at least
        t + 1, the others lowered to at most t (each moves only if the gain's rounding or clipping put it on
        the wrong side: a pixel the gain clipped to 255 is hot only if its counts say so).

        Parameters
        ----------
        grey : ndarray, (h, w) uint8
            :meth:`to_grey` of ``frame``.
        frame : ndarray, (h, w)
            The raw frame (counts).
        """
        t = min(254, self.grey_threshold(celsius, frame))
        c0 = self.counts_of(celsius)
        raw = frame if frame.ndim == 2 else cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
        hot = raw > c0 if math.isfinite(c0) else np.zeros(raw.shape, bool)
        out = np.where(hot, np.maximum(grey, t + 1), np.minimum(grey, t)).astype(np.uint8)
        return out, t


def _tuple(v):
    return tuple(v) if isinstance(v, list) else v


# ----------------------------------------------------------------------- palette IR

def palette_fraction(frame: np.ndarray) -> float:
    """Fraction of pixels whose B, G, R differ by more than :data:`PALETTE_SPREAD` (0 for one channel)."""
    if frame.ndim != 3 or frame.shape[2] < 3:
        return 0.0
    b, g, r = (frame[:, :, i] for i in range(3))
    spread = cv2.subtract(cv2.max(cv2.max(b, g), r), cv2.min(cv2.min(b, g), r))
    return float(cv2.countNonZero(cv2.compare(spread, PALETTE_SPREAD, cv2.CMP_GT))) / float(spread.size)


def palette_problem(frame: np.ndarray, path: str | Path) -> str | None:
    """A one-line refusal if ``frame`` (of the IR stream ``path``) is palette-coloured, else None."""
    frac = palette_fraction(frame)
    if frac > PALETTE_FRACTION:
        return (f"{path}: the IR frames are colour (a palette rendering: {100 * frac:.0f} % of the pixels are "
                f"coloured) but IR must be grey, its level ordered by temperature; {_EXPORT_HINT}")
    return None


# ------------------------------------------------------------------ reading frames

@dataclass(frozen=True)
class IrSourceInfo:
    """What an IR source holds.

    Attributes
    ----------
    frames : int
        Frame count (a folder's file count; a video's container count).
    fps : float
        The container's frame rate; 0 for a folder (the manifest's ``fps`` applies).
    size : tuple of int
        (width, height) of the first frame, pixels.
    bits : {8, 16}
    folder : bool
    """

    frames: int
    fps: float
    size: tuple[int, int]
    bits: int
    folder: bool


def read_frame_file(path: Path) -> np.ndarray:
    """One IR frame file: (h, w) uint16 or uint8, or (h, w, 3) uint8 BGR (a colour file)."""
    from wisar_common.inputs import opencv_path

    img = cv2.imread(opencv_path(path, what="IR frame"), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise InputError(f"{path}: OpenCV cannot read this image; save the frame as PNG or TIFF")
    if img.ndim == 3 and img.shape[2] == 4:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2BGR)
    if img.dtype not in (np.uint8, np.uint16):
        raise InputError(f"{path}: frame is {img.dtype}; IR frames must be 8- or 16-bit integers")
    if img.dtype == np.uint16 and img.ndim == 3:
        raise InputError(f"{path}: a 16-bit colour image; 16-bit IR frames must be single-channel grey counts")
    return img


def _png_header(path: Path) -> tuple[int, int, int, int] | None:
    """(width, height, bit depth, colour type) from a PNG's IHDR chunk, None if not a PNG."""
    with open(path, "rb") as fh:
        head = fh.read(26)
    if len(head) < 26 or head[:8] != b"\x89PNG\r\n\x1a\n" or head[12:16] != b"IHDR":
        return None
    return (int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big"), head[24], head[25])


def check_frame_folder(folder: str | Path) -> list[Path]:
    """:func:`frame_files`, and every frame has the first one's size and bit depth (before any is used).

    PNG frames are checked from their headers (fast); TIFF frames are decoded.

    Raises
    ------
    InputError
        One line naming the folder or the first odd frame and the fix.
    """
    files = frame_files(folder)
    ref = None
    for p in files:
        head = _png_header(p) if p.suffix.lower() == ".png" else None
        if head is not None:
            sig = (head[0], head[1], 16 if head[2] == 16 else 8, "grey" if head[3] in (0, 4) else "colour")
        else:
            img = read_frame_file(p)
            sig = (img.shape[1], img.shape[0], 16 if img.dtype == np.uint16 else 8, "colour" if img.ndim == 3 else "grey")
        if ref is None:
            ref, first = sig, p
        elif sig != ref:
            raise InputError(f"{p}: frame is {sig[0]}x{sig[1]} {sig[2]}-bit {sig[3]} but {first.name} is "
                             f"{ref[0]}x{ref[1]} {ref[2]}-bit {ref[3]}; every frame of the folder must have one size "
                             f"and bit depth (re-export the sequence)")
    return files


def _is_16bit_video(cap: cv2.VideoCapture) -> bool:
    code = int(cap.get(cv2.CAP_PROP_CODEC_PIXEL_FORMAT))
    raw = code.to_bytes(4, "little", signed=False) if code >= 0 else b""
    return raw[:2] == b"Y1" and raw[3:4] == b"\x10"  # FFmpeg's gray16 (little- or big-endian)


def ir_source_info(path: str | Path) -> IrSourceInfo:
    """Frames, fps, size and bit depth of an IR source (a folder of frames, or a video file)."""
    path = Path(path)
    if is_sequence(path):
        files = frame_files(path)
        first = read_frame_file(files[0])
        return IrSourceInfo(frames=len(files), fps=0.0, size=(first.shape[1], first.shape[0]),
                            bits=16 if first.dtype == np.uint16 else 8, folder=True)
    if not path.is_file():
        raise InputError(f"{path}: IR video or frame folder not found")
    from wisar_common.inputs import opencv_path

    cap = cv2.VideoCapture(opencv_path(path, what="IR video"))
    try:
        if not cap.isOpened():
            raise InputError(f"{path}: OpenCV cannot open this video; convert it to .mkv (FFV1) or .mp4")
        return IrSourceInfo(frames=int(cap.get(cv2.CAP_PROP_FRAME_COUNT)), fps=float(cap.get(cv2.CAP_PROP_FPS)),
                            size=(int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))),
                            bits=16 if _is_16bit_video(cap) else 8, folder=False)
    finally:
        cap.release()


def iter_ir_frames(path: str | Path, *, start: int = 0) -> Iterator[np.ndarray]:
    """Yield the raw IR frames of a folder or video, as the camera gave them.

    16-bit sources (a folder of 16-bit PNG/TIFF, or a gray16 video) yield
    (h, w) uint16; 8-bit ones (h, w) uint8 or (h, w, 3) BGR uint8 as decoded.
    A folder's frames must all have the first frame's size and type.

    Raises
    ------
    InputError
        Naming the file: unreadable, or another size or bit depth than the first frame.
    """
    path = Path(path)
    if is_sequence(path):
        files = frame_files(path)
        ref: tuple | None = None
        for p in files[start:]:
            img = read_frame_file(p)
            sig = (img.shape, img.dtype)
            if ref is None:
                ref = sig
                first = p
            elif sig != ref:
                raise InputError(f"{p}: frame is {img.shape[1]}x{img.shape[0]} {img.dtype}{' colour' if img.ndim == 3 else ''} "
                                 f"but {first.name} is {ref[0][1]}x{ref[0][0]} {ref[1]}; every frame of the folder "
                                 f"must have one size and bit depth (re-export the sequence)")
            yield img
        return
    if not path.is_file():
        raise InputError(f"{path}: IR video or frame folder not found")
    from wisar_common.inputs import opencv_path

    cap = cv2.VideoCapture(opencv_path(path, what="IR video"))
    if cap.isOpened() and _is_16bit_video(cap):
        cap.release()
        cap = cv2.VideoCapture(str(path), cv2.CAP_FFMPEG, [cv2.CAP_PROP_CONVERT_RGB, 0])
    try:
        if not cap.isOpened():
            raise InputError(f"{path}: OpenCV cannot open this video; convert it to .mkv (FFV1) or .mp4")
        if start:
            cap.set(cv2.CAP_PROP_POS_FRAMES, start)
        while True:
            ok, frame = cap.read()
            if not ok:
                return
            if frame.dtype == np.uint16 and frame.ndim == 3 and frame.shape[2] == 1:
                frame = frame[:, :, 0]
            yield frame
    finally:
        cap.release()
