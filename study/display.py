"""The participant's window: the only module that imports pygame (lazily, inside :class:`Display`).

- :func:`fit_rect` and :func:`scale_to_window` (pure OpenCV/numpy) scale a
  video frame to the window keeping its aspect ratio (black borders); the
  presentation's decoding thread calls them so the main thread only blits.
- :class:`Display` opens the window (or fullscreen), draws text screens and
  forms (:class:`study.forms.FormView`), video frames with the confirmation
  text at the bottom, image screens (the target examples), reads key
  presses as :class:`study.forms.KeyInput`, and saves a PNG of every
  distinct screen when ``screenshots_dir`` is given.

Headless use (tests, simulation): ``SDL_VIDEODRIVER=dummy``.
"""

from __future__ import annotations

import dataclasses
import functools
import os
import re
import subprocess
import sys
from pathlib import Path
from typing import Sequence

import cv2
import numpy as np

from wisar_common.errors import InputError
from study.forms import FormView, KeyInput

BACKGROUND = (20, 20, 20)
FOREGROUND = (235, 235, 235)
DIM = (160, 160, 160)
HIGHLIGHT = (70, 110, 200)
WARNING = (255, 120, 90)
#: What surrounds a video frame (and the confirmation band): black, whatever screen came before.
VIDEO_BACKGROUND = (0, 0, 0)


def fit_rect(src_size: tuple[int, int], dst_size: tuple[int, int]) -> tuple[int, int, int, int]:
    """Largest rectangle of ``src_size``'s aspect ratio centred in ``dst_size``.

    Parameters
    ----------
    src_size, dst_size : (width, height), pixels.

    Returns
    -------
    (x, y, w, h) : int
        Top-left corner and size of the rectangle inside the destination.
    """
    sw, sh = src_size
    dw, dh = dst_size
    if sw <= 0 or sh <= 0 or dw <= 0 or dh <= 0:
        raise ValueError(f"sizes must be positive, got {src_size} and {dst_size}")
    scale = min(dw / sw, dh / sh)
    w = max(1, min(dw, int(round(sw * scale))))
    h = max(1, min(dh, int(round(sh * scale))))
    return (dw - w) // 2, (dh - h) // 2, w, h


def resize_frame(frame: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Scale ``frame`` to ``size`` = (width, height): halvings by ``INTER_AREA``, then ``INTER_LINEAR``.

    OpenCV's ``INTER_AREA`` is fast for an exact halving but slow for other
    factors (about 2.3-3 ms per frame for a 640x480 or 1280x480 frame into a
    window's video area, against 0.3-0.5 ms this way), so a shrink by more
    than 2 is done as exact halvings (each an average of 2x2 pixels, no
    aliasing) and the rest, a factor between 0.5 and 2, bilinearly (an odd
    size that cannot be halved is area-averaged, as before).
    """
    sw, sh = int(size[0]), int(size[1])
    h, w = frame.shape[:2]
    while 2 * sw <= w and 2 * sh <= h and w % 2 == 0 and h % 2 == 0:
        w, h = w // 2, h // 2
        frame = cv2.resize(frame, (w, h), interpolation=cv2.INTER_AREA)
    if (w, h) == (sw, sh):
        return np.ascontiguousarray(frame)
    # an odd size that still needs a shrink by 2 or more cannot be halved exactly: area-average it
    interp = cv2.INTER_AREA if 2 * sw <= w or 2 * sh <= h else cv2.INTER_LINEAR
    return cv2.resize(frame, (sw, sh), interpolation=interp)


def scale_to_window(frame: np.ndarray, window_size: tuple[int, int]) -> np.ndarray:
    """Scale a BGR frame (H, W, 3) uint8 to fill ``window_size`` = (width, height), keeping aspect.

    Returns a C-contiguous (height, width, 3) uint8 array, the frame centred
    on black, scaled with :func:`resize_frame`.
    """
    if frame.ndim == 2:
        frame = cv2.cvtColor(frame, cv2.COLOR_GRAY2BGR)
    h, w = frame.shape[:2]
    ww, wh = window_size
    x, y, sw, sh = fit_rect((w, h), (ww, wh))
    if (sw, sh) == (w, h) and (ww, wh) == (w, h):
        return np.ascontiguousarray(frame)
    out = np.zeros((wh, ww, 3), np.uint8)
    out[y:y + sh, x:x + sw] = resize_frame(frame, (sw, sh))
    return out


def fit_frame(frame: np.ndarray, area_size: tuple[int, int]) -> np.ndarray:
    """Scale a BGR (H, W, 3) or grey (H, W) uint8 frame to the largest size that fits ``area_size`` = (width, height).

    Unlike :func:`scale_to_window` there is no black padding: the display
    centres the result and puts the confirmation text right under it, at the
    same place relative to the video in both display methods. Scaled with
    :func:`resize_frame`; a frame already that size is returned as it is
    (C-contiguous).
    """
    if frame.ndim == 2:
        frame = cv2.cvtColor(frame, cv2.COLOR_GRAY2BGR)
    h, w = frame.shape[:2]
    _, _, sw, sh = fit_rect((w, h), area_size)
    if (sw, sh) == (w, h):
        return np.ascontiguousarray(frame)
    return resize_frame(frame, (sw, sh))


def with_divider(frame: np.ndarray, split_x: int, *, width_px: int, colour=(128, 128, 128)) -> np.ndarray:
    """Insert a vertical band of ``width_px`` columns at column ``split_x`` (between side-by-side panes).

    Parameters
    ----------
    frame : ndarray, (H, W, 3) uint8
    split_x : int
        First column of the right pane.

    Returns
    -------
    ndarray, (H, W + width_px, 3) uint8
    """
    h = frame.shape[0]
    band = np.empty((h, int(width_px), 3), np.uint8)
    band[:] = colour
    return np.ascontiguousarray(np.concatenate([frame[:, :split_x], band, frame[:, split_x:]], axis=1))


def confirmation_band_px(window_height: int) -> int:
    """Height of the band under the video that holds the confirmation text (10 % of the window, pixels)."""
    return max(30, int(round(window_height * 0.10)))


def _normalise_key(name: str) -> str:
    """pygame key names to the names study.forms uses (keypad digits and Enter as the main ones)."""
    m = re.fullmatch(r"\[(.)\]", name)
    if m:
        return m.group(1)
    return {"enter": "return", "keypad enter": "return"}.get(name, name)


#: Fonts tried first (pygame.font.match_font names), then fontconfig's choice for Chinese, then known paths.
CJK_FONT_NAMES = ("notosanscjksc", "notosanscjk", "notosanscjkjp", "sourcehansans", "sourcehanssanssc",
                  "wenquanyimicrohei", "wenquanyizenhei", "droidsansfallbackfull", "droidsansfallback")
CJK_FONT_PATHS = ("/usr/share/fonts/opentype/noto/NotoSansCJK-Regular.ttc",
                  "/usr/share/fonts/noto-cjk/NotoSansCJK-Regular.ttc",
                  "/usr/share/fonts/google-noto-cjk/NotoSansCJK-Regular.ttc",
                  "/System/Library/Fonts/PingFang.ttc", "C:/Windows/Fonts/msyh.ttc")
#: Characters a font must draw, each its own glyph, to be used: Latin with accents, Chinese, Japanese kana, Korean.
CJK_FONT_PROBE = "é漢か한"
NO_CJK_FONT_WARNING = ("wisar: warning: no font with Chinese/Japanese/Korean glyphs was found, so such text is "
                       "drawn as empty boxes (it is still stored right); install one, e.g. 'apt-get install "
                       "fonts-noto-cjk' (Debian/Ubuntu), 'dnf install google-noto-sans-cjk-fonts' (Fedora)")


@functools.lru_cache(maxsize=None)  # the fonts installed do not change while a program runs: looked up once
def find_text_font(pygame_font) -> str | None:
    """The path of a font that has the glyphs of :data:`CJK_FONT_PROBE`, or None (pygame's default font then).

    Parameters
    ----------
    pygame_font : module
        ``pygame.font``, initialised.
    """
    candidates = [pygame_font.match_font(n) for n in CJK_FONT_NAMES]
    try:  # fontconfig's own pick for Chinese text, where fontconfig is installed
        res = subprocess.run(["fc-match", "-f", "%{file}", "sans-serif:lang=zh"], capture_output=True, text=True,
                             timeout=10)
        candidates.append(res.stdout.strip() if res.returncode == 0 else None)
    except (OSError, subprocess.SubprocessError):
        pass
    candidates += list(CJK_FONT_PATHS)
    for path in dict.fromkeys(c for c in candidates if c):
        if not os.path.isfile(path):
            continue
        try:
            font = pygame_font.Font(path, 20)
        except (OSError, RuntimeError):  # not a font SDL_ttf reads (pygame.error is a RuntimeError)
            continue
        if has_glyphs(font, CJK_FONT_PROBE):
            return path
    return None


def has_glyphs(font, chars: str) -> bool:
    """Whether ``font`` (a ``pygame.font.Font``) draws each of ``chars`` as its own glyph, not as the missing-glyph box.

    Checked on the bitmaps: SDL_ttf gives a missing character the font's
    box glyph and metrics (``Font.metrics`` is None only for characters past
    every table), so characters drawn alike are missing.
    """
    import pygame

    seen = set()
    for c in chars:
        metrics = font.metrics(c)[0]
        if metrics is None:
            return False
        surf = font.render(c, False, (255, 255, 255), (0, 0, 0))
        seen.add((surf.get_size(), pygame.image.tobytes(surf, "RGB")))
    return len(seen) == len(chars)


def use_shared_memory_surface() -> None:
    """Make SDL draw the next window's surface through X11 shared memory, unless the lab chose otherwise.

    SDL 2 on X11 otherwise backs a window surface with a texture of an
    OpenGL renderer; without a GPU (Xvfb, Mesa's software rasteriser) that
    turns every flip into a texture upload, a software GL draw and a swap:
    measured 14.9-18.9 ms per 1920x1080 present against 0.71-0.77 ms this
    way, with the X server's own work the same (``benchmarks/present_path.py``,
    docs/study.md "Timing"). Sets ``SDL_FRAMEBUFFER_ACCELERATION=0`` when it is
    not set; call it before the window is made. session.json records the
    value in force.
    """
    os.environ.setdefault("SDL_FRAMEBUFFER_ACCELERATION", "0")


def import_pygame():
    """``import pygame`` for a window: the support prompt hidden, and without setuptools' ``pkg_resources``.

    pygame's ``pkgdata`` imports ``pkg_resources`` when it can, only to open its own font file (the
    default font) through it; the import costs 0.1-0.15 s at every window's start, and pygame's fallback
    opens the same file from pygame's folder. So ``pkg_resources`` is hidden while pygame is imported
    (left as it was when something already imported it, and importable again afterwards).

    Returns
    -------
    module
        ``pygame``.
    """
    os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
    hidden = "pkg_resources" not in sys.modules
    if hidden:
        sys.modules["pkg_resources"] = None  # an import of it raises ImportError: pygame takes its fallback
    try:
        import pygame
    finally:
        if hidden and sys.modules.get("pkg_resources", 0) is None:
            del sys.modules["pkg_resources"]
    return pygame


def describe_display(display) -> dict:
    """What session.json and the rig check's report record of a window (``study.interfaces.Display``).

    Returns ``{"driver", "size": [w, h], "framebuffer_acceleration"}`` (docs/formats.md).
    """
    return {"driver": display.driver, "size": list(display.size),
            "framebuffer_acceleration": display.framebuffer_acceleration}


class Display:
    """The participant's window.

    Parameters
    ----------
    size : (width, height)
        Window size in pixels (ignored with ``fullscreen``: the screen's size).
    fullscreen : bool
    screen_size : (width, height)
        The screen size a fullscreen window takes under SDL's dummy driver
        (headless screenshots show the lab's layout; default 1920x1080). A
        real display's fullscreen window always takes the screen's own size.
    screenshots_dir : path-like or None
        Save ``<name>.png`` of each distinct screen here (once per name).
    title : str

    Raises
    ------
    InputError
        If the display cannot be opened (no X server, bad driver).
    """

    def __init__(self, *, size: tuple[int, int] = (1280, 720), fullscreen: bool = False,
                 screenshots_dir: str | os.PathLike | None = None, title: str = "wisar-fusion user study",
                 screen_size: tuple[int, int] = (1920, 1080)) -> None:
        use_shared_memory_surface()
        try:
            pygame = import_pygame()
        except ImportError as exc:  # pragma: no cover - pygame is a dependency
            raise InputError(f"pygame is not installed ({exc}); run 'pip install pygame'") from None
        self._pg = pygame
        try:
            pygame.display.init()
            pygame.font.init()
            if fullscreen and pygame.display.get_driver() == "dummy":
                self.surface = pygame.display.set_mode(tuple(int(v) for v in screen_size))
            elif fullscreen:
                self.surface = pygame.display.set_mode((0, 0), pygame.FULLSCREEN)
            else:
                self.surface = pygame.display.set_mode(tuple(int(v) for v in size))
        except pygame.error as exc:
            driver = os.environ.get("SDL_VIDEODRIVER", "(default)")
            raise InputError(f"cannot open the display (SDL_VIDEODRIVER={driver}): {exc}; on a lab machine "
                             f"check that a desktop session is running; for a headless run set "
                             f"SDL_VIDEODRIVER=dummy") from None
        pygame.display.set_caption(title)
        pygame.key.set_repeat()  # no auto-repeat: one press, one event
        pygame.key.start_text_input()  # TEXTINPUT events: accented and CJK text typed into the forms
        self._text_of_last_key = ""  # the text of the last KEYDOWN, which its TEXTINPUT repeats
        if fullscreen:
            pygame.mouse.set_visible(False)
        self.size = self.surface.get_size()
        self.screenshots_dir = Path(screenshots_dir) if screenshots_dir else None
        if self.screenshots_dir:
            self.screenshots_dir.mkdir(parents=True, exist_ok=True)
        self._shots: set[str] = set()
        self._fonts: dict[int, object] = {}
        self._wrapped: dict[tuple[str, object, int], tuple[str, ...]] = {}
        #: the font file text is drawn with (one with CJK glyphs), or None: pygame's default (no CJK)
        self.font_path = find_text_font(pygame.font)
        self._font_scale = 1.0
        if self.font_path is None:
            print(NO_CJK_FONT_WARNING, file=sys.stderr, flush=True)
        else:  # Latin text as wide as in pygame's default font, so lines wrap and pages fit as before
            sample = "The quick brown fox jumps over the lazy dog 0123456789"
            self._font_scale = pygame.font.Font(None, 100).size(sample)[0] / pygame.font.Font(
                self.font_path, 100).size(sample)[0]
        self._text_cache: dict[tuple[str, int, tuple], object] = {}
        self._series_px: dict[tuple, int] = {}
        self._ink_mid: dict[int, int] = {}
        self.driver = pygame.display.get_driver()
        #: SDL_FRAMEBUFFER_ACCELERATION as the window was made ("0": X11 shared memory, the default here)
        self.framebuffer_acceleration = os.environ.get("SDL_FRAMEBUFFER_ACCELERATION", "")
        self._modifier_keys = {getattr(pygame, n) for n in (
            "K_LCTRL", "K_RCTRL", "K_LSHIFT", "K_RSHIFT", "K_LALT", "K_RALT", "K_LMETA", "K_RMETA",
            "K_LSUPER", "K_RSUPER", "K_CAPSLOCK", "K_NUMLOCK", "K_MODE", "K_SCROLLOCK") if hasattr(pygame, n)}
        self._frame_rect: tuple[int, int, int, int] | None = None
        self._confirm_rect: tuple[int, int, int, int] | None = None

    @property
    def video_area(self) -> tuple[int, int]:
        """(width, height) a video frame may take: the window minus the confirmation band at the bottom."""
        w, h = self.size
        return w, h - confirmation_band_px(h)

    # ------------------------------------------------------------ input
    def poll_keys(self, t_s: float, *, uncertainty_s: float = 0.0) -> list[KeyInput]:
        """Read pending key presses, stamped with session time ``t_s`` (± ``uncertainty_s`` before it).

        Closing the window gives ``KeyInput("quit")``. With Ctrl or Alt held
        the name is prefixed (``"ctrl+shift+q"``). Modifier keys pressed on
        their own (Ctrl, Shift, Alt, Super, Caps Lock, ...) are not key presses
        and give nothing.
        """
        pg = self._pg
        out = []
        for ev in pg.event.get():
            if ev.type == pg.QUIT:
                out.append(KeyInput(key="quit", t_s=t_s, uncertainty_s=uncertainty_s, source="sdl"))
            elif ev.type == pg.KEYDOWN:
                if ev.key in self._modifier_keys:
                    continue
                name = _normalise_key(pg.key.name(ev.key))
                mods = ev.mod
                char = getattr(ev, "unicode", "") or ""
                if mods & (pg.KMOD_CTRL | pg.KMOD_ALT):
                    prefix = ("ctrl+" if mods & pg.KMOD_CTRL else "") + ("alt+" if mods & pg.KMOD_ALT else "") \
                        + ("shift+" if mods & pg.KMOD_SHIFT else "")
                    name = prefix + name
                    char_typed = ""  # AltGr's character comes as its own TEXTINPUT: kept
                else:
                    char_typed = char
                self._text_of_last_key = char_typed
                out.append(KeyInput(key=name, char=char, t_s=t_s, uncertainty_s=uncertainty_s, source="sdl"))
            elif ev.type == pg.TEXTINPUT:
                # SDL sends a key's text as TEXTINPUT right after its KEYDOWN; text with no key of its own
                # (accented letters from a dead key or a keymap without them, CJK from an input method) comes
                # only this way: one KeyInput per character, named by the character itself
                text = ev.text
                if self._text_of_last_key and text == self._text_of_last_key:
                    self._text_of_last_key = ""
                    continue
                self._text_of_last_key = ""
                out += [KeyInput(key=c, char=c, t_s=t_s, uncertainty_s=uncertainty_s, source="sdl")
                        for c in text if c.isprintable()]
        return out

    def post_key(self, key: str, char: str = "") -> None:
        """Put a key press on the event queue as if typed (any thread may call it; benchmarks use it)."""
        pg = self._pg
        code = pg.key.key_code(key)
        pg.event.post(pg.event.Event(pg.KEYDOWN, key=code, mod=0, unicode=char, scancode=0))

    def post_text(self, text: str) -> None:
        """Put text on the event queue as SDL's TEXTINPUT, as an input method or a keymap without the keys sends it."""
        self._pg.event.post(self._pg.event.Event(self._pg.TEXTINPUT, text=text))

    # ------------------------------------------------------------ drawing
    def _font(self, px: int):
        """The text font at ``px``: :func:`find_text_font`'s, scaled so Latin text is as wide as pygame's default font's."""
        f = self._fonts.get(px)
        if f is None:
            if self.font_path is None:
                f = self._pg.font.Font(None, px)
            else:
                f = self._pg.font.Font(self.font_path, max(6, int(round(px * self._font_scale))))
            self._fonts[px] = f
        return f

    def _wrap(self, text: str, font, width: int) -> list[str]:
        """``text`` broken at spaces into lines of at most ``width`` pixels in ``font`` (a longer word alone).

        Remembered by (text, font, width): a form is laid out at every redraw, for each font size tried
        until it fits, and measuring each line word by word was a seventh of a simulated session's time.
        """
        key = (text, font, width)
        known = self._wrapped.get(key)
        if known is None:
            if len(self._wrapped) > 4096:  # a session's texts are a few hundred; a typed answer adds one per key
                self._wrapped.clear()
            known = self._wrapped[key] = tuple(self._measure_wrap(text, font, width))
        return list(known)

    def _measure_wrap(self, text: str, font, width: int) -> list[str]:
        lines: list[str] = []
        for para in text.split("\n"):
            words = para.split(" ")
            line = ""
            for word in words:
                trial = f"{line} {word}" if line else word
                if font.size(trial)[0] <= width or not line:
                    line = trial
                else:
                    lines.append(line)
                    line = word
            lines.append(line)
        return lines

    def _layout(self, view: FormView, px: int) -> tuple[list[tuple[str, int, tuple, int, bool]], int]:
        """Lines of a form as (text, font px, colour, indent, highlighted) and the total height."""
        w, _ = self.size
        margin = w // 20
        width = w - 2 * margin
        items: list[tuple[str, int, tuple, int, bool]] = []
        title_px = int(px * 1.5)
        if view.title:
            items.append((view.title, title_px, FOREGROUND, 0, False))
            items.append(("", px // 2, FOREGROUND, 0, False))
        body = self._font(px)
        for p in view.paragraphs:
            for line in self._wrap(p, body, width):
                items.append((line, px, FOREGROUND, 0, False))
            items.append(("", px // 2, FOREGROUND, 0, False))
        for i, opt in enumerate(view.options):
            for j, line in enumerate(self._wrap(f"{i + 1}.  {opt}", body, width - px * 2)):
                items.append((line, px, FOREGROUND, px if j == 0 else px * 3, view.selected == i))
        if view.show_text:
            items.append(("", px // 2, FOREGROUND, 0, False))
            if view.text_label:
                items.append((view.text_label, px, DIM, 0, False))
            for line in self._wrap(view.text + "_", body, width - px):
                items.append((line, px, (255, 255, 160), px, False))
        elif view.text_reserved:  # the box's place is kept while it is hidden: nothing moves when it opens
            items += [("", px // 2, FOREGROUND, 0, False), ("", px, FOREGROUND, 0, False),
                      ("", px, FOREGROUND, 0, False)]
        # the warning line's place is always reserved, so the form never jumps when it appears or goes
        items.append(("", px // 2, FOREGROUND, 0, False))
        items.append((view.message, px, WARNING, 0, False))
        if view.hint:
            items.append(("", px, FOREGROUND, 0, False))
            items.append((view.hint, px, DIM, 0, False))
        height = sum(int(s * 1.25) for _, s, _, _, _ in items)
        return items, height

    def _ink_middle(self, px: int) -> int:
        """Rows from the top of a rendered line to the middle of its letters (cap top to descender), pixels."""
        mid = self._ink_mid.get(px)
        if mid is None:
            surf = self._font(px).render("Hg", True, (255, 255, 255), (0, 0, 0))
            rows = np.nonzero(self._pg.surfarray.array3d(surf)[..., 0].max(axis=0) > 127)[0]
            mid = self._ink_mid[px] = int(rows.min() + rows.max()) // 2 if rows.size else surf.get_height() // 2
        return mid

    def _fit_px(self, view: FormView) -> int:
        """The font size of a form: h / 26 pixels, less for a long page (Appendix A) until it fits 92 % of the window."""
        h = self.size[1]
        px = max(14, h // 26)
        _, height = self._layout(view, px)
        while height > h * 0.92 and px > 12:
            px -= 1
            _, height = self._layout(view, px)
        return px

    def draw_form(self, view: FormView) -> None:
        """Draw a text screen or form and show it (flip); screenshot ``view.name`` once."""
        pg = self._pg
        w, h = self.size
        px = self._fit_px(view)
        if view.series:  # a page of a series: the size at which its longest page fits
            key = (view.series, view.title, view.hint)
            if key not in self._series_px:
                self._series_px[key] = min(self._fit_px(dataclasses.replace(view, paragraphs=p, series=()))
                                           for p in view.series)
            px = min(px, self._series_px[key])
        items, _ = self._layout(view, px)
        self.surface.fill(BACKGROUND)
        self._frame_rect = self._confirm_rect = None  # the next video frame clears all of this screen
        margin_x = w // 20
        y = h // 30  # top-aligned: a page keeps its place however its content changes
        for text, size, colour, indent, highlighted in items:
            lh = int(size * 1.25)
            if text:
                surf = self._font(size).render(text, True, colour)
                if highlighted:
                    top = y + self._ink_middle(size) - lh // 2  # centred on the letters, whatever the font
                    pg.draw.rect(self.surface, HIGHLIGHT, (margin_x + indent - 8, top, surf.get_width() + 16, lh))
                self.surface.blit(surf, (margin_x + indent, y))
            y += lh
        pg.display.flip()
        self.screenshot(view.name)

    def draw_images(self, name: str, title: str, images: Sequence[tuple[str, np.ndarray]], hint: str) -> None:
        """A screen of labelled images in one row (BGR uint8 arrays), e.g. the target examples."""
        pg = self._pg
        w, h = self.size
        self.surface.fill(BACKGROUND)
        self._frame_rect = self._confirm_rect = None  # the next video frame clears all of this screen
        px = max(14, h // 26)
        t = self._font(int(px * 1.5)).render(title, True, FOREGROUND)
        self.surface.blit(t, ((w - t.get_width()) // 2, h // 20))
        n = max(1, len(images))
        cell_w = (w - w // 10) // n
        # every crop at one scale (so targets compare in size): the largest at which each fits its cell,
        # upscaled at most 4x (smoothly, INTER_CUBIC), at most 45 % of the window high
        cell_h = int(h * 0.45)
        top = h // 20 + int(px * 3)
        scale = min([4.0] + [min((cell_w - 20) / img.shape[1], cell_h / img.shape[0]) for _, img in images])
        for i, (label, img) in enumerate(images):
            x0 = w // 20 + i * cell_w
            ih, iw = img.shape[:2]
            sw, sh = max(1, int(round(iw * scale))), max(1, int(round(ih * scale)))
            x, y = (cell_w - 20 - sw) // 2, cell_h - sh  # bottom-aligned: each label sits right under its image
            scaled = cv2.resize(img, (sw, sh), interpolation=cv2.INTER_CUBIC if sw > iw else cv2.INTER_AREA)
            if scaled.ndim == 2:
                scaled = cv2.cvtColor(scaled, cv2.COLOR_GRAY2BGR)
            scaled = np.ascontiguousarray(scaled)
            surf = pg.image.frombuffer(scaled.tobytes(), (sw, sh), "BGR")
            self.surface.blit(surf, (x0 + 10 + x, top + y))
            for j, line in enumerate(self._wrap(label, self._font(px), cell_w - 20)):
                ls = self._font(px).render(line, True, FOREGROUND)
                self.surface.blit(ls, (x0 + (cell_w - ls.get_width()) // 2, top + cell_h + 10 + j * int(px * 1.25)))
        hs = self._font(px).render(hint, True, DIM)
        self.surface.blit(hs, ((w - hs.get_width()) // 2, h - 2 * px))
        pg.display.flip()
        self.screenshot(name)

    def draw_frame(self, frame: np.ndarray, *, confirmation: str | None = None) -> None:
        """Blit a BGR frame (H, W, 3) uint8 and the confirmation text; does not flip.

        A window-sized frame (:func:`scale_to_window`) fills the window and the
        text sits at its bottom. A smaller frame (:func:`fit_frame` to
        :attr:`video_area`) is centred in the video area and the text goes
        right under it, in the band that no video covers: the same place
        relative to the video whatever the display method. The presentation
        loop calls :meth:`flip` at the frame's time.
        """
        pg = self._pg
        fh, fw = frame.shape[:2]
        w, h = self.size
        surf = pg.image.frombuffer(frame.data if frame.flags.c_contiguous else frame.tobytes(), (fw, fh), "BGR")
        if (fw, fh) == (w, h):
            rect = (0, 0, fw, fh)
        else:
            aw, ah = self.video_area
            rect = ((w - fw) // 2, max(0, (ah - fh) // 2), fw, fh)
        if rect != self._frame_rect:  # a new layout, or a text/image screen before: clear all it left
            self.surface.fill(VIDEO_BACKGROUND)
            self._frame_rect = rect
        elif self._confirm_rect is not None:
            self.surface.fill(VIDEO_BACKGROUND, self._confirm_rect)
        self._confirm_rect = None
        self.surface.blit(surf, rect[:2])
        if confirmation:
            key = (confirmation, 0, ())
            text = self._text_cache.get(key)
            if text is None:
                text = self._text_cache[key] = self._font(max(18, h // 18)).render(confirmation, True, (255, 255, 255))
            tw, th = text.get_size()
            if rect[3] == h:  # full-window frame: the text has to go on the video
                x, y = (w - tw) // 2, h - th - h // 40
            else:
                x, y = (w - tw) // 2, min(h - th - 6, rect[1] + rect[3] + 6 + h // 100)
            box = (x - 12, y - 6, tw + 24, th + 12)
            pg.draw.rect(self.surface, VIDEO_BACKGROUND, box)
            self.surface.blit(text, (x, y))
            self._confirm_rect = box

    def frame_and_text_rects(self) -> tuple[tuple[int, int, int, int] | None, tuple[int, int, int, int] | None]:
        """(x, y, w, h) of the last video frame drawn and of its confirmation box (None if none); for tests."""
        return self._frame_rect, self._confirm_rect

    def flip(self) -> None:
        self._pg.display.flip()

    def screenshot(self, name: str) -> Path | None:
        """Save the current window as ``screenshots_dir/<name>.png`` the first time ``name`` is seen."""
        if not self.screenshots_dir or name in self._shots:
            return None
        self._shots.add(name)
        safe = re.sub(r"[^A-Za-z0-9_.-]+", "_", name)
        path = self.screenshots_dir / f"{safe}.png"
        from wisar_common.outputs import atomic_file

        with atomic_file(path, option="--screenshots") as tmp:  # never half a PNG, even on a full disk
            self._pg.image.save(self.surface, str(tmp))
        return path

    def close(self) -> None:
        self._pg.display.quit()
