"""Fusion of a visible and an infrared frame (thesis 2.3.2): the heat overlay (Eq. 2.5), the fused
frame (Eq. 2.6), flicker, and the other presentation frames (side-by-side, Fig. 3.1; checkerboard
composite, Fig. 2.7).

The package, from the bottom up:

- :mod:`stimuli.fusion.settings`: the threshold options, :class:`Flicker`, :class:`FusionSettings`
  and the thesis' values :data:`THESIS_FUSION` (threshold 150, alpha 0.5, hue 300, flicker
  0.5 s / 0.5 s), the one place they are written; standard library only.
- :mod:`stimuli.fusion.equations`: Eq. 2.5 / 2.6 on aligned frames (:func:`heat_colour_table`,
  :func:`heat_overlay`, :func:`fuse`) and the grey level a threshold resolves to on a frame
  (:func:`threshold_for_frame`, :func:`scene_statistics`; the per-pixel scene rule :func:`local_hot_grey`).
- :mod:`stimuli.fusion.geometry`: the lens models, the remap maps and the tile layout of a calibration.
- :mod:`stimuli.fusion.tiles`: the accelerator that resamples and blends only the tiles that can be hot.
- :mod:`stimuli.fusion.pipeline`: :class:`FramePipeline`, the frames a calibrated mount shows.

Everything public is importable from here (``from stimuli.fusion import FramePipeline``). The
settings are imported at once; the names of the other modules load on first use, so that the
command line can read :data:`THESIS_FUSION` for its help texts without loading numpy or OpenCV
(``wisar --help``, ``tests/test_architecture.py``).
"""

from __future__ import annotations

import importlib

from stimuli.fusion.settings import (GLOBAL_K, SCENE_K, SCENE_MAX_WINDOW, THESIS_FUSION, Flicker, FusionSettings,
                                     ThresholdSpec, celsius_threshold, global_parameters, parse_threshold,
                                     scene_parameters)

#: The public names of the modules that need numpy and OpenCV, loaded by :func:`__getattr__`.
_LAZY = {
    **dict.fromkeys(("LOCAL_KSIZE", "LOCAL_STEP", "MAD_TO_SIGMA", "SCENE_SAMPLE_PIXELS", "SCENE_SUBSAMPLE_PIXELS",
                     "SCENE_TAIL_QUANTILE", "SCENE_TAIL_Z", "as_grey", "frame_statistics", "fuse", "grey_histogram",
                     "heat_colour_table", "heat_overlay", "hot_grey", "local_hot_grey", "local_threshold_map", "scene_statistics", "scene_threshold",
                     "threshold_for_frame"), "stimuli.fusion.equations"),
    "FramePipeline": "stimuli.fusion.pipeline",
    **dict.fromkeys(("MAX_PAINTED_SHARE", "PaintedTally"), "stimuli.fusion.painted"),
}

__all__ = ["GLOBAL_K", "SCENE_K", "SCENE_MAX_WINDOW", "THESIS_FUSION", "Flicker", "FusionSettings", "ThresholdSpec",
           "celsius_threshold", "global_parameters", "parse_threshold", "scene_parameters", *_LAZY]


def __getattr__(name: str) -> object:
    """A public name of :mod:`~stimuli.fusion.equations` or :mod:`~stimuli.fusion.pipeline`, imported now."""
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'stimuli.fusion' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))
