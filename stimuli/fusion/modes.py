"""The compose modes: what a display level of the protocol shows, one registered function each.

A protocol's display level names one of these modes (``wisar_common.formats.protocol``,
``docs/protocols.md``); the runner's composer (``study.composer.frame_composer``) calls the mode's
function for every frame and scales the result to the window. Adding a mode is one function
here, decorated with :func:`_mode`; a protocol can then use it with no other change. Adding a
*display level* that uses an existing mode (a second combined level with other fusion settings,
say) is only an edit of the protocol file.

Each function takes ``(pipeline, flicker, t_s, visible, ir_raw)``: the
:class:`stimuli.fusion.FramePipeline` built with the level's fusion settings, its
:class:`stimuli.fusion.Flicker`, the frame's time on the video's timeline (seconds), the decoded
visible frame ((H, W, 3) uint8 BGR) and the raw IR frame; and returns the frame to show
((h, w, 3) uint8 BGR, any size: the composer scales it keeping aspect).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from wisar_common.errors import InputError
from wisar_common.formats.protocol import Protocol, load_protocol

#: (pipeline, flicker, t_s, visible BGR, raw IR) -> the frame to show.
ModeFunction = Callable[..., np.ndarray]


@dataclass(frozen=True)
class ComposeMode:
    """One registered compose mode.

    Attributes
    ----------
    name : str
        What a protocol's ``displays[].mode`` says.
    frame : ModeFunction
    panes : int
        1, or 2 when the frame is two views side by side, visible first (the composer may put a
        divider between them at the visible frame's width).
    summary : str
        One line for ``wisar protocol show`` and docs/protocols.md.
    """

    name: str
    frame: ModeFunction
    panes: int
    summary: str


#: The registry: mode name -> :class:`ComposeMode`. Filled once, by the definitions below.
COMPOSE_MODES: dict[str, ComposeMode] = {}


def _mode(name: str, summary: str, *, panes: int = 1):
    def register(fn: ModeFunction) -> ModeFunction:
        COMPOSE_MODES[name] = ComposeMode(name, fn, panes, summary)
        return fn
    return register


@_mode("visible", "the visible camera's frame alone")
def visible_only(pipeline, flicker, t_s, visible, ir_raw):
    return pipeline.shown_visible(visible)


@_mode("ir", "the IR camera's frame alone, grey, registered onto the visible frame")
def ir_only(pipeline, flicker, t_s, visible, ir_raw):
    # aligned_ir: the IR frame resampled onto the visible frame (the same field of view and size as
    # the other modes), grey; repeated into three channels for the BGR window.
    return np.repeat(pipeline.aligned_ir(ir_raw)[:, :, None], 3, axis=2)


@_mode("side_by_side", "visible left, IR right, at one height (thesis Fig. 3.1)", panes=2)
def side_by_side(pipeline, flicker, t_s, visible, ir_raw):
    return pipeline.side_by_side(visible, ir_raw)


@_mode("combined", "the heat overlay on the visible frame (Eq. 2.6), flickering (Sec. 2.3.2)")
def combined(pipeline, flicker, t_s, visible, ir_raw):
    return pipeline.fused(visible, ir_raw) if flicker.shows_overlay(t_s) else visible


def read_protocol(spec: str | Path | None = None, *, stimulus_set=None) -> Protocol:
    """Load a protocol (file, preset name, or None), its display modes checked against
    :data:`COMPOSE_MODES` (:func:`wisar_common.formats.protocol.load_protocol`).

    With ``spec`` None: the protocol ``stimulus_set`` names in its manifest (``protocol``), else
    the preset ``thesis2009``. Both given and different: :class:`InputError` naming both.
    """
    named = getattr(stimulus_set, "protocol", None)
    if spec is None:
        return load_protocol(named, modes=COMPOSE_MODES)
    protocol = load_protocol(spec, modes=COMPOSE_MODES)
    if named is not None:
        own = load_protocol(named, modes=COMPOSE_MODES)
        if own.sha256 != protocol.sha256:
            raise InputError(f"--protocol {spec}: the stimulus set {stimulus_set.root} names another protocol "
                             f"({own.name!r}, {own.source}); drop --protocol to use the set's, or fix its manifest")
    return protocol
