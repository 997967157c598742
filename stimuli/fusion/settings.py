"""The combined display's settings (thesis 2.3.2, 2.4): the threshold options, :class:`Flicker`,
:class:`FusionSettings` and the thesis' values :data:`THESIS_FUSION`, defined once here.

Every other default of the overlay (``fuse``, ``heat_overlay``, ``FramePipeline``, ``wisar fuse``,
``wisar run``) is read from :data:`THESIS_FUSION`. This module uses the standard library only, so
that the command line can name the thesis values in its help texts without loading numpy or
OpenCV (``wisar --help``); numpy scalars pass the checks as :mod:`numbers` types.

Thresholds
----------
``threshold`` (t of Eq. 2.5, strict: a pixel is hot when ``I > t``) is one of:

- an int 0-255, the fixed grey level (the thesis uses 150 on its 8-bit IR);
- ``"otsu"``: Otsu's threshold of the frame's grey-level histogram
  (``cv2.THRESH_OTSU``);
- ``"pNN"`` such as ``"p99"`` or ``"p99.5"``: the NN-th percentile grey level
  g of the frame, numpy's ``inverted_cdf`` definition (the lowest level with
  at least NN % of the pixels at or below it), so that at most 100 - NN % of
  the pixels are hot. **Tie rule for saturated pixels:** when g is 255 (the
  camera's gain clipped more than 100 - NN % of the pixels to white), t is
  254, so the saturated pixels are hot (a strict ``I > 255`` would hide the
  hottest target of the frame). This is the only case where more than
  100 - NN % of the pixels are painted: exactly the pixels at 255.
- ``"scene"``, ``"scene:K"`` or ``"scene:K:N"``: relative to the scene around each pixel (the rule
  for auto-gained and real footage): a pixel is hot when ``I > B + K * max(s, s_local)`` and
  ``I > m + K/2 * s_warm``, with B the local background (a median over a window of 80 x 20 IR
  pixels, wider than a person, so that a wall, a roof, a skyline or a warm strip of building is
  background and a compact warm body stands out), s the frame's robust standard deviation
  ``1.4826 * max(MAD, 1)`` (MAD, the median absolute deviation from the median m, at least one grey
  level so a flat frame does not paint its noise), s_local the background's own texture there,
  and ``m + K/2 * s_warm`` the frame-wide ``global`` rule at half its K (a hot pixel is warm for the
  frame as well; s_warm as in ``global``). K defaults to :data:`SCENE_K` = 4 (measured on the real
  recordings and stills, ``docs/fusion.md``). With N > 1 frames, m, s and s_warm are the medians of
  the last N frames' values (a :class:`~stimuli.fusion.FramePipeline` keeps them; call its
  ``reset`` at the start of each video); the background B is the frame's own, so a change of the
  camera's gain moves a pixel and its background together. Computed at reduced resolution
  (:func:`stimuli.fusion.equations.local_hot_grey`); the threshold is per pixel, and the single
  grey level t the overlay code works with is one less than the coolest painted pixel (nothing
  cooler is painted). At most 254 (the tie rule). ``"local"`` and ``"local:K"`` (the name of
  this rule before issue 25 made it ``scene``) are read as ``"scene:K:1"``.
- ``"global"``, ``"global:K"`` or ``"global:K:N"``: one grey level for the whole frame (the
  ``scene`` rule before issue 25), ``t = floor(m + K * s_warm)`` with m the median grey level and
  s_warm the background's spread on its warm side: the larger of ``1.4826 * max(MAD, 1)`` and
  ``(Q90 - m) / 1.2816`` (a skewed background's warm tail); all from the frame's 256-bin
  histogram (the lower median and percentile, ``inverted_cdf``). K defaults to
  :data:`GLOBAL_K` = 4 (the baboons of ../shared/real/stills/flirpy, ``docs/fusion.md``); with N > 1
  frames, m and s_warm are the medians of the last N frames' values. Good on a fixed-gain or
  featureless background; on auto-gained real recordings, whose walls and skylines are as warm
  as the people, it paints the walls and misses the people (``docs/fusion.md``). t is at most
  254 (the tie rule above).
- ``"NNC"`` such as ``"30C"`` or ``"36.5C"``: a temperature in degrees
  Celsius, for radiometric IR input only (``stimuli.ir_input``): a pixel is
  hot when its temperature exceeds it (resolved per frame to the grey level
  of that temperature under the frame's gain, within one grey level).

This module parses and checks them; :mod:`stimuli.fusion.equations` resolves
them to a grey level per frame.
"""

from __future__ import annotations

import math
import numbers
import re
from dataclasses import dataclass, fields, replace as _dc_replace
from typing import Union

#: A threshold option: a grey level 0-255, ``"otsu"``, ``"pNN"``, ``"scene:K:N"``, ``"global:K:N"`` or ``"NNC"``.
ThresholdSpec = Union[int, str]

_PERCENTILE_RE = re.compile(r"^p(\d+(?:\.\d+)?)$")
_SCENE_RE = re.compile(r"^scene(?::(\d+(?:\.\d+)?))?(?::(\d+))?$")
_LOCAL_RE = re.compile(r"^local(?::(\d+(?:\.\d+)?))?$")
_GLOBAL_RE = re.compile(r"^global(?::(\d+(?:\.\d+)?))?(?::(\d+))?$")
_CELSIUS_RE = re.compile(r"^(-?\d+(?:\.\d+)?)\s*(?:c|degc|°c)$")
#: Default K of the scene-relative threshold (local background + K spreads), from the real recordings of
#: ../shared/real/video (docs/fusion.md): K = 4 paints every person annotated there (35-2244 pixels each);
#: K = 5 keeps 14 pixels of the walking person of TNO Duine frame 10, K = 6 none, and 1-7 of each of the
#: pier's people on M3SVD 0113_1714.
SCENE_K = 4.0
#: Default K of the frame-wide threshold (median + K warm-side spreads), from the real frames of
#: ../shared/real/stills/flirpy (docs/fusion.md): K = 4 paints 5 of the 7 baboons of the aerial frame and
#: 0.05 % of it; K = 3 paints 1.15 % (ground texture), K = 5 fewer baboons.
GLOBAL_K = 4.0
#: Longest temporal window of the scene-relative threshold, frames.
SCENE_MAX_WINDOW = 600


def _is_number(value: object) -> bool:
    """A real number that is not a bool (numpy's integer and floating scalars count, numpy's bool does not)."""
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


# ---------------------------------------------------------------- thresholds

def parse_threshold(value: object) -> ThresholdSpec:
    """Check a threshold option and return it in canonical form.

    Parameters
    ----------
    value : int or str
        A grey level 0-255 (an int, or a string of digits such as ``"150"``),
        ``"otsu"``, ``"pNN"`` with 0 <= NN <= 100 (``"p99"``, ``"p99.5"``),
        ``"scene"`` / ``"scene:K"`` / ``"scene:K:N"`` (K > 0 spreads above the pixel's local
        background, the frame-wide part over N >= 1 frames; ``"local[:K]"`` is read as
        ``"scene:K:1"``), ``"global"`` / ``"global:K"`` / ``"global:K:N"`` (K > 0 warm-side spreads
        above the frame's median, over N >= 1 frames), or a temperature ``"NNC"`` (degrees
        Celsius, e.g. ``"30C"``; radiometric input only).

    Returns
    -------
    int or str
        The grey level as an int, or the lower-case adaptive option
        (``"scene:4:1"``, ``"global:4:15"``, ``"30C"``: K, N and the temperature spelled out).

    Raises
    ------
    ValueError
        Naming what came and what was expected.
    """
    expected = ("a grey level 0-255 (e.g. 150), 'otsu', a percentile 'pNN' (e.g. 'p99'), "
                "'scene[:K[:N]]' (e.g. 'scene:4:15'), 'global[:K[:N]]' (e.g. 'global:4') or a temperature "
                "'NNC' (e.g. '30C')")
    if isinstance(value, bool):
        raise ValueError(f"threshold must be {expected}, got {value!r}")
    if isinstance(value, numbers.Integral):  # int and numpy's integers (not numpy's bool: it falls through)
        if not 0 <= int(value) <= 255:
            raise ValueError(f"threshold must be {expected}, got {value!r} (outside 0-255)")
        return int(value)
    if isinstance(value, str):
        text = value.strip().lower()
        if text.isdigit():
            return parse_threshold(int(text))
        if text == "otsu":
            return "otsu"
        m = _PERCENTILE_RE.match(text)
        if m and 0 <= float(m.group(1)) <= 100:
            return "p" + m.group(1)
        for pattern, name, default_k in ((_SCENE_RE, "scene", SCENE_K), (_GLOBAL_RE, "global", GLOBAL_K),
                                         (_LOCAL_RE, "scene", SCENE_K)):
            m = pattern.match(text)
            if m:
                k = float(m.group(1)) if m.group(1) else default_k
                n = int(m.group(2)) if m.lastindex and m.lastindex >= 2 and m.group(2) else 1
                if k > 0 and 1 <= n <= SCENE_MAX_WINDOW:
                    return f"{name}:{k:g}:{n}"
                raise ValueError(f"threshold must be {expected}, got {value!r} (K must be > 0 and N "
                                 f"1-{SCENE_MAX_WINDOW})")
        m = _CELSIUS_RE.match(text)
        if m and -273.15 < float(m.group(1)) < 2000:
            return f"{float(m.group(1)):g}C"
    raise ValueError(f"threshold must be {expected}, got {value!r}")


def _relative_parameters(threshold: ThresholdSpec, name: str) -> tuple[float, int] | None:
    spec = parse_threshold(threshold)
    if isinstance(spec, str) and spec.startswith(name + ":"):
        _, k, n = spec.split(":")
        return float(k), int(n)
    return None


def scene_parameters(threshold: ThresholdSpec) -> tuple[float, int] | None:
    """(K, N) of a scene-relative (local-contrast) threshold, None for another kind."""
    return _relative_parameters(threshold, "scene")


def global_parameters(threshold: ThresholdSpec) -> tuple[float, int] | None:
    """(K, N) of a frame-wide ``global`` threshold, None for another kind."""
    return _relative_parameters(threshold, "global")


def celsius_threshold(threshold: ThresholdSpec) -> float | None:
    """The temperature (degrees Celsius) of a temperature threshold, None for another kind."""
    spec = parse_threshold(threshold)
    if isinstance(spec, str) and spec.endswith("C"):
        return float(spec[:-1])
    return None


# ------------------------------------------------------------ opacity, hue

def _check_hue(hue_deg: object) -> float:
    if not _is_number(hue_deg) or not math.isfinite(float(hue_deg)) or not 0.0 <= float(hue_deg) <= 360.0:
        raise ValueError(f"hue_deg must be a number of degrees in 0-360 (300 is magenta), got {hue_deg!r}")
    return float(hue_deg)


def _check_alpha(alpha: object) -> float:
    if not _is_number(alpha) or not math.isfinite(float(alpha)) or not 0.0 <= float(alpha) <= 1.0:
        raise ValueError(f"alpha (overlay opacity) must be a number in 0-1 (0.5 is 50 %), got {alpha!r}")
    return float(alpha)


# ------------------------------------------------------------------- flicker

#: The longest on or off phase of a flicker, seconds: an hour is longer than any study video.
MAX_FLICKER_S = 3600.0


@dataclass(frozen=True)
class Flicker:
    """Turning the overlay on and off at a user-set rate (2.3.2).

    The overlay is shown for ``on_s`` seconds, then the plain visible frame
    for ``off_s`` seconds, and so on. Phase convention: time ``t_s`` = 0 (the
    video's first frame) starts an *on* phase; the overlay is shown for
    ``k P <= t_s - phase_s < k P + on_s`` with period ``P = on_s + off_s``.
    A frame falling exactly on a boundary belongs to the phase that starts
    there (within 1e-9 s, so frame times ``n / fps`` are not split by
    rounding).

    Attributes
    ----------
    on_s : float
        Seconds with the overlay, > 0.
    off_s : float
        Seconds without, >= 0 (0: always on).
    phase_s : float
        Shift of the pattern: the first on phase starts at ``phase_s``.
    """

    on_s: float
    off_s: float
    phase_s: float = 0.0

    def __post_init__(self) -> None:
        for name, lo in (("on_s", 0.0), ("off_s", 0.0)):
            v = getattr(self, name)
            if (not _is_number(v) or not math.isfinite(float(v)) or float(v) < lo or (name == "on_s" and float(v) <= 0)
                    or float(v) > MAX_FLICKER_S):
                need = "> 0" if name == "on_s" else ">= 0"
                raise ValueError(f"Flicker.{name} must be a number of seconds up to {MAX_FLICKER_S:g} (an hour, longer "
                                 f"than any video) and {need}, got {v!r}")
        if not isinstance(self.phase_s, numbers.Real) or not math.isfinite(self.phase_s):
            raise ValueError(f"Flicker.phase_s must be a finite number of seconds, got {self.phase_s!r}")

    @classmethod
    def parse(cls, text: str) -> "Flicker":
        """From ``"ON_S,OFF_S"`` (e.g. ``"0.5,0.25"``)."""
        parts = str(text).split(",")
        try:
            if len(parts) != 2:
                raise ValueError
            on_s, off_s = float(parts[0]), float(parts[1])
        except ValueError:
            raise ValueError(f"flicker must be ON_S,OFF_S in seconds (e.g. 0.5,0.5), got {text!r}") from None
        return cls(on_s, off_s)

    @property
    def period_s(self) -> float:
        return float(self.on_s) + float(self.off_s)

    def shows_overlay(self, t_s: float) -> bool:
        """True when the frame shown at ``t_s`` seconds carries the overlay."""
        if self.off_s == 0:
            return True
        eps = 1e-9
        x = float(t_s) - float(self.phase_s)
        k = math.floor((x + eps) / self.period_s)
        return x - k * self.period_s + eps < self.on_s

    def frame_shows_overlay(self, frame: int, fps: float) -> bool:
        """:meth:`shows_overlay` of frame number ``frame`` (0-based) at ``fps``."""
        return self.shows_overlay(frame / float(fps))


# ------------------------------------------------------------ the settings

@dataclass(frozen=True)
class FusionSettings:
    """The combined display's parameters: Eq. 2.5/2.6 and flicker (thesis 2.3.2, 2.4).

    The defaults are the thesis' values (:data:`THESIS_FUSION`), written here
    and nowhere else: threshold 150 on 8-bit IR, opacity 50 %, hue 300 degrees
    (magenta), flicker 0.5 s on and 0.5 s off. A stimulus set carries its own
    (``manifest.json`` ``"fusion"``, format ``wisar-stimuli/2``); ``wisar run``
    and ``wisar fuse`` use them unless an option overrides them.

    Attributes
    ----------
    threshold : int or str
        t of Eq. 2.5, any form :func:`parse_threshold` accepts (stored canonical).
    alpha : float
        Overlay opacity, 0-1.
    hue_deg : float
        Overlay hue, degrees 0-360.
    flicker_on_s, flicker_off_s : float
        Overlay on / off durations, seconds (``flicker_off_s`` 0: always on).
    """

    threshold: ThresholdSpec = 150
    alpha: float = 0.5
    hue_deg: float = 300.0
    flicker_on_s: float = 0.5
    flicker_off_s: float = 0.5

    def __post_init__(self) -> None:
        object.__setattr__(self, "threshold", parse_threshold(self.threshold))
        object.__setattr__(self, "alpha", _check_alpha(self.alpha))
        object.__setattr__(self, "hue_deg", _check_hue(self.hue_deg))
        f = Flicker(self.flicker_on_s, self.flicker_off_s)  # validates both
        object.__setattr__(self, "flicker_on_s", float(f.on_s))
        object.__setattr__(self, "flicker_off_s", float(f.off_s))

    @property
    def flicker(self) -> "Flicker":
        return Flicker(self.flicker_on_s, self.flicker_off_s)

    def replace(self, **changes) -> "FusionSettings":
        """A copy with some fields changed (None values are ignored)."""
        return _dc_replace(self, **{k: v for k, v in changes.items() if v is not None})

    def to_dict(self) -> dict:
        """The manifest / session.json form: ``{"threshold", "alpha", "hue_deg", "flicker_on_s", "flicker_off_s"}``."""
        return {f.name: getattr(self, f.name) for f in fields(self)}

    def describe(self) -> str:
        """One line for reports: ``threshold 150, alpha 0.5, hue 300 deg, flicker 0.5 s on / 0.5 s off``."""
        flick = "always on" if self.flicker_off_s == 0 else f"{self.flicker_on_s:g} s on / {self.flicker_off_s:g} s off"
        return f"threshold {self.threshold}, alpha {self.alpha:g}, hue {self.hue_deg:g} deg, flicker {flick}"

    @classmethod
    def from_dict(cls, data: object, *, source: str = "fusion") -> "FusionSettings":
        """From the manifest's ``"fusion"`` object; missing fields take the thesis values.

        Raises
        ------
        ValueError
            ``"<source>: field 'fusion.<name>' ..."``: naming the field, what was expected and what came.
        """
        if not isinstance(data, dict):
            raise ValueError(f"{source}: field 'fusion' must be an object with threshold, alpha, hue_deg, "
                             f"flicker_on_s, flicker_off_s, got {data!r:.80}")
        names = [f.name for f in fields(cls)]
        unknown = sorted(set(data) - set(names))
        if unknown:
            raise ValueError(f"{source}: field 'fusion' has unknown keys {unknown}; expected some of {names}")
        kwargs = {}
        for name in names:
            if name in data:
                try:
                    _dc_replace(THESIS_FUSION, **{name: data[name]})
                except ValueError as exc:
                    raise ValueError(f"{source}: field 'fusion.{name}' {exc}") from None
                kwargs[name] = data[name]
        return cls(**kwargs)


#: The thesis' combined display: threshold 150, alpha 0.5, hue 300, flicker 0.5 s / 0.5 s.
THESIS_FUSION = FusionSettings()
