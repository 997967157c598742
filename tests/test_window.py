"""The participant's window headless (SDL's dummy driver): what it draws around videos, text typed through
SDL's own events, the font's CJK glyphs, the forms' limits and messages.

The same checks in a real X11 window are in tests/test_xvfb_runner.py.
"""

from __future__ import annotations

import numpy as np
import pytest

from study import forms
from tests.helpers import thesis_screens as TS
from study.forms import FreeTextQuestion, KeyInput

TYPED = "Café ü 漢 ok"


@pytest.fixture
def display(tmp_path):
    from study.display import Display

    d = Display(size=(1280, 720), screenshots_dir=tmp_path / "shots")
    yield d
    d.close()


def _surface(display) -> np.ndarray:
    """The window as (H, W, 3) uint8 RGB."""
    import pygame

    return np.ascontiguousarray(pygame.surfarray.array3d(display.surface).transpose(1, 0, 2))


def _type_as_x11_does(display, text: str) -> None:
    """What SDL queues for ``text`` typed on an X11 keyboard (seen with xdotool in Xvfb): an ASCII key gives a
    KEYDOWN and a TEXTINPUT of the same text; a character with no key in the keymap only a TEXTINPUT."""
    for c in text:
        if c.isascii():
            display.post_key("space" if c == " " else c.lower(), c)
        display.post_text(c)


def test_accented_and_cjk_text_typed_through_sdl_events_comes_back_from_the_form(display):
    form = FreeTextQuestion(TS.FOLLOWUP[-1])
    _type_as_x11_does(display, TYPED)
    keys = display.poll_keys(1.0)
    assert [k.char for k in keys] == list(TYPED)  # one press per character: none lost, none doubled
    for k in keys + [KeyInput("return", "\r")]:
        form.handle(k)
    assert form.answer.text == TYPED


def test_an_input_method_s_text_of_several_characters_is_one_key_per_character(display):
    display.post_text("漢字")
    display.post_key("z", "z")  # a marking key: one press, however SDL repeats its text
    display.post_text("z")
    assert [(k.key, k.char) for k in display.poll_keys(0.0)] == [("漢", "漢"), ("字", "字"), ("z", "z")]


def _ink(font, ch: str) -> np.ndarray:
    import pygame

    surf = font.render(ch, True, (255, 255, 255), (0, 0, 0))
    a = pygame.surfarray.array3d(surf)[..., 0].T > 127
    rows, cols = np.nonzero(a)
    return a[rows.min():rows.max() + 1, cols.min():cols.max() + 1] if rows.size else a[:0, :0]


def test_the_window_s_font_draws_cjk_glyphs_not_empty_boxes(display):
    if display.font_path is None:
        pytest.skip("no font with CJK glyphs on this machine (apt-get install fonts-noto-cjk)")
    font = display._font(40)
    chars = "漢字かな한글é"
    inks = [_ink(font, c) for c in chars]
    tofu = _ink(font, "\U0010FFFD")  # a private-use character no font has: the missing-glyph box
    for i, a in enumerate(inks):
        assert a.sum() > 20, chars[i]
        for b in inks[i + 1:] + [tofu]:
            assert a.shape != b.shape or (a != b).any(), f"{chars[i]!r} is drawn like another character or a box"
    # pygame's default font has none of them: they would all be the same box (the failure this guards)
    import pygame

    from study.display import has_glyphs

    default = pygame.font.Font(None, 40)
    assert len({_ink(default, c).tobytes() for c in "漢字かな"}) == 1 and not has_glyphs(default, "漢字")
    assert has_glyphs(font, chars)


def test_a_form_with_cjk_text_is_drawn_with_its_glyphs_in_the_screenshot(display, tmp_path):
    import cv2

    form = FreeTextQuestion(TS.FOLLOWUP[-1])
    for k in [KeyInput(c, c) for c in "漢字 かな 한글 Café"]:
        form.handle(k)
    display.draw_form(form.view())
    shot = cv2.imread(str(tmp_path / "shots" / "followup_5.png"))
    assert shot is not None and shot.shape[:2] == (720, 1280)
    text_rows = np.nonzero((shot[..., 2] > 200) & (shot[..., 0] < 200))[0]  # the yellow typed text
    assert text_rows.size > 200


def _margins(img: np.ndarray, rect) -> np.ndarray:
    x, y, w, h = rect
    mask = np.ones(img.shape[:2], bool)
    mask[y:y + h, x:x + w] = False
    return img[mask]


@pytest.mark.parametrize("before", ["text", "form", "images", "other_video"])
def test_the_margins_around_a_video_are_black_after_every_kind_of_screen(display, before, tmp_path):
    """A video of the same layout as the one before (or another), after a text page, a form or the examples."""
    import cv2

    from study.display import VIDEO_BACKGROUND, fit_frame

    frame = fit_frame(np.full((480, 640, 3), 128, np.uint8), display.video_area)
    other = fit_frame(np.full((240, 640, 3), 90, np.uint8), display.video_area)
    display.draw_frame(other if before == "other_video" else frame, confirmation="Person marked")
    display.flip()
    display.draw_form(forms.TextScreen("announce", "Next video", ("Count the tones.",)).view())
    if before == "form":
        display.draw_form(forms.NumberQuestion("n", "How many?", max_value=9).view())
    elif before == "images":
        display.draw_images("examples", "Example targets", [("a\nb", np.full((50, 80, 3), 200, np.uint8))],
                            "Press the space bar")
    display.draw_frame(frame)
    display.flip()
    display.screenshot("video")
    rect, _ = display.frame_and_text_rects()
    img = _surface(display)
    assert (_margins(img, rect) == VIDEO_BACKGROUND).all()
    assert (img[rect[1]:rect[1] + rect[3], rect[0]:rect[0] + rect[2]] == 128).all()
    shot = cv2.imread(str(tmp_path / "shots" / "video.png"))
    assert (_margins(shot, rect) == VIDEO_BACKGROUND[::-1]).all()  # the --screenshots output too


def test_a_full_text_box_says_its_limit_instead_of_stopping_silently():
    item = TS.PRE_TRAINING[0]
    q = forms.ChoiceQuestion(item, max_chars=5)
    q.handle(KeyInput("2", "2"))
    for c in "abcde":
        q.handle(KeyInput(c, c))
    assert q.view().message == "" and "5 of at most 5 characters" in q.view().text_label
    q.handle(KeyInput("f", "f"))
    assert "at most 5 characters" in q.view().message and q._text.text == "abcde"
    q.handle(KeyInput("backspace"))
    assert q.view().message == ""
    free = FreeTextQuestion(TS.FOLLOWUP[-1], max_chars=2)
    for c in "xyz":
        free.handle(KeyInput(c, c))
    assert "at most 2 characters" in free.view().message and "2 of at most 2" in free.view().text_label


def test_instruction_pages_are_all_drawn_in_one_font_size(display):
    pages = TS.INSTRUCTION_PAGES
    series = pages
    sizes = []
    for n, page in enumerate(pages, 1):
        view = forms.TextScreen(f"p{n}", f"Instructions ({n} of 3)", page,
                                can_go_back=n > 1, series=series).view()
        display.draw_form(view)
        sizes.append(min(display._series_px.values()))
        assert display._layout(view, sizes[-1])[1] <= 720 * 0.92  # and each still fits
    alone = [display._fit_px(forms.TextScreen("x", "Instructions (1 of 3)", page).view())
             for page in pages]
    assert len(set(sizes)) == 1 and sizes[0] == min(alone) and len(set(alone)) > 1  # page 3 needed the smaller one


def test_the_selection_highlight_is_centred_on_its_text(display):
    from study.display import HIGHLIGHT

    q = forms.ChoiceQuestion(TS.PRE_TRAINING[1])
    q.handle(KeyInput("2", "2"))
    display.draw_form(q.view())
    img = _surface(display)
    hl = np.all(img == HIGHLIGHT, axis=2)
    rows = np.nonzero(hl.sum(axis=1) > 20)[0]
    top, bottom = rows.min(), rows.max()
    band = img[top:bottom + 1]
    ink = np.nonzero((band.min(axis=2) > 200).sum(axis=1))[0]  # the white text inside the highlight
    above, below = ink.min(), (bottom - top) - ink.max()
    assert abs(above - below) <= 0.25 * (bottom - top), (above, below, bottom - top)


def test_a_remembered_wrap_is_the_measured_wrap_for_every_text_font_and_width(display):
    # the layout asks for the same wrap at every redraw; the remembered lines are those measured word by word,
    # for texts of the thesis' screens, CJK and a word longer than the line, at two fonts and three widths
    texts = [TS.FOLLOWUP[-1].question, *TS.INSTRUCTIONS[:5]]
    texts += ["漢字 かな 한글 " * 12, "x" * 400 + " short", ""]
    for px in (18, 27):
        font = display._font(px)
        for width in (200, 640, 1150):
            for text in texts:
                first = display._wrap(text, font, width)
                assert first == display._measure_wrap(text, font, width)
                assert all(font.size(ln)[0] <= width or " " not in ln for ln in first)
                again = display._wrap(text, font, width)
                assert again == first and again is not first  # a copy each time: a caller may change its list
    assert len(display._wrapped) == 2 * 3 * len(set(texts))


def test_the_window_imports_pygame_without_pkg_resources_and_leaves_it_importable():
    import subprocess
    import sys

    code = ("import sys; from study.display import import_pygame; pg = import_pygame(); "
            "print('pkg_resources' in sys.modules, pg.font.get_default_font()); "
            "import pygame.pkgdata as d; f = d.getResource(pg.font.get_default_font(), 'pygame'); print(len(f.read()) > 1000); "
            "import pkg_resources; print(pkg_resources.__name__)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["False", "freesansbold.ttf", "True", "pkg_resources"], out.stdout
