"""What a trial's video looks like on screen: the combined display's settings and the frame composer.

One place for both the session (:mod:`study.session`) and the rig check
(:mod:`study.rig_check`), so the rig check shows exactly what a session
shows:

- :func:`combined_settings`: the combined display's
  :class:`stimuli.fusion.FusionSettings`, the stimulus set's own (the
  thesis' ``stimuli.fusion.THESIS_FUSION`` for a set without them) with
  any overrides (``wisar run --threshold`` ...).
- :func:`frame_composer`: turns decoded frame ``i`` (visible, raw IR) into
  the window image, side-by-side or fused with flicker (thesis Sec. 2.3.2,
  Fig. 3.1); :class:`study.presentation.FrameSource` runs it in its
  composing thread.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from stimuli.fusion import Flicker, FramePipeline, FusionSettings
from stimuli.stimulus_set import StimulusSet
from study.display import fit_frame, scale_to_window, with_divider


def combined_settings(stimulus_set: StimulusSet, **overrides) -> FusionSettings:
    """The combined display's settings: the set's ``fusion`` block, with ``overrides`` (None = keep).

    Parameters
    ----------
    stimulus_set : stimuli.stimulus_set.StimulusSet
    **overrides
        ``threshold``, ``alpha``, ``hue_deg``, ``flicker_on_s``,
        ``flicker_off_s`` (:meth:`stimuli.fusion.FusionSettings.replace`).
    """
    return stimulus_set.fusion_settings().replace(**overrides)


def flicker_on(flicker: Flicker, t_s: float) -> bool:
    """Whether ``stimuli.fusion.Flicker`` shows the overlay on the frame shown at video time ``t_s``."""
    return bool(flicker.shows_overlay(t_s))


#: What :func:`frame_composer` returns: (frame index, visible BGR, raw IR) -> the window image.
Compose = Callable[[int, np.ndarray, np.ndarray], np.ndarray]


def frame_composer(display_mode: str, pipeline: FramePipeline, flicker: Flicker, *, fps: float,
                   size: tuple[int, int], fit_only: bool = False) -> Compose:
    """The function that turns decoded frame ``i`` (visible, raw IR) into the window image.

    ``side_by_side``: visible left, IR right (Fig. 3.1); ``combined``: the fused
    frame while ``flicker`` shows the overlay, the visible frame otherwise
    (Sec. 2.3.2). Both scaled to ``size`` (width, height) keeping aspect. Used
    by the session's trials and by the rig check, so both show the same thing.

    With ``fit_only`` the frame is scaled to fit ``size`` without black
    padding (:func:`study.display.fit_frame`; the display centres it and puts
    the confirmation text under it), and side-by-side panes get a grey
    divider (1/160 of the width, at least 4 px) between them.
    """
    if hasattr(pipeline, "reset"):
        pipeline.reset()  # a new video: the scene threshold's window of past frames starts empty
    if display_mode == "side_by_side" and fit_only:
        gap = max(4, size[0] // 160)

        def compose(i, vis, ir):
            both = pipeline.side_by_side(vis, ir)
            fitted = fit_frame(both, (size[0] - gap, size[1]))
            split = int(round(vis.shape[1] * fitted.shape[1] / both.shape[1]))
            return with_divider(fitted, split, width_px=gap)
    elif display_mode == "side_by_side":
        def compose(i, vis, ir):
            return scale_to_window(pipeline.side_by_side(vis, ir), size)
    else:
        fit = fit_frame if fit_only else scale_to_window

        def compose(i, vis, ir):
            frame = pipeline.fused(vis, ir) if flicker_on(flicker, i / fps) else vis
            return fit(frame, size)
    return compose
