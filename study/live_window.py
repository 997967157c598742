"""The ``wisar live`` window: the only other place besides :mod:`study.display` and the annotation
window that imports pygame (inside :class:`LiveWindow`).

It draws what :class:`stimuli.live.app.LiveApp` renders: the frame scaled to the window keeping its
aspect (:func:`study.display.fit_rect`, :func:`study.display.resize_frame`), a red frame and label
over a stopped stream's frozen picture, the status line at the bottom and the help overlay; and
hands key presses to the app. Drawing happens on this (the main) thread only; reading, the lag
estimate and the refinement run on the app's threads.
"""

from __future__ import annotations

import os
import time

from wisar_common.errors import InputError
from study.display import fit_rect, import_pygame, resize_frame, use_shared_memory_surface

STATUS_BG = (0, 0, 0)
STATUS_FG = (235, 235, 235)
STOPPED = (230, 40, 40)


class LiveWindow:
    """The window.

    Parameters
    ----------
    size : (width, height)
        Window size, pixels (the screen's with ``fullscreen``).
    fullscreen : bool
    title : str
        The window title (X11 class ``wisar``: ``xdotool search --class wisar`` finds it).
    """

    def __init__(self, *, size: tuple[int, int] = (1920, 1080), fullscreen: bool = False,
                 title: str = "wisar live") -> None:
        use_shared_memory_surface()
        pygame = import_pygame()  # the window's library, loaded only when a window opens

        self._pg = pygame
        self._size = tuple(int(v) for v in size)
        try:
            pygame.display.init()
            pygame.font.init()
            self._open(fullscreen)
        except pygame.error as exc:
            raise InputError(f"cannot open the window (SDL_VIDEODRIVER="
                             f"{os.environ.get('SDL_VIDEODRIVER', '(default)')}): {exc}; run it in a desktop "
                             f"session (DISPLAY set)") from None
        pygame.display.set_caption(title)
        pygame.key.set_repeat(300, 60)  # held arrows keep stepping the threshold / opacity
        self.fullscreen = fullscreen
        px = max(14, self.surface.get_height() // 48)
        self._font = pygame.font.Font(None, int(px * 1.3))
        self._status_h = int(px * 1.8)
        self._text_cache: dict = {}

    def _open(self, fullscreen: bool) -> None:
        pg = self._pg
        if fullscreen and pg.display.get_driver() != "dummy":
            self.surface = pg.display.set_mode((0, 0), pg.FULLSCREEN)
        else:
            self.surface = pg.display.set_mode(self._size)
        self.size = self.surface.get_size()

    def set_fullscreen(self, on: bool) -> None:
        if on != self.fullscreen:
            self._open(on)
            self.fullscreen = on

    def keys(self) -> list[str]:
        """Key presses since the last call, as pygame key names (``"shift+f"`` with Shift); ``"quit"`` on close."""
        pg = self._pg
        out = []
        for ev in pg.event.get():
            if ev.type == pg.QUIT:
                out.append("quit")
            elif ev.type == pg.KEYDOWN:
                name = pg.key.name(ev.key)
                if ev.unicode in ("?", "+"):
                    name = ev.unicode
                elif ev.mod & pg.KMOD_SHIFT and len(name) == 1:
                    name = f"shift+{name}"
                out.append(name)
        return out

    def _text(self, text: str, colour=STATUS_FG):
        key = (text, colour)
        surf = self._text_cache.get(key)
        if surf is None:
            if len(self._text_cache) > 256:
                self._text_cache.clear()
            surf = self._text_cache[key] = self._font.render(text, True, colour)
        return surf

    def draw(self, frame, info: dict, help_lines=None) -> None:
        """Blit the frame fitted above the status line, the stopped marks, the status line, the help; flip."""
        pg = self._pg
        w, h = self.size
        area = (w, h - self._status_h)
        fh, fw = frame.shape[:2]
        x, y, dw, dh = fit_rect((fw, fh), area)
        img = resize_frame(frame, (dw, dh))
        surf = pg.image.frombuffer(img.data, (dw, dh), "BGR")
        self.surface.fill((0, 0, 0))
        self.surface.blit(surf, (x, y))
        stopped = info.get("stopped") or []
        if stopped:
            split = info.get("split_x")
            boxes = []
            for name in stopped:
                if split is not None:  # side by side: mark the half of the stopped stream
                    sx = x + int(round(split * dw / fw))
                    boxes.append((name, (x, y, sx - x, dh) if name == "visible" else (sx, y, x + dw - sx, dh)))
                else:
                    boxes.append((name, (x, y, dw, dh)))
            for k, (name, box) in enumerate(boxes):
                pg.draw.rect(self.surface, STOPPED, box, width=6)
                label = self._text(f"{name} STOPPED - frozen frame, reconnecting", STOPPED)
                self.surface.fill((0, 0, 0), (box[0] + 12, box[1] + 12 + k * 40, label.get_width() + 12,
                                              label.get_height() + 8))
                self.surface.blit(label, (box[0] + 18, box[1] + 16 + k * 40))
        status = self._text(info.get("status", ""))
        self.surface.fill(STATUS_BG, (0, h - self._status_h, w, self._status_h))
        self.surface.blit(status, (10, h - self._status_h + (self._status_h - status.get_height()) // 2))
        if help_lines:
            lines = [self._text(f"{k:>14}   {v}") for k, v in help_lines]
            bw = max(s.get_width() for s in lines) + 40
            lh = lines[0].get_height() + 6
            bh = lh * len(lines) + 30
            bx, by = (w - bw) // 2, max(0, (h - bh) // 2)
            shade = pg.Surface((bw, bh))
            shade.set_alpha(215)
            shade.fill((10, 10, 10))
            self.surface.blit(shade, (bx, by))
            for k, s in enumerate(lines):
                self.surface.blit(s, (bx + 20, by + 15 + k * lh))
        pg.display.flip()

    def close(self) -> None:
        self._pg.display.quit()


def run_window(app, *, size: tuple[int, int], fullscreen: bool, duration_s: float | None,
               clock=time.monotonic) -> str:
    """Show the live display until q / Esc / the window closes / ``duration_s``; returns why it ended."""
    from stimuli.live.view import HELP

    win = LiveWindow(size=size, fullscreen=fullscreen)
    end = None if duration_s is None else clock() + duration_s
    reason = "duration reached"
    try:
        while True:
            for k in win.keys():
                if k in ("quit", "q", "escape"):
                    return "closed by the viewer"
                app.key(k)
            win.set_fullscreen(app.settings.fullscreen)
            if end is not None and clock() >= end:
                return reason
            # wake on a new frame; at least 5 times a second for keys and the stopped mark
            app.wait(0.2)
            out = app.render()
            if out is None:
                continue
            frame, info = out
            win.draw(frame, info, HELP if app.settings.help else None)
            app.flipped(clock())
    finally:
        win.close()
