"""What the live display shows and how keys change it: :class:`LiveSettings`, :func:`apply_key`,
:func:`compose`, the status line and the help text. Pure numpy / OpenCV; the window
(:mod:`study.live_window`) only draws what these give it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import cv2
import numpy as np

from stimuli.fusion.settings import Flicker, ThresholdSpec, parse_threshold, scene_parameters

#: The display modes, in the order of the number keys 1-5.
MODES = ("combined", "side_by_side", "checkerboard", "visible", "ir")
MODE_NAMES = {"combined": "combined", "side_by_side": "side by side", "checkerboard": "checkerboard",
              "visible": "visible only", "ir": "IR only"}
THRESHOLD_STEP = 5
#: Up / Down under the per-pixel scene rule: its K (spreads above the local background) +/- this much, the
#: rule kept (a grey level stepped from the coolest painted pixel would be a fixed threshold on
#: auto-gained IR, painting walls and sky); at least SCENE_K_STEP.
SCENE_K_STEP = 0.5
ALPHA_STEP = 0.05
HUE_STEP_DEG = 15.0
FLICKER_FACTOR = 1.25
LAG_STEP_S = 0.010

HELP = (
    ("1-5", "combined (heat overlay) / side by side / checkerboard / visible only / IR only"),
    ("m", "next display mode"),
    ("Up / Down", f"threshold +/- {THRESHOLD_STEP} grey levels (scene: its K +/- {SCENE_K_STEP:g})"),
    ("a", "threshold back to the option's (e.g. scene)"),
    ("Right / Left", f"opacity +/- {ALPHA_STEP:g}"),
    (". / ,", f"hue +/- {HUE_STEP_DEG:g} degrees"),
    ("f", "flicker on / off"),
    ("= / -", f"flicker faster / slower (x{FLICKER_FACTOR:g})"),
    ("] / [", f"IR lag +/- {LAG_STEP_S * 1000:g} ms (leaves the live estimate)"),
    ("l", "IR lag: the live estimate again"),
    ("r", "on-the-fly registration on / off (with --refine)"),
    ("F11 or F", "fullscreen on / off"),
    ("h or ?", "this help"),
    ("q or Esc", "quit"),
)


@dataclass(frozen=True)
class LiveSettings:
    """Everything the viewer can change while watching; every field is also an option of ``wisar live``.

    Attributes
    ----------
    mode : str
        One of :data:`MODES`.
    threshold : int or str
        As ``wisar fuse --threshold`` (a grey level, otsu, pNN, scene[:K[:N]], NNC).
    option_threshold : int or str
        The threshold the command started with (``a`` returns to it).
    alpha, hue_deg : float
        Overlay opacity 0-1 and hue in degrees (Eq. 2.5/2.6).
    flicker_on_s, flicker_off_s : float
        The overlay's flicker, seconds (``flicker_off_s`` 0: always on).
    flicker_enabled : bool
    lag_s : float
        The IR lag used for pairing, seconds.
    lag_auto : bool
        True: ``lag_s`` follows the live estimate.
    refine : bool
        Whether the on-the-fly correction is applied (needs ``--refine``).
    squares : int
        Checkerboard squares across the width.
    help : bool
        The help overlay is shown.
    fullscreen : bool
    """

    mode: str = "combined"
    threshold: ThresholdSpec = 150
    option_threshold: ThresholdSpec = 150
    alpha: float = 0.5
    hue_deg: float = 300.0
    flicker_on_s: float = 0.5
    flicker_off_s: float = 0.5
    flicker_enabled: bool = True
    lag_s: float = 0.0
    lag_auto: bool = False
    refine: bool = False
    squares: int = 8
    help: bool = False
    fullscreen: bool = False

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"mode must be one of {', '.join(MODES)}, got {self.mode!r}")
        object.__setattr__(self, "threshold", parse_threshold(self.threshold))
        Flicker(self.flicker_on_s, self.flicker_off_s)

    def shows_overlay(self, t_s: float) -> bool:
        """Whether the combined view carries the overlay at ``t_s`` seconds of the session (flicker)."""
        if not self.flicker_enabled or self.flicker_off_s == 0:
            return True
        return Flicker(self.flicker_on_s, self.flicker_off_s).shows_overlay(t_s)


def apply_key(s: LiveSettings, key: str, *, resolved_threshold: int | None = None,
              refine_available: bool = False) -> LiveSettings:
    """The settings after key ``key`` (pygame's key name: ``"up"``, ``"1"``, ``"f11"``, ``"shift+f"``).

    ``resolved_threshold`` is the grey level the current threshold gave on the last frame (a
    frame-wide adaptive threshold, ``global``, ``pNN``, ``otsu``, is stepped from there to a fixed
    grey level). The per-pixel ``scene:K:N`` stays the scene rule: Up and Down step its K by
    :data:`SCENE_K_STEP` (at least that), as the rule has no single grey level to step from.
    Unknown keys change nothing.
    """
    if key in tuple("12345"):
        return replace(s, mode=MODES[int(key) - 1])
    if key == "m":
        return replace(s, mode=MODES[(MODES.index(s.mode) + 1) % len(MODES)])
    if key in ("up", "down"):
        scene = scene_parameters(s.threshold) if isinstance(s.threshold, str) else None
        if scene is not None:
            k, n = scene
            k = max(SCENE_K_STEP, k + (SCENE_K_STEP if key == "up" else -SCENE_K_STEP))
            return replace(s, threshold=f"scene:{k:g}:{n}")
        base = s.threshold if isinstance(s.threshold, int) else resolved_threshold
        if base is None:
            return s
        step = THRESHOLD_STEP if key == "up" else -THRESHOLD_STEP
        return replace(s, threshold=int(min(255, max(0, base + step))))
    if key == "a":
        return replace(s, threshold=s.option_threshold)
    if key in ("right", "left"):
        step = ALPHA_STEP if key == "right" else -ALPHA_STEP
        return replace(s, alpha=round(min(1.0, max(0.0, s.alpha + step)), 4))
    if key in (".", ","):
        step = HUE_STEP_DEG if key == "." else -HUE_STEP_DEG
        return replace(s, hue_deg=(s.hue_deg + step) % 360.0)
    if key == "f":
        return replace(s, flicker_enabled=not s.flicker_enabled)
    if key in ("=", "-", "shift+=", "[+]", "[-]"):
        faster = key in ("=", "shift+=", "[+]")
        k = 1 / FLICKER_FACTOR if faster else FLICKER_FACTOR
        on, off = (s.flicker_on_s, s.flicker_off_s) if s.flicker_off_s > 0 else (0.5, 0.5)
        on, off = min(10.0, max(0.02, on * k)), min(10.0, max(0.02, off * k))
        return replace(s, flicker_on_s=round(on, 4), flicker_off_s=round(off, 4), flicker_enabled=True)
    if key in ("[", "]"):
        step = LAG_STEP_S if key == "]" else -LAG_STEP_S
        return replace(s, lag_s=round(s.lag_s + step, 6), lag_auto=False)
    if key == "l":
        return replace(s, lag_auto=True)
    if key == "r" and refine_available:
        return replace(s, refine=not s.refine)
    if key in ("f11", "shift+f"):
        return replace(s, fullscreen=not s.fullscreen)
    if key in ("h", "?", "shift+/", "f1"):
        return replace(s, help=not s.help)
    return s


def compose(pipeline, s: LiveSettings, visible: np.ndarray, ir_raw: np.ndarray, t_s: float) -> np.ndarray:
    """The frame of the current mode, at the visible resolution (side by side: wider).

    Parameters
    ----------
    pipeline : stimuli.fusion.FramePipeline
        With the settings' threshold, alpha and hue (the caller keeps it in step).
    visible : ndarray, (H, W, 3) uint8 BGR
    ir_raw : ndarray, (h, w) or (h, w, 3)
    t_s : float
        Session time, seconds (the flicker's clock).

    Returns
    -------
    ndarray, (H, W', 3) uint8 BGR
        combined: Eq. 2.6 (or the visible frame in flicker's off phase); side_by_side: Fig. 3.1;
        checkerboard: Fig. 2.7; visible; ir: the IR frame aligned onto the visible frame (grey).
    """
    if s.mode == "combined":
        if s.shows_overlay(t_s):
            return pipeline.fused(visible, ir_raw)
        return pipeline.shown_visible(visible)
    if s.mode == "side_by_side":
        return pipeline.side_by_side(visible, ir_raw)
    if s.mode == "checkerboard":
        return pipeline.checkerboard(visible, ir_raw, squares=s.squares)
    if s.mode == "visible":
        return pipeline.shown_visible(visible)
    return cv2.cvtColor(pipeline.aligned_ir(ir_raw), cv2.COLOR_GRAY2BGR)


def status_line(s: LiveSettings, *, resolved_threshold: int | None, lag_note: str, refine_note: str,
                stopped: list[str], recording: str) -> str:
    """One line: mode, threshold (and the grey level it gave), opacity, hue, flicker, lag, refinement, streams.

    For the per-pixel scene rule the grey level is one less than the coolest pixel it painted on the last
    frame: ``scene:4:1 (paints only above 137)``.
    """
    thr = str(s.threshold)
    if isinstance(s.threshold, str) and scene_parameters(s.threshold) and resolved_threshold is not None:
        thr += f" (paints only above {resolved_threshold})"
    elif not isinstance(s.threshold, int) and resolved_threshold is not None:
        thr += f" (= {resolved_threshold})"
    if not s.flicker_enabled or s.flicker_off_s == 0:
        flick = "flicker off"
    else:
        flick = f"flicker {s.flicker_on_s:g}/{s.flicker_off_s:g} s"
    lag = f"lag {s.lag_s * 1000:+.0f} ms {'(live estimate' + (': ' + lag_note if lag_note else '') + ')' if s.lag_auto else '(set)'}"
    parts = [MODE_NAMES[s.mode], f"threshold {thr}", f"opacity {s.alpha:.2f}", f"hue {s.hue_deg:g}", flick, lag]
    if refine_note:
        parts.append(refine_note)
    if recording:
        parts.append(recording)
    if stopped:
        parts.append(" and ".join(stopped) + " STOPPED, reconnecting")
    parts.append("h: help")
    return "  |  ".join(parts)


def finite_or_none(v: float | None, digits: int = 4):
    """``v`` rounded, or None when it is None or not finite (for the JSON stats)."""
    return None if v is None or not math.isfinite(v) else round(float(v), digits)
