"""Video files: lossless round trip, frame counts, errors that name the file."""

import numpy as np
import pytest

from wisar_common.errors import InputError
from stimuli.video import VideoWriter, count_frames, iter_frames, video_info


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
