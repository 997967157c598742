"""wisar sync on real recordings (../shared/real/video, skipped where absent): M3SVD's hardware-synchronised
pairs cut by known numbers of frames, every pairing of two different clips refused, and TNO's frame folders.

The oracle is the cut: M3SVD's two bands were recorded by one rig with one clock (frame k of both at the
same moment), so dropping n frames from the start of the IR makes the true offset +n / fps, and dropping them
from the visible -n / fps.
"""

from __future__ import annotations

import itertools
import subprocess
import sys

import pytest

from tests.helpers.real import real_path
from wisar_common.errors import InputError
from stimuli.sync import SyncConfig, estimate_offset, grid_size, recording_cues, to_grid_matrix

pytestmark = pytest.mark.slow

CLIPS = ("0113_1714", "0117_1620", "0117_1605", "0111_1716", "1230_1202")


def _cues(frames, fps):
    size = (frames[0].shape[1], frames[0].shape[0])
    # a registered pair: the IR already lies on the visible's pixels, no calibration needed for local motion
    return recording_cues(frames, fps=fps, to_grid=to_grid_matrix(size, size), grid=grid_size(size),
                          appearance=False, analysis_width_px=SyncConfig().analysis_width_px)  # as wisar sync


@pytest.fixture(scope="module")
def m3svd():
    from stimuli.video import iter_frames, video_info

    out = {}
    for clip in CLIPS:
        vis = real_path("video", "m3svd", "visible", f"{clip}.mp4")
        ir = real_path("video", "m3svd", "infrared", f"{clip}.mp4")
        out[clip] = (list(iter_frames(vis, grey=True)), list(iter_frames(ir, grey=True)), video_info(vis).fps)
    return out


@pytest.mark.parametrize("clip", ["0113_1714", "0117_1620", "0117_1605"])
@pytest.mark.parametrize("n", [20, -25])
def test_sync_finds_the_cut_of_a_hand_held_real_pair_within_one_frame_by_local_motion(m3svd, clip, n):
    vis, ir, fps = m3svd[clip]
    v, i = (vis[:-n], ir[n:]) if n > 0 else (vis[-n:], ir[:n])
    r = estimate_offset(_cues(v, fps), _cues(i, fps))
    assert abs(r.offset_s - n / fps) < 1 / fps, (r.offset_s, n / fps)
    assert r.cue == "local motion"    # the mount hardly moves: global motion does not decide (issue 25)
    assert not r.cues[0].decided


@pytest.fixture(scope="module")
def m3svd_cues(m3svd):
    return {clip: (_cues(v, fps), _cues(i, fps)) for clip, (v, i, fps) in m3svd.items()}


@pytest.mark.parametrize("a, b", list(itertools.permutations(CLIPS, 2)))
def test_sync_refuses_every_pairing_of_two_different_real_clips_naming_the_cues(m3svd_cues, a, b):
    with pytest.raises(InputError, match=r"^no cue decides the offset \(global motion: .*; local motion: .*; "
                                         r"appearance: not tried"):
        estimate_offset(m3svd_cues[a][0], m3svd_cues[b][1])


def test_a_registered_frame_sequence_pair_is_cut_without_sync(tmp_path):
    # TNO's folders of numbered frames, one rig and one clock: --offset-s 0, the frame rate given
    from stimuli.video import count_frames, iter_frames

    seq = real_path("video", "tno_fel", "Nato_camp_sequence")
    res = subprocess.run([sys.executable, "-m", "wisar.cli", "cut", seq / "visual" / "%04dv.png", seq / "thermal",
                          "--offset-s", "0", "--visible-fps", "10", "--ir-fps", "10", "--start-s", "0",
                          "--length-s", "3.2", "--out-visible", tmp_path / "v.mkv", "--out-ir", tmp_path / "i.mkv"],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert count_frames(tmp_path / "v.mkv") == count_frames(tmp_path / "i.mkv") == 32
    import cv2
    import numpy as np

    first = cv2.imread(str(sorted((seq / "thermal").iterdir())[0]), cv2.IMREAD_GRAYSCALE)
    assert np.array_equal(next(iter_frames(tmp_path / "i.mkv", grey=True)), first)  # FFV1: as recorded
    res = subprocess.run([sys.executable, "-m", "wisar.cli", "sync", seq / "visual", seq / "thermal"],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 2 and len(res.stderr.strip().splitlines()) == 1
    assert "a frame sequence has no frame rate; give it (--visible-fps / --ir-fps)" in res.stderr
