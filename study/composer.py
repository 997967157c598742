"""What a trial's video looks like on screen: the combined display's settings and the frame composer.

One place for both the session (:mod:`study.session`) and the rig check
(:mod:`study.rig_check`), so the rig check shows exactly what a session
shows:

- :func:`combined_settings`: the combined display's
  :class:`stimuli.fusion.FusionSettings`, the stimulus set's own (the
  thesis' ``stimuli.fusion.THESIS_FUSION`` for a set without them) with
  any overrides (``wisar run --threshold`` ...).
- :func:`frame_composer`: turns decoded frame ``i`` (visible, raw IR) into
  the window image by a registered compose mode (``stimuli.fusion.modes``:
  visible, IR, side-by-side, fused with flicker; thesis Sec. 2.3.2,
  Fig. 3.1); :class:`study.presentation.FrameSource` runs it in its
  composing thread.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from stimuli.fusion import Flicker, FramePipeline, FusionSettings
from stimuli.fusion.modes import COMPOSE_MODES
from stimuli.stimulus_set import StimulusSet
from study.display import fit_frame, scale_to_window, with_divider
from wisar_common.errors import InputError


def combined_settings(stimulus_set: StimulusSet, *, level_fusion=(), **overrides) -> FusionSettings:
    """The combined display's settings: the set's ``fusion`` block, then a protocol display level's
    ``fusion`` overrides, then ``overrides`` (None = keep).

    Parameters
    ----------
    stimulus_set : stimuli.stimulus_set.StimulusSet
    level_fusion : sequence of (str, float)
        :attr:`wisar_common.formats.protocol.DisplayLevel.fusion` (empty: the set's own).
    **overrides
        ``threshold``, ``alpha``, ``hue_deg``, ``flicker_on_s``,
        ``flicker_off_s`` (:meth:`stimuli.fusion.FusionSettings.replace`), e.g. ``wisar run --alpha``.
    """
    settings = stimulus_set.fusion_settings()
    if level_fusion:
        level = dict(level_fusion)
        if "threshold" in level:
            level["threshold"] = int(level["threshold"])
        settings = settings.replace(**level)
    return settings.replace(**overrides)


#: What :func:`frame_composer` returns: (frame index, visible BGR, raw IR) -> the window image.
Compose = Callable[[int, np.ndarray, np.ndarray], np.ndarray]


def frame_composer(display_mode: str, pipeline: FramePipeline, flicker: Flicker, *, fps: float,
                   size: tuple[int, int], fit_only: bool = False) -> Compose:
    """The function that turns decoded frame ``i`` (visible, raw IR) into the window image.

    ``display_mode`` is a registered compose mode (:data:`stimuli.fusion.modes.COMPOSE_MODES`:
    ``visible``, ``ir``, ``side_by_side`` (visible left, IR right, Fig. 3.1), ``combined`` (the
    fused frame while ``flicker`` shows the overlay, the visible frame otherwise, Sec. 2.3.2));
    a protocol's display level names one. The mode's frame is scaled to ``size`` (width, height)
    keeping aspect. Used by the session's trials and by the rig check, so both show the same thing.

    With ``fit_only`` the frame is scaled to fit ``size`` without black
    padding (:func:`study.display.fit_frame`; the display centres it and puts
    the confirmation text under it), and two-pane modes (side-by-side) get a grey
    divider (1/160 of the width, at least 4 px) between the panes.

    Raises
    ------
    InputError
        For a mode that is not registered (never a fallback to another view).
    """
    mode = COMPOSE_MODES.get(display_mode)
    if mode is None:
        raise InputError(f"display mode {display_mode!r} is not a registered compose mode; "
                         f"expected one of {sorted(COMPOSE_MODES)}")
    if hasattr(pipeline, "reset"):
        pipeline.reset()  # a new video: the scene threshold's window of past frames starts empty
    frame_of = mode.frame
    if mode.panes == 2 and fit_only:
        gap = max(4, size[0] // 160)

        def compose(i, vis, ir):
            both = frame_of(pipeline, flicker, i / fps, vis, ir)
            fitted = fit_frame(both, (size[0] - gap, size[1]))
            split = int(round(vis.shape[1] * fitted.shape[1] / both.shape[1]))
            return with_divider(fitted, split, width_px=gap)
    else:
        fit = fit_frame if fit_only else scale_to_window

        def compose(i, vis, ir):
            return fit(frame_of(pipeline, flicker, i / fps, vis, ir), size)
    return compose
