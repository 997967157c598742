"""The live display's engine, without the window: the two readers, pairing, the fusion pipeline,
the lag estimate and the refinement on their own threads, the recorder, and the stats.

:class:`LiveApp` is driven by a window (``study.live_window``): :meth:`LiveApp.wait` until a new
frame arrived, :meth:`LiveApp.render` the newest pair, :meth:`LiveApp.flipped` once it is on the
screen, :meth:`LiveApp.key` for each key press, :meth:`LiveApp.stats` at the end.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, replace

import numpy as np

from stimuli.live.pairing import MotionTrack, StreamCounts, estimate_lag, live_sync_config, pair_indices
from stimuli.live.refine import Correction, RefineConfig, Refiner, corrected_calibration
from stimuli.live.sources import StreamReader
from stimuli.live.view import LiveSettings, apply_key, compose, finite_or_none, status_line

STATS_FORMAT = "wisar-live-stats/1"


@dataclass(frozen=True)
class LiveOptions:
    """What the command fixed at start.

    Attributes
    ----------
    refine : bool
        Run the on-the-fly registration thread.
    refine_hz : float
        Refinement attempts per second.
    lag_every_s : float
        Seconds between live lag estimates.
    lag_window_s : float
        Seconds of motion each lag estimate uses.
    max_lag_s : float
        Largest lag searched, seconds.
    """

    refine: bool = False
    refine_hz: float = 2.0
    lag_every_s: float = 2.0
    lag_window_s: float = 12.0
    max_lag_s: float = 1.0


class LiveApp:
    """See the module docstring.

    Parameters
    ----------
    visible, ir : StreamReader
        Started readers (their ``on_frame`` hooks are chained here: motion for the lag, the recorder).
    pipeline : stimuli.fusion.FramePipeline
        Of the calibration, with the ``ir_input`` of ``wisar fuse``.
    settings : LiveSettings
    options : LiveOptions
    recorder : stimuli.live.record.Recorder or None
    clock : callable
    """

    def __init__(self, visible: StreamReader, ir: StreamReader, pipeline, settings: LiveSettings,
                 options: LiveOptions = LiveOptions(), *, recorder=None, clock=time.monotonic) -> None:
        self.readers = {"visible": visible, "ir": ir}
        self.base_pipeline = pipeline
        self.settings = settings
        self.options = options
        self.recorder = recorder
        self.clock = clock
        self.t0 = clock()
        self.counts = {"visible": StreamCounts(), "ir": StreamCounts()}
        self.pairs_shown = 0
        self.stopped_renders = {"visible": 0, "ir": 0}  # renders that showed the stream frozen and marked
        self.renders = 0
        self._lock = threading.Lock()
        self._new = threading.Condition()
        self._stop = threading.Event()
        self._pipeline = self._with_settings(pipeline)
        self._pipeline_settings = self._key(settings)
        self._corrected_base = pipeline
        self._pending: list | None = None  # the pair of the last render, for flipped()
        self._last_indices = (-1, -1)
        self.resolved_threshold: int | None = None
        self.messages: list[str] = []
        # the lag
        self.tracks = {"visible": MotionTrack(window_s=options.lag_window_s),
                       "ir": MotionTrack(window_s=options.lag_window_s)}
        self.lag_estimates: list[float] = []
        self.lag_note = "waiting for motion" if settings.lag_auto else ""
        self.lag_last = None
        for name, reader in self.readers.items():
            reader.on_frame = self._hook(name, reader.on_frame)
        self._threads = [threading.Thread(target=self._lag_loop, name="wisar-live-lag", daemon=True)]
        # the refinement
        self.refiner = Refiner(pipeline.replace(), RefineConfig()) if options.refine else None
        self._refined_correction = Correction()
        if self.refiner is not None:
            self._threads.append(threading.Thread(target=self._refine_loop, name="wisar-live-refine", daemon=True))
        for t in self._threads:
            t.start()

    # ------------------------------------------------------------ hooks on the reader threads
    def _hook(self, name: str, previous):
        track = self.tracks[name]

        def on_frame(frame) -> None:
            if previous is not None:
                previous(frame)
            if self.recorder is not None:
                self.recorder.add(name, frame.index, frame.stamp_s, frame.image)
            if self.settings.lag_auto:
                track.add(frame.image, frame.stamp_s, frame.index)
            with self._new:
                self._new.notify_all()
        return on_frame

    # ------------------------------------------------------------ background work
    def _lag_loop(self) -> None:
        cfg = live_sync_config(max_lag_s=self.options.max_lag_s, window_s=self.options.lag_window_s)
        while not self._stop.wait(self.options.lag_every_s):
            if not self.settings.lag_auto:
                continue
            v, r = self.readers["visible"], self.readers["ir"]
            est = estimate_lag(self.tracks["visible"], self.tracks["ir"], visible_fps=v.fps or 30.0,
                               ir_fps=r.fps or 30.0, config=cfg)
            self.lag_last = est
            if est.lag_s is None:
                self.lag_note = est.reason
                continue
            self.lag_estimates.append(est.lag_s)
            recent = self.lag_estimates[-5:]
            lag = float(np.median(recent))  # the median of the last few: one bad window does not jump the pairing
            self.lag_note = f"score {est.score:.2f}"
            with self._lock:
                if self.settings.lag_auto:
                    self.settings = replace(self.settings, lag_s=round(lag, 4))

    def _refine_loop(self) -> None:
        period = 1.0 / self.options.refine_hz
        while not self._stop.wait(period):
            if not self.settings.refine:
                continue
            vis, ir = self.readers["visible"].history(), self.readers["ir"].history()
            if not vis or not ir:
                continue
            i, j = pair_indices([f.stamp_s for f in vis], [f.stamp_s for f in ir], self.settings.lag_s)
            try:
                changed = self.refiner.update(vis[i].image, ir[j].image)
            except Exception as exc:  # a frame the ECC cannot take: note it, keep the calibration
                self.messages.append(f"refinement: {exc}")
                continue
            if changed:
                # the corrected maps are built here, off the display thread, then swapped in
                cal = corrected_calibration(self.base_pipeline.calibration, self.refiner.applied)
                from stimuli.fusion import FramePipeline

                base = self.base_pipeline
                new = FramePipeline(cal, threshold=base.threshold, alpha=base.alpha, hue_deg=base.hue_deg,
                                    undistort_visible=base.undistort_visible, ir_input=base.ir_input)
                with self._lock:
                    self._corrected_base = new
                    self._refined_correction = self.refiner.applied
                    self._pipeline_settings = None  # rebuild from the new base at the next render

    # ------------------------------------------------------------ the display's side
    @staticmethod
    def _key(s: LiveSettings) -> tuple:
        return (s.threshold, s.alpha, s.hue_deg, s.refine)

    def _with_settings(self, base):
        s = self.settings
        return base.replace(threshold=s.threshold, alpha=s.alpha, hue_deg=s.hue_deg)

    def wait(self, timeout_s: float) -> bool:
        """Wait until a frame newer than the last rendered pair arrived (True) or ``timeout_s`` passed."""
        deadline = self.clock() + timeout_s
        with self._new:
            while True:
                if (self.readers["visible"].newest_index(), self.readers["ir"].newest_index()) != self._last_indices:
                    return True
                left = deadline - self.clock()
                if left <= 0:
                    return False
                self._new.wait(left)

    def key(self, name: str) -> None:
        with self._lock:
            self.settings = apply_key(self.settings, name, resolved_threshold=self.resolved_threshold,
                                      refine_available=self.refiner is not None)

    def render(self) -> tuple[np.ndarray, dict] | None:
        """The newest pair, composed in the current mode: (frame (H, W', 3) uint8 BGR, info), or None before
        both streams gave a frame. ``info``: ``status`` (the status line), ``stopped`` (names of stopped
        streams), ``split_x`` (side by side: where the IR half starts, else None)."""
        now = self.clock()
        vis, ir = self.readers["visible"].history(), self.readers["ir"].history()
        if not vis or not ir:
            return None
        stopped = [n for n, r in self.readers.items() if r.is_stopped(now)]
        for n in stopped:
            self.stopped_renders[n] += 1
        with self._lock:
            s = self.settings
            if self._pipeline_settings != self._key(s):
                base = self._corrected_base if s.refine else self.base_pipeline
                self._pipeline = base.replace(threshold=s.threshold, alpha=s.alpha, hue_deg=s.hue_deg)
                self._pipeline_settings = self._key(s)
            pipe = self._pipeline
        i, j = pair_indices([f.stamp_s for f in vis], [f.stamp_s for f in ir], s.lag_s,
                            visible_stopped="visible" in stopped, ir_stopped="ir" in stopped)
        fv, fi = vis[i], ir[j]
        self._last_indices = (vis[-1].index, ir[-1].index)
        frame = compose(pipe, s, fv.image, fi.image, now - self.t0)
        if s.mode == "combined" or s.mode == "checkerboard":
            self.resolved_threshold = pipe.resolve_threshold(fi.image)
        self._pending = [fv, fi]
        self.renders += 1
        split = pipe.visible_size[0] if s.mode == "side_by_side" else None
        return frame, {"status": self.status(stopped), "stopped": stopped, "split_x": split}

    def flipped(self, flip_s: float) -> None:
        """The last rendered pair is on the screen since ``flip_s`` (the clock's seconds)."""
        if self._pending is None:
            return
        fv, fi = self._pending
        self.counts["visible"].showed(fv.index, fv.stamp_s, flip_s)
        self.counts["ir"].showed(fi.index, fi.stamp_s, flip_s)
        self.pairs_shown += 1
        self._pending = None

    def refine_note(self) -> str:
        if self.refiner is None:
            return ""
        if not self.settings.refine:
            return "registration: calibration (r: refine)"
        c = self._refined_correction
        last = self.refiner.last_result
        verdict = "" if last is None else (" ok" if last.accepted else f" ({last.reason})")
        return f"registration {c.angle_deg:+.2f} deg {c.tx_px:+.1f},{c.ty_px:+.1f} px{verdict}"

    def status(self, stopped: list[str]) -> str:
        rec = ""
        if self.recorder is not None:
            errs = [r.error for r in self.recorder.streams.values() if r.error]
            rec = errs[0] if errs else "REC"
        return status_line(self.settings, resolved_threshold=self.resolved_threshold, lag_note=self.lag_note,
                           refine_note=self.refine_note(), stopped=stopped, recording=rec)

    def stats(self) -> dict:
        """The stats of ``--stats`` (docs/live.md): per stream, the lag, the refinement, the recording."""
        out = {"format": STATS_FORMAT, "duration_s": round(self.clock() - self.t0, 3),
               "renders": self.renders, "pairs_shown": self.pairs_shown,
               "stopped_renders": dict(self.stopped_renders), "streams": {}}
        for name, r in self.readers.items():
            c = self.counts[name]
            out["streams"][name] = {"source": r.spec.text, "fps": finite_or_none(r.fps, 3), "received": r.received,
                                    "paired": c.shown, "shown": c.shown, "skipped": max(0, r.received - c.shown),
                                    "shown_fraction": round(c.shown / r.received, 4) if r.received else None,
                                    "reconnects": r.reconnects, "received_after_reconnect": r.received_since_open,
                                    "replay_skipped": r.replay_skipped,
                                    "skipped_after_first_s": c.skipped_after_start(1.0),
                                    "latency_ms": c.latency_ms()}
        s = self.settings
        out["lag"] = {"mode": "live estimate" if s.lag_auto else "set", "lag_ms": round(s.lag_s * 1000, 2),
                      "estimates": len(self.lag_estimates),
                      "last_estimate_ms": finite_or_none(self.lag_estimates[-1] * 1000, 2) if self.lag_estimates else None,
                      "note": self.lag_note,
                      "motion_frames": {n: t.frames() for n, t in self.tracks.items()}}
        out["refinement"] = None if self.refiner is None else {**self.refiner.state(), "enabled": s.refine}
        out["recording"] = None if self.recorder is None else self.recorder.state()
        out["settings"] = {"mode": s.mode, "threshold": s.threshold, "alpha": s.alpha, "hue_deg": s.hue_deg,
                           "flicker_on_s": s.flicker_on_s, "flicker_off_s": s.flicker_off_s,
                           "flicker": s.flicker_enabled and s.flicker_off_s > 0}
        out["messages"] = list(self.messages) + ([] if self.recorder is None else list(self.recorder.messages))
        return out

    def close(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(5.0)
        for r in self.readers.values():
            r.close()
        if self.recorder is not None:
            self.recorder.close()
