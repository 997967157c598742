"""Video files: lossless round trip, frame counts, errors that name the file."""

import cv2
import numpy as np
import pytest

from wisar_common.errors import InputError
from stimuli.video import VideoInfo, VideoWriter, count_frames, iter_frames, video_info


def _frames(n, h=48, w=64):
    rng = np.random.default_rng(1)
    return [rng.integers(0, 256, (h, w, 3), dtype=np.uint8) for _ in range(n)]


def test_ffv1_mkv_round_trips_frames_exactly(tmp_path):
    path = tmp_path / "a.mkv"
    frames = _frames(7)
    with VideoWriter(path, fps=30, size=(64, 48)) as w:
        for f in frames:
            w.write(f)
    back = list(iter_frames(path))
    assert len(back) == 7 and count_frames(path) == 7
    for a, b in zip(frames, back):
        np.testing.assert_array_equal(a, b)
    info = video_info(path)
    assert info.size == (64, 48) and info.fps == pytest.approx(30)


def test_grey_frames_are_written_and_read_back_as_grey(tmp_path):
    path = tmp_path / "g.mkv"
    g = np.tile(np.arange(64, dtype=np.uint8) * 4, (48, 1))
    with VideoWriter(path, fps=10, size=(64, 48), is_color=False) as w:
        w.write(g)
    (back,) = list(iter_frames(path, grey=True))
    np.testing.assert_array_equal(back, g)


def test_writer_refuses_wrong_frame_size_and_unknown_suffix(tmp_path):
    with pytest.raises(InputError, match=r"unsupported video suffix '\.xyz'"):
        VideoWriter(tmp_path / "a.xyz", fps=30, size=(64, 48))
    with VideoWriter(tmp_path / "b.mp4", fps=30, size=(64, 48)) as w:
        with pytest.raises(ValueError, match="frame is 32x48, the video is 64x48"):
            w.write(np.zeros((48, 32, 3), np.uint8))


def test_missing_and_undecodable_videos_name_the_file(tmp_path):
    with pytest.raises(InputError, match=r"nope\.mp4: video file not found"):
        video_info(tmp_path / "nope.mp4")
    junk = tmp_path / "junk.mp4"
    junk.write_bytes(b"this is not a video")
    with pytest.raises(InputError, match=r"junk\.mp4: OpenCV cannot open"):
        video_info(junk)


def _frames_folder(folder, n, *, name="{:04d}v.png", start=7400):
    import cv2
    import numpy as np

    folder.mkdir()
    frames = [np.full((6, 8, 3), 10 * k, np.uint8) for k in range(n)]
    for k, f in enumerate(frames):
        cv2.imwrite(str(folder / name.format(start + k)), f)
    return frames


@pytest.mark.parametrize("as_pattern", [False, True])
def test_a_frame_sequence_reads_as_a_recording_in_number_order_with_the_fps_given(tmp_path, as_pattern):
    import numpy as np

    from stimuli.video import iter_frames, open_capture, video_info

    frames = _frames_folder(tmp_path / "seq", 12)
    (tmp_path / "seq" / "notes.txt").write_text("not a frame")
    src = tmp_path / "seq" / "%04dv.png" if as_pattern else tmp_path / "seq"
    assert video_info(src) == VideoInfo(frames=12, fps=0.0, size=(8, 6))   # no frame rate of its own
    assert video_info(src, fps=10).fps == 10.0
    got = list(iter_frames(src, fps=10))
    assert len(got) == 12 and all(np.array_equal(g, f) for g, f in zip(got, frames))
    cap, _ = open_capture(src)
    cap.set(cv2.CAP_PROP_POS_FRAMES, 7)                                    # a seek, as the cut and annotate do
    ok, f7 = cap.read()
    assert ok and np.array_equal(f7, frames[7]) and cap.get(cv2.CAP_PROP_POS_FRAMES) == 8
    assert [np.array_equal(g, f) for g, f in zip(iter_frames(src, start=10), frames[10:])] == [True, True]


def test_a_frame_sequence_with_a_gap_or_an_unmatched_pattern_is_refused_naming_it(tmp_path):
    from stimuli.video import video_info

    _frames_folder(tmp_path / "seq", 5)
    (tmp_path / "seq" / "7402v.png").unlink()
    with pytest.raises(InputError, match=r"seq: frame numbers have gaps \(missing 7402 between 7400 and 7404\)"):
        video_info(tmp_path / "seq")
    with pytest.raises(InputError, match=r"no file matches"):
        video_info(tmp_path / "seq" / "%04di.png")
