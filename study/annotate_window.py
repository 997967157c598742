"""The ``wisar annotate`` window (pygame; display layer): step, scrub and play a pair, draw target boxes.

Layout (:func:`layout`): the visible frame fills the left part, the raw IR
frame and the help/status text the right column, a timeline the bottom
(click or drag on it to scrub; key frames are ticks, spans bars). Every
action has a key (:data:`HELP`, shown on screen; H hides it). The model and
the files are :mod:`study.annotate`; this module only turns events into its
calls and draws.
"""

from __future__ import annotations

import copy
import os
import sys
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from wisar_common.errors import InputError
from study.annotate import (KIND_PRESETS, AnnotateConfig, Annotation, PairSource, Target, TrackingCancelled,
                            propose_ir, track_target)
from study.display import import_pygame, use_shared_memory_surface

HELP = (
    ("Left/Right", "previous / next frame"),
    ("Down/Up", "10 frames back / on"),
    ("PgDn/PgUp", "1 s back / on"),
    ("Home/End", "first / last frame"),
    ("G nnn Enter", "go to frame nnn"),
    ("Space", "play / pause"),
    (", / .", "previous / next key"),
    ("mouse drag", "box here (key frame)"),
    ("right click", "select target under it"),
    ("N", "new target (next box)"),
    ("Tab", "select next target"),
    ("K", "next kind (protocol's)"),
    ("B / E", "next / typed variant"),
    ("[ / ]", "enters / leaves here"),
    ("I / T", "fill linear / tracker"),
    ("P", "IR hot? (detectable)"),
    ("V", "visible by eye yes/no"),
    ("X", "delete key frame here"),
    ("Shift+X", "delete target"),
    ("U / Ctrl+Z", "undo"),
    ("S", "save targets CSV"),
    ("Q / close", "save and quit"),
    ("Esc Esc", "quit, do not save"),
    ("H", "hide / show help"),
)

RIGHT_W = 330
TIMELINE_H = 44
COLOURS = [(255, 210, 0), (0, 220, 255), (255, 90, 200), (120, 255, 120), (255, 140, 60), (170, 140, 255)]


@dataclass(frozen=True)
class Layout:
    """Where things are in the window, pixels: visible frame rect (x, y, w, h) and its scale, IR rect, timeline."""

    visible: tuple[int, int, int, int]
    scale: float
    ir: tuple[int, int, int, int]
    text_y: int
    timeline: tuple[int, int, int, int]

    def to_image(self, pos: tuple[float, float]) -> tuple[float, float]:
        """Window pixel -> visible-frame pixel."""
        x, y, _, _ = self.visible
        return ((pos[0] - x) / self.scale, (pos[1] - y) / self.scale)

    def to_window(self, xy: tuple[float, float]) -> tuple[float, float]:
        """Visible-frame pixel -> window pixel."""
        x, y, _, _ = self.visible
        return (x + xy[0] * self.scale, y + xy[1] * self.scale)


def layout(window_size: tuple[int, int], visible_size: tuple[int, int], ir_size: tuple[int, int]) -> Layout:
    """The window's layout for frames of these sizes (pure; tests use it to aim the mouse)."""
    from study.display import fit_rect

    W, H = window_size
    vx, vy, vw, vh = fit_rect(visible_size, (W - RIGHT_W, H - TIMELINE_H))
    scale = vw / visible_size[0]
    iw = RIGHT_W - 10
    ih = max(1, int(round(iw * ir_size[1] / ir_size[0])))
    ih = min(ih, H // 3)
    ix, iy, iw2, ih2 = fit_rect(ir_size, (iw, ih))
    return Layout(visible=(vx, vy, vw, vh), scale=scale, ir=(W - RIGHT_W + 5 + ix, 5 + iy, iw2, ih2),
                  text_y=ih + 12, timeline=(0, H - TIMELINE_H, W - RIGHT_W, TIMELINE_H))


class _Job:
    """A long operation running off the event loop (the tracker): its progress, result and cancel flag."""

    def __init__(self, what: str, target_id: str) -> None:
        self.what, self.target_id = what, target_id
        self.cancel = threading.Event()
        self.started = time.monotonic()
        self.finished: float | None = None
        self.done = self.total = 0
        self.result = None
        self.error: str | None = None
        self.cancelled = False
        self.thread: threading.Thread | None = None

    def set_progress(self, done: int, total: int) -> None:
        self.done, self.total = done, total

    def status(self) -> str:
        pct = 100 * self.done / self.total if self.total else 0
        return f"{self.what}: {self.done} of {self.total} frames ({pct:.0f} %), Esc cancels"


class AnnotateWindow:
    """The annotation window over a :class:`PairSource` and an :class:`Annotation`.

    Parameters
    ----------
    source : PairSource
    annotation : Annotation
    targets_path : path-like
        Where S and Q save.
    pipeline : stimuli.fusion.FramePipeline or None
        The set's calibration, for mapping boxes into the IR (None: P is refused).
    config : AnnotateConfig
    size : (int, int)
        Window size, pixels.
    title : str
    """

    def __init__(self, source: PairSource, annotation: Annotation, targets_path: str | Path, *, pipeline=None,
                 config: AnnotateConfig = AnnotateConfig(), size: tuple[int, int] = (1280, 720),
                 title: str = "wisar annotate") -> None:
        use_shared_memory_surface()  # flips through X11 shared memory, not software OpenGL
        pygame = import_pygame()

        self.pg = pygame
        try:
            pygame.display.init()
            pygame.font.init()
            self.surface = pygame.display.set_mode(tuple(int(v) for v in size))
        except pygame.error as exc:
            raise InputError(f"cannot open the display (SDL_VIDEODRIVER={os.environ.get('SDL_VIDEODRIVER', '')}): "
                             f"{exc}; run it in a desktop session, or set SDL_VIDEODRIVER=dummy for a test") from None
        pygame.display.set_caption(title)
        pygame.key.set_repeat(300, 40)
        self.size = self.surface.get_size()
        self.source, self.ann, self.config = source, annotation, config
        self.path = Path(targets_path)
        self.pipeline = pipeline
        self.lay = layout(self.size, source.visible_size, source.ir_size)
        self.font = pygame.font.SysFont("dejavusansmono,monospace", 12)
        self.frame = 0
        self.selected: Target | None = annotation.targets[0] if annotation.targets else None
        self.new_kind = annotation.kinds[0]
        self.playing = False
        self.show_help = True
        self.message = f"{len(annotation.targets)} targets loaded" if annotation.targets else \
            "no targets yet: drag a box around a target"
        self.drag: tuple[tuple[int, int], tuple[int, int]] | None = None
        self.mode: str | None = None  # "goto" / "variant" text entry
        self.typed = ""
        self.esc_armed = False
        self.running = True
        self._last_play = time.monotonic()
        self.last_render_ms = 0.0
        self.job: _Job | None = None  # the long operation running off the event loop (the tracker), if any
        self._held: set[int] = set()  # keys down now (a KEYDOWN of one of them is the key repeating)
        self._repeatable = {pygame.K_LEFT, pygame.K_RIGHT, pygame.K_UP, pygame.K_DOWN, pygame.K_PAGEUP,
                            pygame.K_PAGEDOWN}
        self._texts: dict[tuple[str, tuple], object] = {}
        # frames decoded and scaled for the window, ahead of the current one by a read-ahead thread,
        # so a step forward only blits (the decode of a 1920x1080 frame alone takes 10-30 ms)
        self._prepared: OrderedDict[int, tuple[np.ndarray, np.ndarray]] = OrderedDict()
        self._prep_lock = threading.Lock()
        self._prep_done = threading.Condition(self._prep_lock)
        self._in_progress: int | None = None
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._ahead = threading.Thread(target=self._read_ahead, name="annotate-read-ahead", daemon=True)
        self._ahead.start()

    # ------------------------------------------------------------------ state
    @property
    def n_frames(self) -> int:
        return self.ann.n_frames

    def seek(self, frame: int) -> None:
        self.frame = int(min(max(0, frame), self.n_frames - 1))
        self._wake.set()

    #: frames prepared ahead of the current one (0: none, every step decodes in the main thread)
    READ_AHEAD = 8

    def _read_ahead(self) -> None:
        while not self._stop.is_set():
            self._wake.wait(0.5)
            self._wake.clear()
            base = self.frame
            for f in range(base + 1, min(self.n_frames, base + 1 + self.READ_AHEAD)):
                if self._stop.is_set() or self.frame != base:
                    break
                with self._prep_lock:
                    if f in self._prepared:
                        continue
                    self._in_progress = f
                try:
                    pair = self._prepare(f)
                except (InputError, cv2.error):
                    pair = None
                with self._prep_lock:
                    self._in_progress = None
                    if pair is not None:
                        self._store_locked(f, pair)
                    self._prep_done.notify_all()
                if pair is None:
                    break

    def _edit(self) -> None:
        self.ann.checkpoint()

    # ------------------------------------------------------------------ events
    def handle(self, ev) -> None:
        pg = self.pg
        if ev.type == pg.QUIT:
            # closing the window keeps the work: save first (if that fails, stay open and say why)
            if self.job is not None:  # a tracker running: stopped, its boxes not applied
                self.job.cancel.set()
                self.finish_job(wait=True)
            if not self.ann.changed or self.save():
                self.running = False
            else:
                self.message += " (Esc Esc quits without saving)"
        elif ev.type == pg.KEYDOWN:
            repeat = ev.key in self._held  # a key held down: only stepping and typing repeat, never an action
            self._held.add(ev.key)
            if repeat and self.mode is None and ev.key not in self._repeatable:
                return
            if self.job is not None and self.mode is None and not self._key_during_job(ev):
                return
            self._key(ev)
        elif ev.type == pg.KEYUP:
            self._held.discard(ev.key)
        elif self.job is not None and ev.type in (pg.MOUSEBUTTONDOWN, pg.MOUSEBUTTONUP) and \
                not self._in(self.lay.timeline, ev.pos):
            self.drag = None
            self.message = f"{self.job.status()} (boxes can be drawn when it is done)"
        elif ev.type == pg.MOUSEBUTTONDOWN:
            self._mouse_down(ev)
        elif ev.type == pg.MOUSEMOTION:
            if self.drag is not None:
                self.drag = (self.drag[0], ev.pos)
            elif ev.buttons and ev.buttons[0] and self._in(self.lay.timeline, ev.pos):
                self._scrub(ev.pos)
        elif ev.type == pg.MOUSEBUTTONUP and ev.button == 1 and self.drag is not None:
            start, _ = self.drag
            self.drag = None
            self._finish_box(start, ev.pos)

    def _key_during_job(self, ev) -> bool:
        """While a long operation runs: Esc cancels it, stepping and H work, every other key waits (False)."""
        pg = self.pg
        if ev.key == pg.K_ESCAPE:
            self.job.cancel.set()
            self.message = f"{self.job.what}: cancelling"
            return False
        if ev.key in self._repeatable or ev.key in (pg.K_HOME, pg.K_END, pg.K_h, pg.K_SPACE):
            return True
        self.message = f"{self.job.status()}; wait for it before that key"
        return False

    @staticmethod
    def _in(rect, pos) -> bool:
        x, y, w, h = rect
        return x <= pos[0] < x + w and y <= pos[1] < y + h

    def _scrub(self, pos) -> None:
        x, _, w, _ = self.lay.timeline
        self.seek(round((pos[0] - x) / max(1, w - 1) * (self.n_frames - 1)))

    def _mouse_down(self, ev) -> None:
        if ev.button == 1 and self._in(self.lay.visible, ev.pos):
            self.drag = (ev.pos, ev.pos)
        elif ev.button == 1 and self._in(self.lay.timeline, ev.pos):
            self._scrub(ev.pos)
        elif ev.button == 3 and self._in(self.lay.visible, ev.pos):
            x, y = self.lay.to_image(ev.pos)
            for t in self.ann.targets:
                b = t.box(self.frame)
                if b and b[0] - 3 <= x <= b[0] + b[2] + 3 and b[1] - 3 <= y <= b[1] + b[3] + 3:
                    self.selected = t
                    self.message = f"selected {t.target_id}"
                    return

    def _finish_box(self, a, b) -> None:
        (x0, y0), (x1, y1) = self.lay.to_image(a), self.lay.to_image(b)
        box = (min(x0, x1), min(y0, y1), abs(x1 - x0), abs(y1 - y0))
        if box[2] < 2 or box[3] < 2:
            self.message = "box too small (drag at least 2 pixels of the frame each way)"
            return
        if self.ann.clip(box) is None:
            self.message = "box outside the frame"
            return
        self._edit()
        if self.selected is None:
            self.selected = self.ann.new_target(self.new_kind)
        self.ann.set_key(self.selected, self.frame, box)
        b = self.selected.keys[self.frame]
        self.message = (f"{self.selected.target_id}: key frame {self.frame} at x={b[0]:.0f} y={b[1]:.0f} "
                        f"w={b[2]:.0f} h={b[3]:.0f}")

    def _key(self, ev) -> None:
        pg = self.pg
        k, mods = ev.key, ev.mod
        ctrl, shift = bool(mods & pg.KMOD_CTRL), bool(mods & pg.KMOD_SHIFT)
        if self.mode is not None:
            self._text_key(ev)
            return
        if k != pg.K_ESCAPE:
            self.esc_armed = False
        t = self.selected
        fps = self.source.fps or 30
        steps = {pg.K_RIGHT: 1, pg.K_LEFT: -1, pg.K_UP: 10, pg.K_DOWN: -10, pg.K_PAGEUP: int(round(fps)),
                 pg.K_PAGEDOWN: -int(round(fps))}
        if k in steps:
            self.seek(self.frame + steps[k])
        elif k == pg.K_HOME:
            self.seek(0)
        elif k == pg.K_END:
            self.seek(self.n_frames - 1)
        elif k == pg.K_SPACE:
            self.playing = not self.playing
            self._last_play = time.monotonic()
        elif k == pg.K_g:
            self.mode, self.typed = "goto", ""
        elif k in (pg.K_COMMA, pg.K_PERIOD) and t is not None:
            ks = sorted(t.keys)
            nxt = [f for f in ks if f > self.frame] if k == pg.K_PERIOD else [f for f in ks if f < self.frame]
            if nxt:
                self.seek(nxt[0] if k == pg.K_PERIOD else nxt[-1])
        elif (k == pg.K_z and ctrl) or k == pg.K_u:
            ok = self.ann.undo()
            if ok and self.selected is not None:
                ids = {x.target_id: x for x in self.ann.targets}
                self.selected = ids.get(self.selected.target_id)
            self.message = "undone" if ok else "nothing to undo"
        elif k == pg.K_n:
            self.selected = None
            self.message = f"new target: drag its box (kind {self.new_kind}; K changes it)"
        elif k == pg.K_TAB and self.ann.targets:
            i = self.ann.targets.index(t) if t in self.ann.targets else -1
            self.selected = self.ann.targets[(i + 1) % len(self.ann.targets)]
            self.message = f"selected {self.selected.target_id}"
        elif k == pg.K_k:
            if t is None:
                self.new_kind = self.ann.next_kind(self.new_kind)
                self.message = f"next new target: {self.new_kind}"
            else:
                self._edit()
                t.kind = self.ann.next_kind(t.kind)
                self.message = f"{t.target_id}: kind {t.kind}"
        elif k == pg.K_b and t is not None:
            self._edit()
            options = list(dict.fromkeys(list(KIND_PRESETS.get(t.kind, ()))
                                         + [x.variant for x in self.ann.targets if x.kind == t.kind])) or [t.kind]
            t.variant = options[(options.index(t.variant) + 1) % len(options)] if t.variant in options else options[0]
            self.message = f"{t.target_id}: variant {t.variant}"
        elif k == pg.K_e and t is not None:
            self.mode, self.typed = "variant", ""
        elif k == pg.K_LEFTBRACKET and t is not None:
            self._edit()
            t.set_enter(self.frame)
            self.message = f"{t.target_id}: enters the view at frame {self.frame}"
        elif k == pg.K_RIGHTBRACKET and t is not None:
            self._edit()
            t.set_leave(self.frame)
            self.message = f"{t.target_id}: leaves the view after frame {self.frame}"
        elif k == pg.K_i and t is not None:
            self._edit()
            t.fill, t.tracked = "linear", {}
            self.message = f"{t.target_id}: filled by linear interpolation between key frames"
        elif k == pg.K_t and t is not None:
            self._track(t)
        elif k == pg.K_p and t is not None:
            self._propose(t)
        elif k == pg.K_v and t is not None:
            self._edit()
            t.visible = True if t.visible is None else not t.visible  # not said yet -> yes -> no -> yes
            self.message = (f"{t.target_id}: visible by eye: {'yes' if t.visible else 'no'} -> detectable_in "
                            f"{_detectable(t)}")
        elif k == pg.K_x and t is not None:
            self._edit()
            if shift:
                self.ann.targets.remove(t)
                self.selected = None
                self.message = f"deleted target {t.target_id} (U undoes)"
            elif self.frame in t.keys:
                del t.keys[self.frame]
                t.tracked = {}
                self.message = f"{t.target_id}: key frame {self.frame} deleted"
            else:
                self.message = f"{t.target_id}: no key frame at {self.frame}"
        elif k == pg.K_s:
            self.save()
        elif k == pg.K_q:
            if self.save():
                self.running = False
        elif k == pg.K_ESCAPE:
            if not self.ann.changed or self.esc_armed:
                self.running = False
            else:
                self.esc_armed = True
                self.message = "unsaved changes: Esc again quits without saving, S saves"
        elif k == pg.K_h:
            self.show_help = not self.show_help

    def _text_key(self, ev) -> None:
        pg = self.pg
        if ev.key == pg.K_ESCAPE:
            self.mode = None
            self.message = "cancelled"
        elif ev.key in (pg.K_RETURN, pg.K_KP_ENTER):
            mode, text = self.mode, self.typed.strip()
            self.mode = None
            if mode == "goto" and text.isdigit():
                self.seek(int(text))
            elif mode == "variant" and text and self.selected is not None:
                if "," in text:
                    self.message = "a variant cannot contain a comma"
                    return
                self._edit()
                self.selected.variant = text
                self.message = f"{self.selected.target_id}: variant {text}"
        elif ev.key == pg.K_BACKSPACE:
            self.typed = self.typed[:-1]
        elif ev.unicode and ev.unicode.isprintable():
            if self.mode == "goto" and not ev.unicode.isdigit():
                return
            self.typed += ev.unicode

    def _track(self, t: Target) -> None:
        """Start the tracker on ``t`` in a worker thread: the window keeps drawing, shows its progress, Esc cancels."""
        if len(t.keys) < 1:
            self.message = f"{t.target_id}: draw a key frame first"
            return
        snapshot = copy.deepcopy(t)  # the worker reads its own copy; the result is applied in the event loop
        job = _Job(f"tracking {t.target_id}", t.target_id)

        def work() -> None:
            try:
                job.result = track_target(snapshot, self.source, search_px=self.config.search_px,
                                          progress=job.set_progress, cancelled=job.cancel.is_set)
            except TrackingCancelled:
                job.cancelled = True
            except (InputError, cv2.error) as exc:
                job.error = str(exc)
            finally:
                job.finished = time.monotonic()
                self._wake_loop()

        self.job = job
        job.thread = threading.Thread(target=work, name="annotate-track", daemon=True)
        job.thread.start()
        self.message = f"{job.what}: started (Esc cancels)"

    def _wake_loop(self) -> None:
        """Post an event so the event loop's wait returns at once (any thread)."""
        try:
            self.pg.event.post(self.pg.event.Event(self.pg.USEREVENT, job="done"))
        except Exception:  # the window may be closing: the loop's 100 ms wait finds the job anyway
            pass

    def finish_job(self, *, wait: bool = False) -> None:
        """Apply a finished background job (the tracker's boxes) in the event loop's thread; ``wait`` joins it."""
        job = self.job
        if job is None:
            return
        if wait and job.thread is not None:
            job.thread.join()
        if job.finished is None:
            return
        self.job = None
        took = job.finished - job.started
        if job.cancelled:
            self.message = (f"{job.what}: cancelled after {job.done} of {job.total} frames; nothing changed"
                            if job.total else f"{job.what}: cancelled; nothing changed")
            print(f"wisar annotate: {self.message}", file=sys.stderr, flush=True)
            return
        if job.error is not None:
            self.message = f"{job.what}: failed ({job.error}); nothing changed"
            return
        ids = {x.target_id: x for x in self.ann.targets}
        t = ids.get(job.target_id)
        if t is None:
            return
        self._edit()
        t.tracked = job.result
        t.fill = "track"
        self.message = f"{t.target_id}: tracked {len(t.tracked)} frames in {took:.1f} s (I: linear)"
        print(f"wisar annotate: {self.message}", file=sys.stderr, flush=True)  # the experimenter's log of long jobs

    def _propose(self, t: Target) -> None:
        if self.pipeline is None:
            self.message = "no calibration: cannot map boxes into the IR"
            return
        self._edit()
        hot, n_hot, n = propose_ir(t, self.source, self.pipeline, threshold=self.config.threshold,
                                   samples=self.config.samples, hot_fraction=self.config.hot_fraction)
        t.ir_hot = hot
        t.hot_frames = (n_hot, n)
        self.message = (f"{t.target_id}: IR above {self.config.threshold} in {n_hot}/{n} sampled frames -> "
                        f"{'hot' if hot else 'not hot'}; detectable_in {_detectable(t)} (V: visible by eye)")

    def save(self) -> bool:
        try:
            for t in self.ann.targets:
                if t.ir_hot is None and self.pipeline is not None:
                    hot, n_hot, n = propose_ir(t, self.source, self.pipeline, threshold=self.config.threshold,
                                               samples=self.config.samples, hot_fraction=self.config.hot_fraction)
                    t.ir_hot, t.hot_frames = hot, (n_hot, n)
            n = self.ann.save(self.path)
        except (InputError, OSError) as exc:
            self.message = f"NOT saved: {exc}"
            return False
        self.message = f"saved {n} rows to {self.path.name}"
        return True

    # ------------------------------------------------------------------ drawing
    def _prepare(self, frame: int) -> tuple[np.ndarray, np.ndarray]:
        """The frame pair decoded and scaled to the window: RGB arrays (thread-safe)."""
        vis, ir = self.source.get(frame)
        _, _, vw, vh = self.lay.visible
        # Halve with pyrDown (Gaussian, no aliasing) while the frame is more than twice the rect, then
        # INTER_LINEAR: INTER_AREA at a non-integer factor costs about 20x more (28 ms vs 1.4 ms for
        # 1920x1080 -> 937x527 here), too slow for a 50 ms step.
        while vis.shape[1] >= 2 * vw and vis.shape[0] >= 2 * vh:
            vis = cv2.pyrDown(vis)
        v = cv2.cvtColor(cv2.resize(vis, (vw, vh), interpolation=cv2.INTER_LINEAR), cv2.COLOR_BGR2RGB)
        _, _, iw, ih = self.lay.ir
        i = cv2.cvtColor(cv2.resize(ir, (iw, ih), interpolation=cv2.INTER_AREA), cv2.COLOR_GRAY2RGB)
        return v, i

    def _store_locked(self, frame: int, pair) -> None:
        self._prepared[frame] = pair
        self._prepared.move_to_end(frame)
        while len(self._prepared) > self.config.cache_frames:
            self._prepared.popitem(last=False)

    def _frame_surfaces(self):
        frame = self.frame
        with self._prep_lock:
            # the read-ahead thread is preparing this very frame: wait for it rather than do it twice
            while self._in_progress == frame and frame not in self._prepared:
                self._prep_done.wait(1.0)
            pair = self._prepared.get(frame)
        if pair is None:
            pair = self._prepare(frame)
            with self._prep_lock:
                self._store_locked(frame, pair)
        v, i = pair
        pg = self.pg
        # the surfaces share the arrays' memory: the caller keeps ``pair`` alive while it blits them
        return (pg.image.frombuffer(v.data, (v.shape[1], v.shape[0]), "RGB"),
                pg.image.frombuffer(i.data, (i.shape[1], i.shape[0]), "RGB"), pair)

    def _text(self, s: str, pos, colour=(235, 235, 235)) -> int:
        img = self._texts.get((s, colour))
        if img is None:
            img = self.font.render(s, True, colour)
            if len(self._texts) > 500:
                self._texts.clear()
            self._texts[(s, colour)] = img
        self.surface.blit(img, pos)
        return img.get_height()

    def render(self) -> None:
        pg = self.pg
        t0 = time.perf_counter()
        surf = self.surface
        surf.fill((20, 20, 20))
        vsurf, isurf, _keep = self._frame_surfaces()
        vx, vy, vw, vh = self.lay.visible
        surf.blit(vsurf, (vx, vy))
        surf.blit(isurf, self.lay.ir[:2])
        for n, t in enumerate(self.ann.targets):
            b = t.box(self.frame)
            if b is None:
                continue
            colour = COLOURS[n % len(COLOURS)]
            x0, y0 = self.lay.to_window(b[:2])
            rect = pg.Rect(int(round(x0)), int(round(y0)), max(1, int(round(b[2] * self.lay.scale))),
                           max(1, int(round(b[3] * self.lay.scale))))
            key = self.frame in t.keys
            pg.draw.rect(surf, colour, rect, 3 if key else 1)
            label = f"{t.target_id}{' KEY' if key else ''}{' *' if t is self.selected else ''}"
            self._text(label, (rect.x, max(0, rect.y - 15)), colour)
            if self.pipeline is not None:
                self._ir_box(b, colour)
        if self.drag is not None:
            (ax, ay), (bx, by) = self.drag
            pg.draw.rect(surf, (255, 255, 255), pg.Rect(min(ax, bx), min(ay, by), abs(bx - ax), abs(by - ay)), 1)
        self._timeline()
        self._panel()
        pg.display.flip()
        self.last_render_ms = 1000 * (time.perf_counter() - t0)

    def _ir_box(self, b, colour) -> None:
        pts = np.array([[b[0], b[1]], [b[0] + b[2], b[1] + b[3]]], float)
        ir = self.pipeline.ir_coordinates(pts)
        if not np.isfinite(ir).all():
            return
        ix, iy, iw, ih = self.lay.ir
        s = iw / self.source.ir_size[0]
        (x0, y0), (x1, y1) = ir.min(axis=0), ir.max(axis=0)
        self.pg.draw.rect(self.surface, colour, self.pg.Rect(int(ix + x0 * s), int(iy + y0 * s),
                                                             max(1, int((x1 - x0) * s)), max(1, int((y1 - y0) * s))), 1)

    def _timeline(self) -> None:
        pg = self.pg
        x, y, w, h = self.lay.timeline
        pg.draw.rect(self.surface, (45, 45, 45), pg.Rect(x, y, w, h))
        n = max(1, self.n_frames - 1)
        for i, t in enumerate(self.ann.targets):
            colour = COLOURS[i % len(COLOURS)]
            row = y + 4 + (i % 6) * 5
            for a, b in t.spans:
                pg.draw.line(self.surface, colour, (x + a * (w - 1) / n, row), (x + b * (w - 1) / n, row), 3)
            for f in t.keys:
                fx = x + f * (w - 1) / n
                pg.draw.line(self.surface, colour, (fx, row - 3), (fx, row + 5), 1)
        cx = x + self.frame * (w - 1) / n
        pg.draw.line(self.surface, (255, 255, 255), (cx, y), (cx, y + h), 2)
        fps = self.source.fps or 30
        self._text(f"frame {self.frame}/{self.n_frames - 1}  {self.frame / fps:7.2f} s"
                   f"{'  PLAYING' if self.playing else ''}", (x + 6, y + h - 16))

    def _panel(self) -> None:
        W = self.size[0]
        x = W - RIGHT_W + 8
        y = self.lay.text_y
        t = self.selected
        if t is None:
            y += self._text(f"selected: none (next box: new {self.new_kind})", (x, y))
        else:
            y += self._text(f"selected {t.target_id}: {t.kind}, {t.variant}", (x, y), (255, 230, 120))
            hot = "? (P)" if t.ir_hot is None else ("hot" if t.ir_hot else "not hot")
            if t.ir_hot is not None:
                hot += " (as loaded; P measures)" if t.hot_frames is None else f" {t.hot_frames[0]}/{t.hot_frames[1]}"
            eye = "? (V)" if t.visible is None else ("yes" if t.visible else "no")
            for line in _wrap(f"detectable_in {_detectable(t)}", 42):
                y += self._text(f"  {line}", (x, y))
            y += self._text(f"    IR {hot}, visible by eye {eye}", (x, y))
            spans = ", ".join(f"{a}-{b}" for a, b in t.spans) or "-"
            y += self._text(f"  in view {spans}; {len(t.keys)} keys; fill {t.fill}", (x, y))
        if self.mode is not None:
            y += self._text(f"{'go to frame' if self.mode == 'goto' else 'variant'}: {self.typed}_", (x, y),
                            (120, 255, 120))
        y += 4
        message = self.job.status() if self.job is not None and not self.job.cancel.is_set() else self.message
        lines = _wrap(message, 44)
        line_h = self.font.get_linesize()
        # the whole key list always shows: its lines close up, then the message is cut to what fits
        help_n = len(HELP) if self.show_help else 1
        room = self.size[1] - y - 10
        help_step = line_h if room - help_n * line_h >= line_h * len(lines) else max(11, line_h - 2)
        fit = max(1, (room - help_n * help_step) // line_h)
        if len(lines) > fit:
            lines = lines[:fit - 1] + [lines[fit - 1][:41] + "..."]
        for line in lines:
            y += self._text(line, (x, y), (255, 160, 120))
        y += 6
        if self.show_help:
            for key, what in HELP:
                self._text(f"{key:<12}{what}", (x, y), (170, 170, 170))
                y += help_step
        else:
            self._text("H: help", (x, y), (170, 170, 170))

    # ------------------------------------------------------------------ loop
    def step_play(self) -> None:
        if not self.playing:
            return
        now = time.monotonic()
        fps = self.source.fps or 30
        adv = int((now - self._last_play) * fps)
        if adv >= 1:
            self._last_play += adv / fps
            self.seek(self.frame + adv)
            if self.frame >= self.n_frames - 1:
                self.playing = False

    def run(self) -> None:
        """The event loop, until Q (saved), Esc or the window closes."""
        pg = self.pg
        clock = pg.time.Clock()
        self.render()
        while self.running:
            events = pg.event.get() if self.playing else [pg.event.wait(100)]
            for ev in events:
                if ev.type != pg.NOEVENT:
                    self.handle(ev)
            self.finish_job()
            self.step_play()
            if self.running:
                self.render()
            if self.playing:
                clock.tick(int(round(self.source.fps or 30)))

    def close(self) -> None:
        if self.job is not None:
            self.job.cancel.set()
            self.finish_job(wait=True)
        self._stop.set()
        self._wake.set()
        self._ahead.join(timeout=5)
        self.pg.display.quit()


def _detectable(t: Target) -> str:
    """``detectable_in`` as the panel shows it: the CSV's value, or what is still to be said."""
    if t.visible is None:
        return "not yet: V (visible by eye?)"
    return t.detectable_in or "neither (not hot, not visible): V or delete it"


def _wrap(text: str, width: int) -> list[str]:
    words, lines, cur = text.split(), [], ""
    for w in words:
        if cur and len(cur) + 1 + len(w) > width:
            lines.append(cur)
            cur = w
        else:
            cur = f"{cur} {w}".strip()
    if cur:
        lines.append(cur)
    return lines
