"""wisar annotate driven by scripted mouse and key events (SDL dummy driver), checked against rendered truth.

The footage is tests/helpers/footage.py's flyover: the true box of every target in
every frame is known, so the CSV the tool writes from boxes drawn on 5 key
frames per target is compared with the truth on every frame.
"""

from __future__ import annotations

import subprocess
import sys
from dataclasses import replace

import numpy as np
import pandas as pd
import pytest

pygame = pytest.importorskip("pygame")

from tests.helpers.footage import Camera, Flyover, GroundTarget, Path2D, make_texture, write_footage_set  # noqa: E402
from stimuli.check import check_set  # noqa: E402
from study.annotate import Annotation, _key_frames  # noqa: E402
from study.annotate_cli import open_annotation  # noqa: E402
from study.annotate_window import AnnotateWindow, layout  # noqa: E402

VIS = Camera((640, 480), 1.0, 0.0, start_s=0.0, fps=30)
IR = Camera((320, 240), 2.2, 3.0, start_s=0.0, fps=30, ir=True)
#: The smooth set's cameras start 11 s into the flight and it ends at 49 s (1140 frames): the two targets are in
#: view of either camera between 11.5 s and 48.5 s only, so every frame that shows one is kept and the empty
#: flight before and after (a third of the footage, the fixture's main cost) is not rendered.
SMOOTH_VIS, SMOOTH_IR = replace(VIS, start_s=11.0), replace(IR, start_s=11.0)
SMOOTH_FRAMES = 1140
#: The wobbling flight of the tracker test, the same way: its target is in view from 12.3 s (11.5 s in IR) to past
#: its end at 20 s, so its cameras start at 11 s (the same frames from there on, 270 instead of 600).
WOBBLE_VIS, WOBBLE_IR = replace(VIS, start_s=11.0), replace(IR, start_s=11.0)
WOBBLE_FRAMES = 270
TARGETS = (GroundTarget("p1", (1100, 640), (15, 9), "person", "white_blanket", hot=True),
           GroundTarget("c1", (1900, 560), (12, 12), "circle", "red_cold", hot=False, visible_grey=40))


def _truth_rows(fly, target, cam=SMOOTH_VIS, n_frames=SMOOTH_FRAMES):
    frames = [k for k in range(n_frames) if fly.in_view(cam, target, k)]
    return {k: fly.box(cam, target, k) for k in frames}


@pytest.fixture(scope="module")
def smooth_set(tmp_path_factory):
    # a smooth flyover: straight at 40 px/s with one slow sideways swing, no wobble
    fly = Flyover(make_texture(seed=3), Path2D(wobble_px=0, wobble_deg=0, curve_px=30, seed=3), TARGETS)
    root = write_footage_set(tmp_path_factory.mktemp("set") / "s", fly, SMOOTH_VIS, SMOOTH_IR, frames=SMOOTH_FRAMES)
    return root, fly


def key(k, mod=0, unicode=""):
    return pygame.event.Event(pygame.KEYDOWN, key=k, mod=mod, unicode=unicode)


def press(win, k, mod=0, unicode=""):
    """A key pressed and released, as SDL sends it (a KEYDOWN without its KEYUP is the key repeating)."""
    win.handle(key(k, mod=mod, unicode=unicode))
    win.handle(pygame.event.Event(pygame.KEYUP, key=k, mod=mod))


def drag(win, a, b):
    a = tuple(int(round(v)) for v in a)
    b = tuple(int(round(v)) for v in b)
    win.handle(pygame.event.Event(pygame.MOUSEBUTTONDOWN, button=1, pos=a))
    win.handle(pygame.event.Event(pygame.MOUSEMOTION, pos=b, buttons=(1, 0, 0), rel=(b[0] - a[0], b[1] - a[1])))
    win.handle(pygame.event.Event(pygame.MOUSEBUTTONUP, button=1, pos=b))


def goto(win, frame):
    press(win, pygame.K_g, unicode="g")
    for ch in str(frame):
        press(win, getattr(pygame, f"K_{ch}"), unicode=ch)
    press(win, pygame.K_RETURN)


def draw_box(win, box):
    x, y, w, h = box
    drag(win, win.lay.to_window((x, y)), win.lay.to_window((x + w, y + h)))


def _open(root):
    source, ann, path, pipeline, config = open_annotation(root, "v1")
    return AnnotateWindow(source, ann, path, pipeline=pipeline, config=config, size=(1280, 720)), source


def _mark(win, fly, target, truth, keys=5, kind_circle=False, visible=True):
    frames = sorted(truth)
    picks = [frames[int(i)] for i in np.linspace(0, len(frames) - 1, keys)]
    press(win, pygame.K_n, unicode="n")
    if kind_circle:
        press(win, pygame.K_k, unicode="k")  # no target selected: the next new one is a circle
    for f in picks:
        goto(win, f)
        win.render()
        draw_box(win, truth[f])
    press(win, pygame.K_b, unicode="b")  # variant: next preset
    goto(win, frames[0])
    press(win, pygame.K_LEFTBRACKET, unicode="[")
    goto(win, frames[-1])
    press(win, pygame.K_RIGHTBRACKET, unicode="]")
    press(win, pygame.K_p, unicode="p")
    press(win, pygame.K_v, unicode="v")  # visible by eye: not said yet -> yes
    if not visible:
        press(win, pygame.K_v, unicode="v")  # -> no
    win.render()
    return picks


@pytest.mark.slow
def test_two_targets_on_5_key_frames_give_boxes_within_3_px_of_the_truth_and_check_passes(smooth_set):
    root, fly = smooth_set
    problems = check_set(root)
    assert [p.field for p in problems] == ["videos[0] (v1).targets"]  # the set lacks only v1's targets
    win, source = _open(root)
    try:
        truths = [_truth_rows(fly, t) for t in TARGETS]
        assert all(len(t) > 300 for t in truths)
        _mark(win, fly, TARGETS[0], truths[0], visible=False)  # under a white blanket: not visible by eye
        assert win.selected.detectable_in == "ir" and win.selected.variant == "white_blanket"  # B: first preset
        press(win, pygame.K_e, unicode="e")  # type the variant
        for ch in "white_blanket":
            press(win, pygame.K_a, unicode=ch)
        press(win, pygame.K_RETURN)
        _mark(win, fly, TARGETS[1], truths[1], kind_circle=True)
        c1 = win.selected
        assert c1.kind == "circle" and c1.ir_hot is False and c1.detectable_in == "visible"
        press(win, pygame.K_s, unicode="s")
        assert win.message.startswith("saved"), win.message
    finally:
        win.close()
        source.close()
    df = pd.read_csv(root / "targets/v1_targets.csv")
    assert set(df["target_id"]) == {"p1", "c1"}
    meta = df.groupby("target_id")[["kind", "variant", "detectable_in"]].first()
    assert meta.loc["p1"].tolist() == ["person", "white_blanket", "ir"]
    assert meta.loc["c1"].tolist() == ["circle", "red_warm", "visible"]  # default "circle", B: first circle preset
    worst = 0.0
    for target, truth in zip(TARGETS, truths):
        rows = df[df["target_id"] == target.target_id].set_index("frame")
        assert sorted(rows.index) == sorted(truth)  # exactly the frames in view
        err = np.abs(rows[["x", "y", "w", "h"]].to_numpy() - np.array([truth[f] for f in rows.index]))
        worst = max(worst, float(err.max()))
    print(f"worst interpolated box error {worst:.2f} px")
    assert worst <= 3.0
    assert check_set(root) == []


@pytest.mark.slow
def test_tracker_fill_follows_a_wobbling_flight_where_linear_interpolation_cannot(tmp_path):
    fly = Flyover(make_texture(seed=4), Path2D(wobble_px=8, wobble_deg=1.0, seed=4), TARGETS[:1])
    root = write_footage_set(tmp_path / "s", fly, WOBBLE_VIS, WOBBLE_IR, frames=WOBBLE_FRAMES)
    truth = _truth_rows(fly, TARGETS[0], WOBBLE_VIS, WOBBLE_FRAMES)
    win, source = _open(root)
    try:
        frames = sorted(truth)
        t = win.ann.new_target("person")
        for f in [frames[int(i)] for i in np.linspace(0, len(frames) - 1, 5)]:
            win.ann.set_key(t, f, truth[f])
        win.selected = t
        lin = np.array([t.box(f) for f in frames]) - np.array([truth[f] for f in frames])
        press(win, pygame.K_t, unicode="t")
        win.finish_job(wait=True)  # the tracker runs off the event loop
        trk = np.array([t.box(f) for f in frames]) - np.array([truth[f] for f in frames])
        press(win, pygame.K_i, unicode="i")  # back to linear
        assert np.allclose(np.array([t.box(f) for f in frames]) - np.array([truth[f] for f in frames]), lin)
        press(win, pygame.K_u, unicode="u")  # undo the switch: tracked again
        trk2 = np.array([win.selected.box(f) for f in frames]) - np.array([truth[f] for f in frames])
    finally:
        win.close()
        source.close()
    print(f"linear max error {np.abs(lin).max():.1f} px, tracker {np.abs(trk).max():.1f} px")
    assert np.abs(lin[:, :2]).max() > 3.0
    assert np.abs(trk[:, :2]).max() <= 3.0
    assert np.allclose(trk, trk2)


def test_existing_csv_is_loaded_as_key_frames_and_written_back_unchanged(tmp_path):
    frames = np.arange(100, 161)
    rows = []
    for f in frames:  # piecewise linear with a corner at 130, and a gap 141-145 (out of view)
        if 141 <= f <= 145:
            continue
        x = 50 + (f - 100) * 1.5 if f <= 130 else 95 - (f - 130) * 0.5
        rows.append(("p7", "person", "dark_cold", "visible", int(f), round(x, 2), 80.0, 14.0, 9.0))
    src = tmp_path / "t.csv"
    pd.DataFrame(rows, columns=["target_id", "kind", "variant", "detectable_in", "frame", "x", "y", "w", "h"]
                 ).to_csv(src, index=False)
    ann = Annotation.from_csv(src, n_frames=200, image_size=(640, 480))
    t = ann.target("p7")
    assert t.spans == [[100, 140], [146, 160]]
    assert len(t.keys) <= 6  # the ends of the two runs and the corner
    out = tmp_path / "out.csv"
    ann.save(out)
    pd.testing.assert_frame_equal(pd.read_csv(out), pd.read_csv(src), check_dtype=False)


def test_a_loaded_csv_says_it_was_loaded_and_only_a_file_from_before_is_kept_as_bak(tmp_path):
    from study.annotate_window import _detectable

    rows = [("p1", "person", "walking", "both", f, 10.0, 20.0, 8.0, 8.0) for f in range(5)]
    src = tmp_path / "t.csv"
    pd.DataFrame(rows, columns=["target_id", "kind", "variant", "detectable_in", "frame", "x", "y", "w", "h"]
                 ).to_csv(src, index=False)
    ann = Annotation.from_csv(src, n_frames=10, image_size=(64, 48))
    t = ann.target("p1")
    assert t.hot_frames is None and t.ir_hot and _detectable(t) == "both"  # not "hot 0/0": nothing was measured
    new = ann.new_target("person")
    assert new.variant == "walking" and new.visible is None  # the kind's last variant; visible not assumed
    assert "V (visible by eye?)" in _detectable(new)
    assert Annotation(10, (64, 48)).new_target("circle").variant == "circle"  # never a synthetic preset
    ann.targets.remove(new)
    ann.save(src)
    assert (tmp_path / "t.csv.bak").is_file()  # the file from before this tool wrote it
    fresh = Annotation.from_csv(src, n_frames=10, image_size=(64, 48))
    out = tmp_path / "new.csv"
    fresh.save(out)
    fresh.save(out)
    assert not (tmp_path / "new.csv.bak").exists()  # there was no file before: no .bak of our own first save


def test_key_frame_reduction_reproduces_rows_within_half_a_pixel():
    rng = np.random.default_rng(0)
    frames = np.arange(300)
    boxes = np.cumsum(rng.normal(0, 1, (300, 4)), axis=0) + 100
    keep = _key_frames(frames, boxes)
    interp = np.stack([np.interp(frames, frames[keep], boxes[keep, c]) for c in range(4)], axis=1)
    assert np.abs(interp - boxes).max() <= 0.5 and keep[0] == 0 and keep[-1] == 299


@pytest.mark.slow
def test_undo_enter_leave_delete_and_quit_keys(smooth_set, tmp_path):
    root, fly = smooth_set
    win, source = _open(root)
    try:
        win.ann.targets.clear()
        win.selected = None
        goto(win, 400)
        draw_box(win, (100, 100, 20, 12))
        t = win.selected
        assert t.spans == [[400, 400]] and list(t.keys) == [400]
        goto(win, 380)
        press(win, pygame.K_LEFTBRACKET, unicode="[")
        goto(win, 450)
        press(win, pygame.K_RIGHTBRACKET, unicode="]")
        assert t.spans == [[380, 450]]
        press(win, pygame.K_RIGHT)
        press(win, pygame.K_UP)
        press(win, pygame.K_PAGEDOWN)
        assert win.frame == 450 + 1 + 10 - 30
        press(win, pygame.K_u, unicode="u")
        press(win, pygame.K_u, unicode="u")
        assert win.selected.spans == [[400, 400]]
        press(win, pygame.K_COMMA, unicode=",")
        assert win.frame == 400
        press(win, pygame.K_x, unicode="x")
        assert win.selected.keys == {}
        press(win, pygame.K_x, mod=pygame.KMOD_SHIFT, unicode="X")
        assert win.ann.targets == []
        press(win, pygame.K_z, mod=pygame.KMOD_CTRL)
        assert [x.target_id for x in win.ann.targets] == ["p1"]
        # a scrub on the timeline
        x, y, w, h = win.lay.timeline
        win.handle(pygame.event.Event(pygame.MOUSEBUTTONDOWN, button=1, pos=(x + w // 2, y + h // 2)))
        assert abs(win.frame - SMOOTH_FRAMES // 2) <= 2
        win.render()
        press(win, pygame.K_ESCAPE)
        assert win.running and "Esc again" in win.message
        press(win, pygame.K_ESCAPE)
        assert not win.running
    finally:
        win.close()
        source.close()
    assert not list((root / "targets").glob(".v1_targets.csv.tmp*"))


@pytest.mark.slow
def test_closing_the_window_saves_the_work(smooth_set, tmp_path):
    import shutil

    root = tmp_path / "s"
    shutil.copytree(smooth_set[0], root)
    (root / "targets/v1_targets.csv").unlink(missing_ok=True)
    win, source = _open(root)
    try:
        goto(win, 300)
        draw_box(win, (200, 150, 16, 10))
        win.handle(pygame.event.Event(pygame.QUIT))
        assert win.running and "visible by eye" in win.message  # not said yet: it asks first
        press(win, pygame.K_v, unicode="v")
        win.handle(pygame.event.Event(pygame.QUIT))
        assert not win.running
    finally:
        win.close()
        source.close()
    df = pd.read_csv(root / "targets/v1_targets.csv")
    assert df[["frame", "x", "y", "w", "h"]].round().values.tolist() == [[300, 200, 150, 16, 10]]


@pytest.mark.slow
def test_a_malformed_existing_csv_is_refused_and_left_as_it_was(smooth_set, tmp_path):
    root, _ = smooth_set
    bad = tmp_path / "s"
    import shutil

    shutil.copytree(root, bad)
    text = "target_id,kind,variant,detectable_in,frame,x,y,w,h\np1,dog,x,ir,1,1,1,1,1\n"
    (bad / "targets/v1_targets.csv").write_text(text)
    res = subprocess.run([sys.executable, "-m", "wisar.cli", "annotate", str(bad), "v1"], capture_output=True,
                         text=True, timeout=120, env={**__import__("os").environ, "SDL_VIDEODRIVER": "dummy"})
    assert res.returncode == 2 and "field 'kind'" in res.stderr and len(res.stderr.strip().splitlines()) == 1
    assert (bad / "targets/v1_targets.csv").read_text() == text
    from tests.helpers.env import wisar_in_process

    res = wisar_in_process("annotate", bad, "v9", cwd=tmp_path)  # the real process above proved the exit status
    assert res.returncode == 2 and "no video with id 'v9'" in res.stderr


def test_layout_maps_window_and_image_pixels_both_ways():
    lay = layout((1280, 720), (1920, 1080), (640, 512))
    for p in [(0, 0), (1919, 1079), (700.5, 300.25)]:
        assert np.allclose(lay.to_image(lay.to_window(p)), p)
    x, y, w, h = lay.visible
    assert x + w <= 1280 - 330 and y + h <= 720 - 44


@pytest.mark.slow
def test_pair_source_gives_the_same_frame_after_a_seek_as_in_sequence(smooth_set):
    from stimuli.video import iter_frames
    from study.annotate import PairSource

    root, _ = smooth_set
    vis = root / "videos/v1_visible.mp4"
    ir = root / "videos/v1_ir.mkv"
    wanted = [700, 13, 14, SMOOTH_FRAMES - 1, 0, 901, 350]
    seq_v, seq_i = {}, {}
    for k, f in enumerate(iter_frames(vis)):
        if k in wanted:
            seq_v[k] = f
    for k, f in enumerate(iter_frames(ir, grey=True)):
        if k in wanted:
            seq_i[k] = f
    src = PairSource(vis, ir, cache_frames=2)
    try:
        for k in wanted:
            v, i = src.get(k)
            assert np.array_equal(v, seq_v[k]) and np.array_equal(i, seq_i[k]), k
    finally:
        src.close()


@pytest.mark.slow
def test_the_ir_proposal_uses_the_sets_fusion_threshold(smooth_set, tmp_path):
    """A set whose manifest sets fusion.threshold is proposed hot or not at that threshold, not at 150."""
    import json
    import shutil

    from wisar_common.errors import InputError
    from stimuli.fusion import THESIS_FUSION
    from study.annotate import Target, propose_ir

    root, fly = smooth_set
    copy = tmp_path / "s"
    shutil.copytree(root, copy)
    manifest = json.loads((copy / "manifest.json").read_text())
    manifest["format"] = "wisar-stimuli/2"
    truth = _truth_rows(fly, TARGETS[0])
    frames = sorted(truth)
    p1 = Target("p1", spans=[[frames[0], frames[-1]]], keys={f: truth[f] for f in frames[::60]})

    def proposal(threshold):
        manifest["fusion"] = THESIS_FUSION.replace(threshold=threshold).to_dict()
        (copy / "manifest.json").write_text(json.dumps(manifest))
        source, _, _, pipeline, config = open_annotation(copy, "v1")
        try:
            return config.threshold, propose_ir(p1, source, pipeline, threshold=config.threshold)[0]
        finally:
            source.close()

    assert proposal(150) == (150, True)    # the hot person is above the thesis' threshold
    assert proposal(255) == (255, False)   # nothing in 8-bit IR is above 255
    spec, hot = proposal("scene")          # resolved on each sampled frame by the set's pipeline
    assert spec.startswith("scene") and hot is True
    assert proposal("local") == ("scene:4:1", True)  # the rule's old name; per pixel, on its own frame
    assert proposal("global") == ("global:4:1", True)
    manifest["fusion"] = THESIS_FUSION.replace(threshold="30C").to_dict()
    (copy / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(InputError, match="fusion.threshold"):
        open_annotation(copy, "v1")


def _small_window(tmp_path, frames=90):
    fly = Flyover(make_texture(seed=5), Path2D(wobble_px=0, wobble_deg=0, seed=5), TARGETS[:1])
    root = write_footage_set(tmp_path / "s", fly, VIS, IR, frames=frames)
    win, source = _open(root)
    t = win.ann.new_target("person")
    for f in (0, frames - 1):
        win.ann.set_key(t, f, (300.0, 200.0, 16.0, 10.0))
    t.spans = [[0, frames - 1]]
    win.selected = t
    return win, source, t


@pytest.mark.slow
def test_a_held_t_runs_the_tracker_once_off_the_event_loop_with_its_progress_shown(tmp_path, monkeypatch):
    import threading

    import study.annotate_window as aw

    calls, gate = [], threading.Event()
    real = aw.track_target

    def tracker(*a, **kw):  # the real tracker, held at its first frame until the test has looked
        calls.append(threading.current_thread().name)
        progress = kw["progress"]
        kw["progress"] = lambda d, n: (progress(d, n), gate.wait(10) if d == 1 else None)
        return real(*a, **kw)

    monkeypatch.setattr(aw, "track_target", tracker)
    win, source, t = _small_window(tmp_path)
    try:
        win.handle(key(pygame.K_t, unicode="t"))
        for _ in range(20):  # the key repeating while it is held (KEYDOWN after KEYDOWN, no KEYUP)
            win.handle(key(pygame.K_t, unicode="t"))
        for _ in range(100):
            if win.job.done:
                break
            threading.Event().wait(0.02)
        win.handle(key(pygame.K_RIGHT))  # stepping still works while it runs
        win.handle(pygame.event.Event(pygame.KEYUP, key=pygame.K_RIGHT, mod=0))
        win.handle(key(pygame.K_i, unicode="i"))  # an edit waits
        assert win.frame == 1 and t.fill == "linear" and "wait for it" in win.message
        win.render()  # the window draws meanwhile
        assert win.job.status().startswith("tracking p1: 1 of 89 frames")
        gate.set()
        win.handle(pygame.event.Event(pygame.KEYUP, key=pygame.K_t, mod=0))
        win.finish_job(wait=True)
    finally:
        gate.set()
        win.close()
        source.close()
    assert calls == ["annotate-track"]  # once, in its own thread, however long the key was held
    assert t.fill == "track" and len(t.tracked) == 88 and "tracked 88 frames" in win.message


@pytest.mark.slow
def test_escape_cancels_the_tracker_and_changes_nothing(tmp_path, monkeypatch):
    import threading

    import study.annotate_window as aw

    real = aw.track_target
    started = threading.Event()

    def tracker(*a, **kw):
        progress = kw["progress"]
        kw["progress"] = lambda d, n: (progress(d, n), started.set(), threading.Event().wait(0.01))
        return real(*a, **kw)

    monkeypatch.setattr(aw, "track_target", tracker)
    win, source, t = _small_window(tmp_path)
    try:
        press(win, pygame.K_t, unicode="t")
        assert started.wait(10)
        press(win, pygame.K_ESCAPE)
        win.finish_job(wait=True)
        assert win.running and win.job is None  # Esc cancelled the job; it did not quit
        assert t.fill == "linear" and t.tracked == {} and "cancelled after" in win.message
        assert win.ann._undo == []  # not even an undo step
    finally:
        win.close()
        source.close()


@pytest.mark.slow  # over 1 s of CPU (CONTRIBUTING: the fast suite)
def test_the_whole_key_list_shows_at_1280x720_however_long_the_status_message(tmp_path):
    from study.annotate_window import HELP

    win, source, t = _small_window(tmp_path, frames=10)
    drawn = []
    real = win._text
    win._text = lambda text, pos, colour=(235, 235, 235): (drawn.append((text, pos[1])), real(text, pos, colour))[1]
    try:
        for words in (3, 30, 80):
            drawn.clear()
            win.message = " ".join(["a-long-status-word"] * words)
            win.render()
            shown = {text.split()[0] for text, y in drawn if y + win.font.get_linesize() <= 720}
            assert {key.split()[0] for key, _ in HELP} <= shown, words  # "Esc Esc" and "H" included
            assert any(text.startswith("a-long") for text, _ in drawn)  # and the message is there
    finally:
        win.close()
        source.close()
