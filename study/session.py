"""The study session: the state machine from consent to thank-you, resume, abort (thesis 2.4, 3.4, App. A-C).

One session, in order:

1. consent (one item, "I agree") -> 2. instructions (Appendix A) ->
3. pre-training questionnaire (Appendix B, items 1-6) -> 4. example images
of both target kinds (cropped from the set's videos with the targets CSVs)
-> 5. training: each pass is :func:`study.schedule.training_pass`, then the
offer to repeat it, as often as wanted -> 6. the 8 study trials of
``schedule.json`` -> 7. follow-up questionnaire (Appendix C, items 1-5) ->
8. thank-you.

A trial: a screen saying whether one or two tones will play (space to
start), the video (side-by-side, or combined: fused and flickering with the
set's settings, by default ``stimuli.fusion.THESIS_FUSION``), then the post-video questions, the one list of
the protocol's ``[screens.post_video]`` (the thesis: objects not marked, confidence, tone counts,
confidence; digits + Enter), each answer in its responses.csv column.

Data (``docs/formats.md``): the folder ``run-NNNN`` is created exclusively;
``schedule.json`` is written before the first screen; ``session.json`` is
replaced atomically at every step (``progress``); events.csv,
responses.csv and questionnaire.csv get one durable row per event/answer.

Resume (``SessionConfig.resume``): what is done is read back from the data
files, so a SIGKILL at any moment is safe: questionnaire items with a row in
questionnaire.csv and trials with a row in responses.csv are not asked
again; a trial whose video started but has no response row is shown again
from its start as attempt + 1, after a ``trial_interrupted`` row for the
attempt that died. Training repeat decisions are kept in session.json
(``training_repeats``). The session clock continues from the last logged
``t_s``.

Abort: the experimenter's chord, the protocol's ``keys.abort`` (Ctrl+Shift+Q), or
closing the window ends the session as ``aborted`` with all data kept.

Every text shown is the protocol's ``[screens]``, the keys that mark targets and their
confirmations its ``[[targets]]`` (``wisar_common.formats.protocol_screens``).

Entry point for programs (the simulator runs it in worker processes)::

    from study.session import SessionConfig, run_session
    folder = run_session(SessionConfig(run=5, set_path="SET", sessions_dir="sessions",
                                       audio="none", clock="virtual"), agent=my_agent)
"""

from __future__ import annotations

import collections
import copy
import datetime as _dt
import errno
import json
import os
import signal
import socket
import sys
import threading
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Callable

import cv2
import numpy as np

from wisar_common import __version__
from wisar_common.errors import InputError
from wisar_common.formats.calibration import load_calibration
from wisar_common.formats.protocol import preset_targets
from wisar_common.formats.protocol_screens import POST_VIDEO_COLUMNS, Screens, Targets
from wisar_common.formats.schedule import (ToneConfig, load_schedule, schedule_protocol, tone_task_problem,
                                           write_schedule)
from wisar_common.formats.session import (CSV_FILES, STATUSES, csv_version_for, responses_format, CsvLog, ResumeState, SessionFile, run_folder_state,
                                          session_dir_name, session_json_damaged, trial_key)
from wisar_common.inputs import sha256_file
from wisar_common.outputs import errno_text, os_error
from stimuli.check import check_set
from stimuli.fusion import Flicker, FramePipeline, FusionSettings
from stimuli.fusion.modes import read_protocol
from stimuli.ir_input import iter_ir_frames
from stimuli.stimulus_set import StimulusSet, compare_identity, load_set, load_targets, set_identity
from study import forms, interfaces
from study.agent_api import FormItem, TrialContext
from study.agents import ScriptedSource
from study.audio import open_sink
from study.clock import make_clock
from study.composer import combined_settings, frame_composer
from study.datalog import DiskReserve, SessionLock, check_sessions_dir, clear_failed_start, create_session_dir
from study.display import Display, describe_display
from study.forms import KeyInput
from study.frame_cache import FrameCache, UnseenFrames, UnseenVideoDisplay
from study.presentation import FrameSource, TimingLimits, key_detail, play_video
from study.ptb_keyboard import open_keyboard
from study.schedule import make_schedule, training_pass

@dataclass(frozen=True)
class SessionConfig:
    """Everything a session needs (``wisar run`` options); recorded in session.json ``config``.

    Attributes
    ----------
    run : int
        Run (participant) number; design row = run % the protocol's block size (Table 3.1: run % 4).
    set_path : path
        Stimulus set folder (manifest.json).
    sessions_dir : path
        Where ``run-NNNN/`` is created.
    fullscreen : bool
    window_size : (width, height)
        Window size in pixels when not fullscreen.
    audio : {"auto", "sounddevice", "none"}
    clock : {"real", "virtual"}
    resume : bool
        Continue an interrupted session instead of starting one.
    screenshots_dir : path or None
        Save a PNG of every distinct screen here.
    agent : str
        Name recorded when no agent object is passed (``human``).
    seed : int or None
        Schedule seed (default: the run number).
    threshold, alpha, hue_deg : Eq. 2.5/2.6 parameters of the combined display.
    flicker_on_s, flicker_off_s : float
        Overlay on / off durations of the combined display, seconds.
        These five are None by default: the stimulus set's ``fusion`` settings
        (the thesis values for a set without them,
        ``stimuli.fusion.THESIS_FUSION``); a value overrides the set's. The
        settings in force are recorded in session.json ``fusion``.
    confirmation_s : float
        How long the key confirmation text stays, seconds (about 1 s, App. A).
    virtual_real_s_per_s : float
        Real seconds slept per virtual second (virtual clock only; tests).
    check_set : bool
        Run ``stimuli.check.check_set`` first (always on for ``wisar run``).
    audio_device : int, str or None
        sounddevice output device.
    show_progress : bool
        One line on stderr per phase and trial (for the experimenter's terminal).
    keyboard : {"auto", "sdl", "ptb"}
        The participant's keyboard source (``study.ptb_keyboard.open_keyboard``;
        agents type through their own source).
    min_screen_s : float
        Minimum time a screen is shown before its advance key (space, Enter,
        Backspace back) counts, seconds; earlier presses are logged as
        ``key_discarded``.
    screen_size : (width, height)
        Size of a fullscreen window under SDL's dummy driver (headless screenshots).
    max_dropped_fraction, max_late_periods : float
        ``study.presentation.TimingLimits``: a trial with more dropped frames
        or a later frame is marked ``timing_ok = 0``.
    protocol : str or None
        The study's design: a protocol file or a preset name (``wisar_common.formats.protocol``);
        None is the protocol the set's manifest names, else the preset ``thesis2009``. A resumed
        session follows the copy in its schedule.json.
    """

    run: int
    set_path: Path
    sessions_dir: Path = Path("sessions")
    fullscreen: bool = False
    window_size: tuple[int, int] = (1280, 720)
    audio: str = "auto"
    clock: str = "real"
    resume: bool = False
    screenshots_dir: Path | None = None
    agent: str = "human"
    seed: int | None = None
    threshold: int | str | None = None
    alpha: float | None = None
    hue_deg: float | None = None
    flicker_on_s: float | None = None
    flicker_off_s: float | None = None
    confirmation_s: float = 1.0
    virtual_real_s_per_s: float = 0.0
    check_set: bool = True
    audio_device: int | str | None = None
    show_progress: bool = False
    # issue 10: interaction and timing
    keyboard: str = "auto"
    min_screen_s: float = 0.5
    screen_size: tuple[int, int] = (1920, 1080)
    max_dropped_fraction: float = 0.01
    max_late_periods: float = 2.0
    protocol: str | None = None

    def fusion_settings(self, stimulus_set: StimulusSet) -> FusionSettings:
        """The combined display's :class:`stimuli.fusion.FusionSettings`: the set's, with this config's overrides.

        (:func:`study.composer.combined_settings`, which the rig check uses too.)
        """
        return combined_settings(stimulus_set, threshold=self.threshold, alpha=self.alpha, hue_deg=self.hue_deg,
                                 flicker_on_s=self.flicker_on_s, flicker_off_s=self.flicker_off_s)

    def snapshot(self) -> dict:
        d = asdict(self)
        return {k: (str(v) if isinstance(v, Path) else list(v) if isinstance(v, tuple) else v) for k, v in d.items()}


class SessionAborted(Exception):
    """The experimenter pressed the abort key."""


#: Exit codes of ``wisar run`` (docs/study.md): completed, aborted by the experimenter, interrupted (Ctrl+C).
EXIT_COMPLETED, EXIT_ABORTED, EXIT_INTERRUPTED = 0, 3, 130


def _now_iso() -> str:
    return _dt.datetime.now(_dt.timezone.utc).astimezone().isoformat(timespec="seconds")


def _check_stimulus_set(set_path: Path, *, run_check: bool, show_progress: bool = False,
                        protocol=None) -> StimulusSet:
    sset = load_set(set_path)
    if run_check:
        tones = protocol.tone_config if protocol is not None else ToneConfig()
        problems = check_set(sset.root, show_progress=show_progress, protocol=protocol,
                             video_checks=(lambda vid, dur: tone_task_problem(vid, dur, tones),))
        if problems:
            more = f" (and {len(problems) - 3} more)" if len(problems) > 3 else ""
            raise InputError(f"{sset.root}: the stimulus set fails 'wisar check': "
                             + "; ".join(str(p) for p in problems[:3]) + more
                             + f"; run 'wisar check {sset.root}' for the full list and fix the set")
        from stimuli.check import threshold_tallies

        for vid, tally in threshold_tallies(sset.root):
            for w in tally.warnings():
                print(f"wisar run: warning: video {vid}: {w}", file=sys.stderr)
    for v in sset.videos:
        for p in (v.visible, v.ir, v.targets):
            if not (p.is_file() or (p != v.targets and p.is_dir())):  # a video may be a folder of frames
                raise InputError(f"{sset.manifest_path}: video {v.id}: file {p} is missing; "
                                 f"restore it or fix the manifest, then run 'wisar check'")
    return sset


#: The pipeline of the last calibration this process ran a session on, by (calibration sha256, IR input):
#: its maps take about 0.1-0.3 s to compute, which simulated sessions (many per process, one mount)
#: would otherwise spend on each; a session takes ``replace`` of it (its own buffers, the shared maps).
_PIPELINES: dict[tuple[str, str], FramePipeline] = {}


#: Targets CSVs this process has read, by (path, size, modification time): simulated sessions (many per
#: process, one set) would otherwise read and check each file again in every session (about 14 per
#: session, 10-25 ms each). Each caller gets its own copy.
_TARGET_TABLES: dict[tuple, Any] = {}


def _read_targets(path: Path):
    """``load_targets(path)``, read once per process while the file is unchanged (a copy each call)."""
    st = Path(path).stat()
    key = (str(Path(path).resolve()), st.st_size, st.st_mtime_ns)
    if key not in _TARGET_TABLES:
        _TARGET_TABLES[key] = load_targets(path)
    return _TARGET_TABLES[key].copy()


class _Runner:
    """One session in progress (internal; use :func:`run_session`)."""

    def __init__(self, config: SessionConfig, *, agent: interfaces.Agent | None = None,
                 frame_cache: FrameCache | None = None, draw_videos: bool = True) -> None:
        self.config = config
        self.agent = agent
        self.frame_cache = frame_cache
        self.draw_videos = draw_videos
        self.sset: StimulusSet | None = None
        self.display: interfaces.Display | None = None
        self.sink: interfaces.ToneSink | None = None
        self.source: interfaces.InputSource  # set by prepare()
        self.clock: interfaces.Clock  # set by prepare()
        self.lock = None
        self.logs: dict[str, CsvLog] = {}
        self.reserve = None
        self.session: SessionFile | None = None
        self.folder: Path | None = None
        self._pipeline = None
        self._targets: dict[str, Any] = {}
        self.done = ResumeState()  # what a resumed session found done (wisar_common.formats.session)
        self.answered: set[tuple[str, str]] = set()
        self.responded: set[tuple[str, str, str]] = set()
        self.attempts: dict[tuple[str, str, str], int] = {}
        self._timing: list[dict] = []
        self.abort_keys = preset_targets().abort_keys  # the protocol's, once prepare() has read it

    # ------------------------------------------------------------------ setup
    def prepare(self) -> None:
        """Every check that can fail on bad input, before any participant screen."""
        cfg = self.config
        if not isinstance(cfg.run, int) or isinstance(cfg.run, bool) or cfg.run < 0:
            raise InputError(f"--run: expected a run number >= 0, got {cfg.run!r}")
        self.folder = Path(cfg.sessions_dir) / session_dir_name(cfg.run)
        self.protocol = self._protocol()
        self.abort_keys = self.protocol.targets.abort_keys
        self.sset = _check_stimulus_set(Path(cfg.set_path), run_check=cfg.check_set,
                                        show_progress=self.agent is None, protocol=self.protocol)
        self.calibration = load_calibration(self.sset.calibration)
        self.target_descriptions = target_descriptions(self.sset)
        offset_s = 0.0
        self.resume = _decide_resume(self.folder, cfg)
        if self.resume:
            self.lock = SessionLock(self.folder)
            if not (self.folder / "session.json").is_file() or session_json_damaged(self.folder / "session.json"):
                self.session = _rebuilt_session(self.folder, cfg.run)
            else:
                self.session = SessionFile.load(self.folder / "session.json")
            if self.session.data.get("status") == "completed":
                raise InputError(f"{self.folder}: run {cfg.run} is already completed; nothing to resume "
                                 f"(choose a new --run number for a new participant)")
            self.schedule = load_schedule(self.folder / "schedule.json")
            want = self.schedule["set"].get("manifest_sha256")
            if want != self.sset.manifest_sha256():
                raise InputError(f"{self.sset.manifest_path}: this is not the stimulus set run {cfg.run} started "
                                 f"with (manifest sha256 differs from schedule.json); resume with the same --set")
            changed = compare_identity(self.session.data.get("set", {}).get("content"), self.sset)
            if changed:
                raise InputError(f"{self.sset.root}: this is not the stimulus set run {cfg.run} started with: "
                                 f"{changed}; resume with the set the session began on")
            self.done = ResumeState.from_folder(self.folder, self.session.data)
            offset_s = self.done.clock_offset_s
            self.attempts = dict(self.done.attempts)
            self.responded = set(self.done.responded)
            self.answered = set(self.done.answered)
        else:
            if (self.folder / "session.json").is_file():
                raise InputError(f"{self.folder}: run {cfg.run} already has a session folder; continue it with "
                                 f"--resume, or choose another --run number (data are never overwritten)")
            check_sessions_dir(cfg.sessions_dir, create=False)
            self.schedule = make_schedule(cfg.run, self.sset, seed=cfg.seed, protocol=self.protocol)
        self.clock = make_clock(cfg.clock, offset_s=offset_s, virtual_real_s_per_s=cfg.virtual_real_s_per_s)
        self.sink = open_sink(cfg.audio, now=self.clock.now, config=ToneConfig.from_dict(self.schedule["tone_config"]),
                              device=cfg.audio_device)
        self.sink.start()
        self._make_pipeline()
        self.display = Display(size=cfg.window_size, fullscreen=cfg.fullscreen, screenshots_dir=cfg.screenshots_dir,
                               screen_size=cfg.screen_size)
        if self.agent is None:
            self.source = open_keyboard(cfg.keyboard, self.display, self.clock)
            self.agent_name = "human"
        else:
            self.source = ScriptedSource(self.agent, display=self.display, abort_keys=self.abort_keys)
            self.agent_name = str(getattr(self.agent, "name", cfg.agent))
            on_protocol = getattr(self.agent, "on_protocol", None)  # optional (study.interfaces.Agent)
            if on_protocol is not None:
                on_protocol(self.protocol)

    def _protocol(self):
        """The design: a resumed session's from its schedule.json, a new one's from ``--protocol``."""
        schedule_path = self.folder / "schedule.json"
        if self.config.resume and schedule_path.is_file():
            return schedule_protocol(load_schedule(schedule_path), source=str(schedule_path))
        return read_protocol(self.config.protocol, stimulus_set=load_set(self.config.set_path))

    def _make_pipeline(self) -> None:
        self.fusion, self._pipeline, self._flicker = self._level_pipeline(())
        # a display level with fusion settings of its own gets its own pipeline (the others share the session's)
        self._level_pipelines = {d.key: self._level_pipeline(d.fusion)[1:] for d in self.protocol.displays if d.fusion}
        # an extra factor's levels with fusion overrides: a pipeline per (display level, those overrides), made
        # when a trial first needs it (_trial_pipeline); a command-line setting may not undo what a level varies
        self._factor_pipelines: dict = {}
        cfg = self.config
        for f in self.protocol.factors:
            for lv in f.levels:
                for k, _ in lv.fusion:
                    if getattr(cfg, k) is not None:
                        raise InputError(f"--{k.replace('_', '-')}: protocol {self.protocol.name!r}'s factor "
                                         f"{f.key!r} sets {k} per trial (level {lv.key!r}); leave the option out")

    def _trial_pipeline(self, display: str, levels) -> tuple[FramePipeline, Flicker]:
        """The pipeline and flicker of a trial of display level ``display`` at the extra factors' ``levels``
        (:class:`wisar_common.formats.protocol.FactorLevel`s): the display level's fusion settings, then the
        factor levels' fusion overrides (the protocol keeps them apart), then the session's options."""
        level = self.protocol.display(display)
        fusion = tuple(kv for lv in levels for kv in lv.fusion)
        if not fusion or level.mode != "combined":
            return self._level_pipelines.get(level.key, (self._pipeline, self._flicker))
        key = (level.key, fusion)
        if key not in self._factor_pipelines:
            self._factor_pipelines[key] = self._level_pipeline(level.fusion + fusion)[1:]
        return self._factor_pipelines[key]

    def _level_pipeline(self, level_fusion) -> tuple[FusionSettings, FramePipeline, Flicker]:
        cfg = self.config
        try:
            fusion = combined_settings(self.sset, level_fusion=level_fusion, threshold=cfg.threshold, alpha=cfg.alpha,
                                       hue_deg=cfg.hue_deg, flicker_on_s=cfg.flicker_on_s,
                                       flicker_off_s=cfg.flicker_off_s)
            ir_input = self.sset.ir_input_settings()
            key = (self._calibration_sha(), repr(ir_input))
            base = _PIPELINES.get(key)
            if base is None:
                base = FramePipeline(self.calibration, ir_input=ir_input)
                _PIPELINES.clear()  # one mount per process at a time: keep only the latest maps
                _PIPELINES[key] = base
            pipeline = base.replace(threshold=fusion.threshold, alpha=fusion.alpha, hue_deg=fusion.hue_deg)
        except ValueError as exc:
            raise InputError(f"{self.sset.manifest_path}: the combined display cannot be made: {exc}") from None
        return fusion, pipeline, Flicker(fusion.flicker_on_s, fusion.flicker_off_s)

    def open_data(self) -> None:
        """Create (or reopen) the session folder and its files; the last step before the first screen."""
        cfg = self.config
        if not self.resume:
            if self.folder.exists():  # a failed start (no session.json, no data): _decide_resume said so
                self.lock = SessionLock(self.folder)
                clear_failed_start(self.folder)
                self.lock.release()
                os.rmdir(self.folder)
            self.folder = create_session_dir(cfg.sessions_dir, cfg.run)
            self.lock = SessionLock(self.folder)
            write_schedule(self.folder / "schedule.json", self.schedule)
            self.session = SessionFile(self.folder / "session.json", {
                "run": cfg.run, "status": "running", "software_version": __version__,
                "started_at": _now_iso(), "ended_at": None})
            self.session.save()  # at once: from here on the folder is a session that --resume can continue
        formats = dict(CSV_FILES, responses=responses_format(self.protocol.screens.post_video_columns,
                                                             self.protocol.factors))
        self.logs = {name: CsvLog.open(self.folder, fmt) for name, fmt in formats.items()}
        d = self.session.data
        previous = d.get("status")
        if not self.resume:
            d["config"] = cfg.snapshot()  # a resume keeps the first snapshot and adds its own under "resumes"
        d.update({"run": cfg.run, "status": "running", "agent": self.agent_name, "clock": self.clock.name,
                  "audio": self.sink.name,
                  "fusion": self.fusion.to_dict(), "ir_input": self.sset.ir_input_settings().to_dict(),
                  "protocol": self.protocol.to_record(), "csv_version": csv_version_for(self.protocol),
                  "ir_input_description": self.sset.ir_input_settings().describe(),
                  "set": {"name": self.sset.name, "path": str(self.sset.root),
                          "manifest_sha256": self.sset.manifest_sha256(),
                          "calibration_sha256": self.sset.calibration_sha256(),
                          "content": _set_content(self.sset)},
                  "audio_details": self.sink.describe(),
                  "display": dict(describe_display(self.display), fullscreen=cfg.fullscreen),
                  "keyboard": self.source.keyboard,
                  "pid": os.getpid(), "host": socket.gethostname()})
        d.setdefault("resumes", [])
        d.setdefault("training_repeats", [])
        d.setdefault("progress", {})
        d.setdefault("timing", [])
        if self.resume:
            d["resumes"].append({"at": _now_iso(), "t_s": self.clock.now(), "previous_status": previous,
                                 "config": cfg.snapshot()})
            d["ended_at"] = None
        self._timing = list(d["timing"])
        self.session.save()
        # freed on a full disk, so session.json can still say so: an atomic replace needs room for a
        # second copy of it, which carries the protocol's text (some 20 kB for the thesis preset)
        self.reserve = DiskReserve(self.folder, nbytes=16 * 1024 + self.session.path.stat().st_size)
        self.event("session_resume" if self.resume else "session_start", phase="",
                   detail=f"previous_status={previous}" if self.resume else f"agent={self.agent_name}")

    # ------------------------------------------------------------------ logging
    def event(self, event: str, **fields: Any) -> None:
        row = {"t_s": self.clock.now(), "event": event}
        row.update(fields)
        self.logs["events"].write(row)

    def progress(self, **where: Any) -> None:
        self.session.update(progress=where)
        if self.config.show_progress:
            print(f"wisar run: run {self.config.run} at " + ", ".join(f"{k} {v}" for k, v in where.items()
                                                                    if v is not None), file=sys.stderr, flush=True)

    def screen(self, name: str, phase: str, **fields: Any) -> None:
        self.event("screen", phase=phase, detail=name, **fields)

    # ------------------------------------------------------------------ screens
    def _discard(self, k: KeyInput, phase: str, screen: str, why: str, **fields: Any) -> None:
        self.event("key_discarded", phase=phase, key=k.key, **dict(fields, t_s=k.t_s),
                   detail=f"{screen}: {why}; {key_detail(k)}")

    def _show_screen(self, name: str, phase: str, draw: Callable[[], None], **fields: Any) -> tuple[float, float]:
        """Discard what was typed before this screen, draw it; return its onset and when its advance keys count.

        Screen-onset hygiene: presses still queued before the screen is drawn
        (a double Enter on the screen before, keys during a redraw) are logged
        as ``key_discarded`` and never act on it. The ``screen`` row is written
        once the screen is on the display, with that time.
        """
        self.source.hold_until(float("inf"))  # an agent's answer (typed in the screen's hook) waits for the screen
        for k in self.source.poll(self.clock.now()):
            if k.key in self.abort_keys:
                raise SessionAborted()
            self._discard(k, phase, name, "pressed before the screen was drawn", **fields)
        draw()
        onset = self.clock.now()
        self.event("screen", phase=phase, detail=name, **dict(fields, t_s=onset))  # when it was on screen
        ready = onset + max(0.0, float(self.config.min_screen_s))
        self.source.hold_until(ready)
        return onset, ready

    def _screen_key(self, k: KeyInput, phase: str, name: str, onset: float, ready: float, advance_keys,
                    **fields) -> bool:
        """False (and a ``key_discarded`` row) for a press that must not act on the screen."""
        if k.key in self.abort_keys:
            raise SessionAborted()
        if k.t_s < onset:
            self._discard(k, phase, name, "pressed before the screen was drawn", **fields)
            return False
        if k.key in advance_keys and k.t_s < ready:
            self._discard(k, phase, name, f"advance key within the screen's first {self.config.min_screen_s:g} s",
                          **fields)
            return False
        return True

    def _run_form(self, form, phase: str, **fields: Any) -> None:
        onset, ready = self._show_screen(form.name, phase, lambda: self.display.draw_form(form.view()), **fields)
        advance = forms.CONFIRM_KEYS if not isinstance(form, forms.TextScreen) else \
            forms.CONTINUE_KEYS + (forms.BACK_KEYS if form.can_go_back else ())
        while True:
            now = self.clock.now()
            keys = self.source.poll(now)
            for j, k in enumerate(keys):
                if k.key in advance and onset <= k.t_s < ready and _refused(form, k):
                    # an Enter the form would refuse anyway (an empty field): logged as discarded like any early
                    # advance key, but the form's message shows at once, so a press is never silent
                    form.handle(k)
                    self._discard(k, phase, form.name, f"advance key within the screen's first "
                                  f"{self.config.min_screen_s:g} s, refused: {form.view().message}", **fields)
                    continue
                if not self._screen_key(k, phase, form.name, onset, ready, advance, **fields):
                    continue
                done = form.handle(k)
                if done:
                    for rest in keys[j + 1:]:  # typed after the answer: never handed to the next screen
                        if rest.key in self.abort_keys:
                            raise SessionAborted()
                        self._discard(rest, phase, form.name, "pressed after the screen was answered", **fields)
                    return
            if keys:
                self.display.draw_form(form.view())  # one redraw per batch of keys, not one per key
            else:
                if self.source.stuck():
                    raise RuntimeError(f"agent {self.agent_name!r} typed an answer that screen {form.name!r} "
                                       f"does not accept ({form.view().message or 'no confirm'}); fix the agent")
                step = now + 0.005
                due = self.source.next_due_s()
                if self.clock.name != "real" and due is not None and due > step:
                    step = due  # a scripted source types nothing before then: a virtual clock jumps there
                self.clock.sleep_until(step)

    def text_screen(self, name: str, phase: str, title: str, paragraphs, *, hint: str | None = None,
                    can_go_back: bool = False, series: tuple = (), **fields: Any) -> bool:
        """Show a text page until space/Enter (True) or, with ``can_go_back``, Backspace (False)."""
        self.source.on_text_screen(name)
        screen = forms.TextScreen(name, title, tuple(paragraphs), can_go_back=can_go_back, series=series,
                                  hint=hint or None, texts=self.protocol.screens.forms)
        self._run_form(screen, phase, **fields)
        return not screen.back

    def form_item(self, item: FormItem) -> None:
        key = (item.form, item.item)
        if key in self.answered:
            return
        self.progress(phase=item.form, item=item.item)
        form = forms.question_form(item, self.protocol.screens)
        self.source.on_form_item(item)
        self._run_form(form, item.form)
        ans = form.answer
        self.logs["questionnaire"].write({"run": self.config.run, "form": item.form, "item": item.item,
                                          "answer": ans.answer, "text": ans.text, "t_s": self.clock.now()})
        self.answered.add(key)

    def examples(self) -> None:
        self.progress(phase="examples")
        images = example_images(self.sset, self._pipeline, descriptions=getattr(self, "target_descriptions", None),
                                targets=self.protocol.targets, screens=self.protocol.screens)
        self.source.on_text_screen("examples")
        onset, ready = self._show_screen("examples", "examples", lambda: self.display.draw_images(
            "examples", self.protocol.screens.examples_title, images, self.protocol.screens.examples_hint))
        screen = forms.TextScreen("examples", "", ())
        while True:
            now = self.clock.now()
            keys = self.source.poll(now)
            for j, k in enumerate(keys):
                if self._screen_key(k, "examples", "examples", onset, ready, forms.CONTINUE_KEYS) and screen.handle(k):
                    for rest in keys[j + 1:]:
                        self._discard(rest, "examples", "examples", "pressed after the screen was answered")
                    return
            if not keys:
                step = now + 0.005
                due = self.source.next_due_s()
                if self.clock.name != "real" and due is not None and due > step:
                    step = due
                self.clock.sleep_until(step)

    # ------------------------------------------------------------------ trials
    def _targets_for(self, video) -> Any:
        if video.id not in self._targets:
            self._targets[video.id] = _read_targets(video.targets)
        return self._targets[video.id]

    def _composer(self, display: str, fps: float, levels=()) -> Callable:
        """The composer of display level ``display`` of the protocol (its mode, its pipeline) at the extra
        factors' ``levels``."""
        level = self.protocol.display(display)
        pipeline, flicker = self._trial_pipeline(display, levels)
        return frame_composer(level.mode, pipeline, flicker, fps=fps, size=self.display.video_area, fit_only=True)

    def _unseen(self) -> bool:
        """Whether the videos go undrawn: ``draw_videos=False``, the virtual clock, SDL's dummy driver and no
        screenshots (nobody and nothing can see them)."""
        return (not self.draw_videos and self.clock.name == "virtual" and not self.config.screenshots_dir
                and getattr(self.display, "driver", "") == "dummy")

    def _calibration_sha(self) -> str:
        if not hasattr(self, "_cal_sha"):
            self._cal_sha = sha256_file(self.sset.calibration)
        return self._cal_sha

    def _frames(self, video, display_mode: str, levels=()) -> interfaces.Frames:
        """The trial's frames: none when nobody sees them (:meth:`_unseen`: one black frame of the composed
        size), from the shared frame cache, or composed now (:class:`FrameSource`).

        The cache (``run_session(frame_cache=)``) serves only the virtual clock, where no frame is ever
        dropped and so every trial of a video composes the same frames (:mod:`study.frame_cache`).
        """
        compose = self._composer(display_mode, video.fps, levels)
        if self._unseen():
            # the composed frame's shape, from one blank pair of the calibration's sizes (nothing decoded)
            (W, H), (w, h) = self._pipeline.visible_size, self._pipeline.ir_size
            shape = compose(0, np.zeros((H, W, 3), np.uint8), np.zeros((h, w), np.uint8)).shape
            return UnseenFrames(video.frames, shape)
        if self.frame_cache is not None and self.clock.name == "virtual":
            # the level's own pipeline and flicker (a level may carry fusion settings of its own)
            level = self.protocol.display(display_mode)
            pipeline, flicker = self._trial_pipeline(display_mode, levels)
            key = self.frame_cache.key(
                visible=video.visible, ir=video.ir, n_frames=video.frames, display=display_mode, fps=video.fps,
                area=tuple(self.display.video_area), fusion=(level.mode, flicker.on_s, flicker.off_s),
                calibration=self._calibration_sha(), ir_input=repr(self.sset.ir_input_settings()),
                pipeline=repr((pipeline.threshold, pipeline.alpha, pipeline.hue_deg)))
            cached = self.frame_cache.frames(key, visible=video.visible, ir=video.ir, n_frames=video.frames,
                                             compose=compose)
            if cached is not None:
                return cached
        return FrameSource(video.visible, video.ir, compose=compose, n_frames=video.frames,
                           reserve_cpu=self.clock.name != "virtual")

    def trial(self, phase: str, spec: dict, *, trial_no: int, pass_no: int | None) -> None:
        key = trial_key(phase, trial_no, pass_no)
        if key in self.responded:
            return
        video = self.sset.video(spec["video_id"])
        attempt = self.attempts.get(key, 0) + 1
        base = {"phase": phase, "trial": trial_no, "pass": pass_no, "attempt": attempt, "video_id": video.id}
        ids = {k: v for k, v in base.items() if k != "phase"}
        if attempt > 1:
            self.event("trial_interrupted", **dict(base, attempt=attempt - 1),
                       detail="resumed: the video is shown again from its start")
        # the extra factors' levels of this trial (an unknown or missing level: an error naming it)
        levels = self.protocol.factor_levels(spec.get("factors")) if self.protocol.factors or "factors" in spec else ()
        factor_columns = {f.key: lv.key for f, lv in zip(self.protocol.factors, levels)}
        self.attempts[key] = attempt
        self.progress(phase=phase, trial=trial_no, **{"pass": pass_no}, attempt=attempt, video_id=video.id)
        pitches = self.protocol.task(spec["task"]).pitches
        # the one list of post-video questions (the protocol's [screens.post_video]): those of this task
        asked = self.protocol.screens.post_video_for(spec["task"], len(pitches))
        ctx = TrialContext(phase=phase, trial=trial_no, training_pass=pass_no, video_id=video.id,
                           number=video.number, display=spec["display"], task=spec["task"], fps=video.fps,
                           frames=video.frames, targets=self._targets_for(video),
                           tones=tuple(dict(t) for t in spec["tones"]),
                           questions=tuple((q.key, q.max) for q in asked if q.new_column),
                           pitches=pitches,
                           target_keys=tuple((k.kind, k.keys) for k in self.protocol.targets.kinds),
                           factors=tuple(factor_columns.items()))
        screens = self.protocol.screens
        title, paras = forms.tone_announcement(screens, pitches)
        self.text_screen(f"announce_{spec['task']}", phase, title, paras, hint=screens.announce_hint, **ids)
        self.source.on_video(ctx)
        self.screen(f"video_{spec['display']}", phase, **ids)
        frames = self._frames(video, spec["display"], levels)
        events = self.logs["events"]
        try:
            display = UnseenVideoDisplay(self.display) if self._unseen() else self.display
            res = play_video(display=display, clock=self.clock, keys=self.source, frames=frames, fps=video.fps,
                             n_frames=video.frames, log=lambda row: events.write(dict(base, **row)), sink=self.sink,
                             tones=ctx.tones, confirmation_s=self.config.confirmation_s,
                             confirmations=self.protocol.targets.confirmations,
                             marking_keys=self.protocol.targets.marking_keys,
                             on_start=self.source.on_video_start,
                             screenshot_name="_".join((f"video_{spec['display']}", *factor_columns.values())),
                             abort_keys=self.abort_keys, limits=TimingLimits(self.config.max_dropped_fraction,
                                                                        self.config.max_late_periods))
        finally:
            frames.close()
            self.source.on_video_end()
        if res.aborted:
            self.sink.cancel()
            raise SessionAborted()
        timing = res.timing
        self._timing.append({"phase": phase, "trial": trial_no, "pass": pass_no, "attempt": attempt,
                             "video_id": video.id, **timing})
        self.session.update(timing=self._timing)
        onsets = list(res.tone_onsets)
        for pitch, t in self.sink.poll_onsets():  # a tone the sink reported after the last flip
            onsets.append((pitch, t))
            events.write(dict(base, t_s=t, event="tone_onset", video_t_s=t - res.start_s, detail=pitch))
        events.sync()
        presented = collections.Counter(p for p, _ in onsets)
        tones_presented = {"high": presented.get("high", 0), "low": presented.get("low", 0)}
        self.source.on_post_video(ctx, tones_presented)
        # a column the protocol does not ask after this task stays empty
        answers: dict[str, int | None] = dict.fromkeys(POST_VIDEO_COLUMNS + screens.post_video_columns)
        for question in asked:
            q = forms.NumberQuestion(f"post_video:{question.key}", question.text, max_value=question.max,
                                     title=screens.post_video_title, texts=screens.forms)
            self.source.on_number(question.key)
            self._run_form(q, phase, **ids)
            answers[question.key] = q.value
        self.logs["responses"].write(dict(
            run=self.config.run, phase=phase, trial=trial_no, attempt=attempt, video_id=video.id,
            number=video.number, display=spec["display"], task=spec["task"], **factor_columns, t_s=self.clock.now(),
            frames_shown=timing["frames_shown"], frames_dropped=timing["frames_dropped"],
            late_max_ms=round(timing["late_max_ms"], 3), timing_ok=int(timing["timing_ok"]),
            **{"pass": pass_no}, **answers))
        self.responded.add(key)

    def training(self) -> None:
        if self.done.study_begun:
            return  # the study had begun: training is over
        repeats = list(self.done.training_repeats)  # the answers of passes before a resume
        pass_no = 1
        while True:
            specs = self.schedule["training"] if pass_no == 1 else training_pass(self.schedule, pass_no, self.sset,
                                                                                 protocol=self.protocol)
            for spec in specs:
                self.trial("training", spec, trial_no=int(spec["index"]), pass_no=pass_no)
            if len(repeats) >= pass_no:
                again = bool(repeats[pass_no - 1])
            elif not self.protocol.repeat_offer:
                again = False  # the protocol offers no repeat (training.repeat_offer = false)
            else:
                self.progress(phase="training", item="repeat", **{"pass": pass_no})
                self.source.on_repeat_offer(pass_no)
                offer = forms.repeat_item(self.protocol.screens)
                form = forms.ChoiceQuestion(offer, title=self.protocol.screens.repeat_title,
                                            texts=self.protocol.screens.forms)
                self._run_form(form, "training", **{"pass": pass_no})
                again = form.answer.answer == offer.options[0]
                repeats.append(again)
                self.session.update(training_repeats=repeats)
            if not again:
                return
            pass_no += 1

    # ------------------------------------------------------------------ the whole session
    def run(self) -> None:
        screens = self.protocol.screens
        self.form_item(forms.consent_item(screens))
        pre = forms.questionnaire_items(screens, "pre_training")
        if not any((i.form, i.item) in self.answered for i in pre):
            self.progress(phase="instructions")
            pages = screens.instruction_pages
            n = 1
            while n <= len(pages):  # Backspace pages back (Appendix A: "you may refer back to them")
                forward = self.text_screen(f"instructions_{n}", "instructions",
                                           screens.forms.page_title.format(title=screens.instructions_title, n=n,
                                                                           count=len(pages)),
                                           pages[n - 1], can_go_back=n > 1, series=pages)
                n = n + 1 if forward else n - 1
        for item in pre:
            self.form_item(item)
        if not self.done.trials_begun:
            self.examples()
        self.training()
        for spec in self.schedule["trials"]:
            self.trial("study", spec, trial_no=int(spec["position"]), pass_no=None)
        for item in forms.questionnaire_items(screens, "followup"):
            self.form_item(item)
        self.progress(phase="thanks")
        self.text_screen("thanks", "thanks", screens.thanks_title, screens.thanks_text, hint=screens.thanks_hint)

    def finish(self, status: str) -> None:
        if status not in STATUSES:
            raise ValueError(status)
        try:
            if status == "aborted":
                self.event("abort", phase=self.session.data.get("progress", {}).get("phase", ""),
                           detail="experimenter abort key")
            if status in ("completed", "aborted"):
                self.event("session_end", phase="thanks" if status == "completed" else "", detail=status)
        finally:
            errors: list[OSError] = []
            for log in self.logs.values():
                try:
                    log.close()
                except OSError as exc:  # a full disk: every row written so far is kept
                    errors.append(exc)
            try:
                self.session.update(status=status, ended_at=_now_iso())
            except OSError as exc:  # the old session.json stays whole (atomic replace); resume accepts it
                errors.append(exc)
            if errors:
                raise errors[0]
            if self.config.show_progress:
                print(timing_summary(self._timing, limits=(self.config.max_dropped_fraction,
                                                           self.config.max_late_periods)),
                      file=sys.stderr, flush=True)

    def close_devices(self) -> None:
        for closer in (getattr(self.sink, "close", None), getattr(getattr(self, "source", None), "close", None),
                       getattr(self.display, "close", None),
                       getattr(self.reserve, "release", None), getattr(self.lock, "release", None)):
            if closer is not None:
                try:
                    closer()
                except Exception:  # closing must not hide the session's own error
                    pass


def _refused(form, key: KeyInput) -> bool:
    """Whether a question form (not a text page) would refuse ``key`` (an Enter on an empty field): tried on a copy."""
    if isinstance(form, forms.TextScreen):
        return False
    return not copy.deepcopy(form).handle(key)


def timing_summary(timing: list[dict], *, limits: tuple[float, float]) -> str:
    """The end-of-session lines for the experimenter: frames dropped, largest lateness, trials past the limits."""
    if not timing:
        return "wisar run: timing: no video was played to its end"
    shown = sum(t["frames_shown"] for t in timing)
    dropped = sum(t["frames_dropped"] for t in timing)
    late = max(t["late_max_ms"] for t in timing)
    bad = [t for t in timing if not t["timing_ok"]]
    lines = [f"wisar run: timing: {len(timing)} videos, {shown} frames shown, {dropped} dropped, "
             f"max lateness {late:.1f} ms; {len(bad)} trial(s) past the limits (more than "
             f"{100 * limits[0]:g} % dropped or a frame more than {limits[1]:g} periods late)"]
    for t in bad:
        lines.append(f"wisar run:   {t['phase']} trial {t['trial']}" + (f" pass {t['pass']}" if t["pass"] else "")
                     + f" ({t['video_id']}): " + "; ".join(t["failed"]))
    if bad:
        lines.append("wisar run:   these trials are marked timing_ok=0 in responses.csv; 'wisar analyze' leaves "
                     "them out unless --include-timing-failures")
    return "\n".join(lines)


def target_descriptions(stimulus_set: StimulusSet) -> dict[str, str]:
    """The set's own example-screen labels: manifest.json ``target_descriptions`` {variant: text} (optional).

    Raises
    ------
    InputError
        If the field is there but not an object of strings.
    """
    try:
        manifest = json.loads(Path(stimulus_set.manifest_path).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}
    d = manifest.get("target_descriptions", {}) if isinstance(manifest, dict) else {}
    if not isinstance(d, dict) or not all(isinstance(k, str) and isinstance(v, str) and v.strip()
                                          for k, v in d.items()):
        raise InputError(f"{stimulus_set.manifest_path}: 'target_descriptions' must be an object mapping a "
                         f"target variant to its label text, e.g. {{\"white_blanket\": \"a person under a "
                         f"white blanket\"}}; got {d!r}")
    return dict(d)


def example_images(stimulus_set: StimulusSet, pipeline: FramePipeline, *, margin: float = 1.5, min_px: int = 64,
                   descriptions: dict[str, str] | None = None,
                   targets: Targets | None = None, screens: Screens | None = None) -> list[tuple[str, np.ndarray]]:
    """Crops of one target of each kind of the protocol (``targets``; None: the preset's person and red
    circle) from the set's videos: visible and combined view.

    Training videos are searched (so study targets are not shown in
    advance; study videos only if no training video has the kind). For each
    kind a target detectable in both videos is preferred (its combined crop
    shows the heat overlay), then the largest box, cropped with ``margin`` times its size around it
    (at least ``min_px`` pixels). Labels: :func:`target_label` (``descriptions``: the set's own,
    :func:`target_descriptions`; a target with no variant: the kind's ``example`` words), then the
    protocol's ``screens.examples`` lines (``screens``; None: the preset's).

    Returns
    -------
    list of (label, image)
        BGR uint8 crops (H, W, 3); empty for a kind that no video contains.
    """
    targets = preset_targets() if targets is None else targets
    screens = read_protocol().screens if screens is None else screens
    labels = {k.kind: k.example for k in targets.kinds}  # a target with no variant (real footage)
    out: list[tuple[str, np.ndarray]] = []
    groups = [list(stimulus_set.training_videos), list(stimulus_set.study_videos)]
    for kind in targets.kind_names:
        best = None  # (score, video, row) over the training videos, else the study videos
        for videos in groups:
            for v in videos:
                t = _read_targets(v.targets)
                t = t[t["kind"] == kind]
                if t.empty:
                    continue
                # prefer a target seen in both videos, so the combined crop shows the overlay; then the largest
                score = (t["detectable_in"] == "both") * 1e9 + t["w"] * t["h"]
                idx = score.idxmax()
                if best is None or score[idx] > best[0]:
                    best = (float(score[idx]), v, t.loc[idx])
            if best is not None:
                break
        if best is None:
            continue
        _, v, row = best
        from stimuli.video import open_capture

        cap, _ = open_capture(v.visible)  # a video file or a folder of numbered frames
        cap.set(cv2.CAP_PROP_POS_FRAMES, int(row["frame"]))
        ok, vis = cap.read()
        cap.release()
        vis = vis if ok else None
        ir_frames = iter_ir_frames(v.ir, start=int(row["frame"]))  # 8- or 16-bit video, or a frame folder
        ir = next(ir_frames, None)
        ir_frames.close()
        if vis is None or ir is None:
            continue
        ir_grey = cv2.cvtColor(ir, cv2.COLOR_BGR2GRAY) if ir.ndim == 3 else ir
        fused = pipeline.fused(vis, ir_grey)
        cx, cy = row["x"] + row["w"] / 2, row["y"] + row["h"] / 2
        half = max(min_px / 2, margin * max(row["w"], row["h"]))
        h, w = vis.shape[:2]
        x0, x1 = int(max(0, cx - half)), int(min(w, cx + half))
        y0, y1 = int(max(0, cy - half)), int(min(h, cy + half))
        label = target_label(kind, str(row.get("variant", "") or ""), default=labels[kind],
                             descriptions=descriptions)
        out.append((f"{label}\n{screens.examples_visible}", vis[y0:y1, x0:x1].copy()))
        out.append((f"{label}\n{screens.examples_combined}", fused[y0:y1, x0:x1].copy()))
    return out


#: Example-screen labels of the synthetic sets' target variants (stimuli.synthetic.terrain.VARIANTS).
VARIANT_LABELS = {"white_blanket": "a person under a white blanket", "dark_warm": "a person in dark clothes, warm",
                  "dark_cold": "a person in dark clothes, cooled off", "red_warm": "a red circle, warm",
                  "red_cold": "a red circle, cooled off"}


def target_label(kind: str, variant: str, *, default: str, descriptions: dict[str, str] | None = None) -> str:
    """The examples screen's label of a target: the set's description of its variant, else the synthetic
    variants' (:data:`VARIANT_LABELS`), else the variant's own words when they name the kind ("person_in_smoke":
    "Person in smoke"), else the kind with the variant ("A red circle (blue tarp)") (capitalised)."""
    text = (descriptions or {}).get(variant) or VARIANT_LABELS.get(variant)
    words = variant.replace("_", " ").strip()
    if text is None and words and default.split()[-1] in words.split():  # "a person": "person in smoke"
        text = words
    elif text is None:
        text = default + (f" ({words})" if words else "")
    return text[0].upper() + text[1:]


def _decide_resume(folder: Path, cfg: SessionConfig) -> bool:
    """Whether this start resumes: from ``--resume`` and what the run folder holds (never a wedged folder).

    A folder without session.json is either a failed start with no data
    (``restartable``: it is cleared and the run starts afresh, with or
    without ``--resume``) or has data but lost its session.json
    (``resumable``: session.json is rebuilt from schedule.json and the
    session resumed, with or without ``--resume``). Either is said on stderr.
    """
    state = run_folder_state(folder)
    if state == "absent":
        if cfg.resume:
            raise InputError(f"{folder}: no session to resume (the folder does not exist); "
                             f"start run {cfg.run} without --resume")
        return False
    if state == "session":
        return cfg.resume  # False: prepare() refuses to start over an existing session
    if state == "restartable":
        print(f"wisar run: {folder} has no session.json and no recorded data (an earlier start failed before "
              f"the first screen); clearing it and starting run {cfg.run} afresh", file=sys.stderr)
        return False
    print(f"wisar run: {folder} has data but no valid session.json; rebuilding session.json from schedule.json "
          f"and resuming run {cfg.run}", file=sys.stderr)
    return True


def _rebuilt_session(folder: Path, run: int) -> SessionFile:
    """A session.json for a ``resumable`` folder that lost it (status ``interrupted``).

    A damaged session.json is kept beside it as ``session.json.damaged`` (never deleted).
    """
    if session_json_damaged(folder / "session.json"):
        os.replace(folder / "session.json", folder / "session.json.damaged")
    sf = SessionFile(folder / "session.json", {
        "run": run, "status": "interrupted", "software_version": __version__, "started_at": None,
        "ended_at": None, "rebuilt": {"at": _now_iso(), "why": "session.json was missing; rebuilt from "
                                      "schedule.json and the data files"}})
    sf.save()
    return sf


def _set_content(sset: StimulusSet) -> dict:
    return set_identity(sset)


def _disk_stop(runner: "_Runner", exc: OSError, *, started: bool = True) -> InputError:
    """The one line for a session stopped by a failing disk, saying what was kept and how to go on."""
    where = getattr(exc, "filename", None) or runner.folder
    cfg = runner.config
    if runner.session is None or runner.folder is None or not runner.folder.is_dir():
        return os_error(exc, where)
    what, todo = errno_text(exc)
    fix = "free some space on that disk" if exc.errno in (errno.ENOSPC, errno.EDQUOT) else f"fix the disk ({todo})"
    status = runner.session.data.get("status")
    opts = "".join(f" --{k} {v}" for k, v, default in (("agent", cfg.agent, "human"),
                                                        ("clock", cfg.clock, "real"), ("audio", cfg.audio, "auto"))
                   if v != default)
    if not started:
        how = "could not start (no participant screen was shown)"
    elif status == "interrupted":
        how = "stopped as interrupted with every row written so far kept"
    else:
        how = "stopped with every row written so far kept (session.json could not be updated)"
    return InputError(f"{where}: cannot write it: {what}; the session {how} in {runner.folder}; {fix}, then "
                      f"continue it with 'wisar run --run {cfg.run} --set {cfg.set_path} --sessions "
                      f"{cfg.sessions_dir}{opts} --resume'")


def run_session(config: SessionConfig, *, agent: interfaces.Agent | None = None,
                frame_cache: FrameCache | None = None, draw_videos: bool = True) -> Path:
    """Run (or resume) one session and return its folder ``sessions_dir/run-NNNN``.

    Parameters
    ----------
    config : SessionConfig
    agent : study.interfaces.Agent or None
        None: a person at the keyboard. Otherwise the agent plays the
        participant through the real forms and presentation loop.
    frame_cache : study.frame_cache.FrameCache or None
        With the virtual clock, take each video's composed frames from this
        cache (composed there by the first session that shows it) instead of
        composing them in every session; the session's files are the same
        either way. Not recorded in session.json (it changes no result).
    draw_videos : bool
        False: when nobody can see the videos (the virtual clock, SDL's dummy
        video driver, no screenshots) their frames are neither decoded,
        composed nor drawn: the presentation loop runs as always (its waits,
        flips, key, tone and timing rows, on the virtual clock's times) with
        one black frame and a display whose ``draw_frame`` and ``flip`` do
        nothing during the video. The session's files are the same either
        way; not recorded in session.json. Forms and text screens are drawn
        as always.

    Returns
    -------
    Path
        The session folder; its session.json ``status`` is ``completed`` or
        ``aborted``.

    Raises
    ------
    InputError
        Bad input (set fails ``wisar check``, missing video, display or audio
        cannot open, run folder exists without ``resume``), before any
        participant screen and before the folder is created.
    KeyboardInterrupt
        Ctrl+C or SIGTERM; the session is marked ``interrupted`` (resume it).
    """
    runner = _Runner(config, agent=agent, frame_cache=frame_cache, draw_videos=draw_videos)
    old_term = None
    if threading.current_thread() is threading.main_thread():
        def _term(signum, frame):
            raise KeyboardInterrupt(f"signal {signum}")
        old_term = signal.signal(signal.SIGTERM, _term)
    try:
        try:
            runner.prepare()
            runner.open_data()
        except BaseException as exc:
            runner.close_devices()
            if isinstance(exc, OSError):
                raise _disk_stop(runner, exc, started=False) from None
            raise
        status = "interrupted"
        disk_error: OSError | None = None
        try:
            runner.run()
            status = "completed"
        except SessionAborted:
            status = "aborted"
        except OSError as exc:  # a full or failing disk mid-session: stop as interrupted, keep what is written
            disk_error = exc
            if runner.reserve is not None:
                runner.reserve.release()  # room to write session.json once more
        finally:
            try:
                runner.finish(status)
            except OSError as exc:
                if disk_error is None:
                    disk_error = exc
            finally:
                runner.close_devices()
        if disk_error is not None:
            raise _disk_stop(runner, disk_error) from None
        return runner.folder
    finally:
        if old_term is not None:
            signal.signal(signal.SIGTERM, old_term)
