"""`wisar cut` writes a grey IR recording as one grey channel, also one from a lossy colour codec (issue 24).

Real footage: ../shared/real/video/m3svd (its README names the source and licence); skipped when absent.
The outside oracle of the stored pixel format is ffprobe.
"""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import cv2
import numpy as np
import pytest

REAL = Path(__file__).resolve().parents[1] / ".." / "shared" / "real" / "video" / "m3svd"

pytestmark = pytest.mark.slow  # decodes and encodes real footage


def _pix_fmt(path: Path) -> str:
    return subprocess.run(["ffprobe", "-v", "error", "-select_streams", "v", "-show_entries", "stream=pix_fmt",
                           "-of", "csv=p=0", str(path)], capture_output=True, text=True, timeout=60).stdout.strip()


@pytest.mark.skipif(not shutil.which("ffprobe"), reason="needs ffprobe (ffmpeg) to read the stored pixel format")
def test_a_grey_ir_mp4_is_cut_to_one_grey_channel_with_its_grey_levels(tmp_path):
    from stimuli.sync import cut_pair

    vis, ir = REAL / "visible" / "0111_1716.mp4", REAL / "infrared" / "0111_1716.mp4"
    if not (vis.is_file() and ir.is_file()):
        pytest.skip(f"real footage not found at {REAL} (../shared/real)")
    cap = cv2.VideoCapture(str(ir))
    ok, first = cap.read()
    cap.release()
    assert ok and not np.array_equal(first[..., 0], first[..., 1])  # the channels decode apart: lossy chroma
    cut_pair(vis, ir, offset_s=0.0, start_s=0.0, length_s=1.0, out_visible=tmp_path / "v.mp4",
             out_ir=tmp_path / "ir.mkv")
    assert _pix_fmt(tmp_path / "ir.mkv") == "gray"
    assert _pix_fmt(tmp_path / "v.mp4") != "gray"  # the colour visible video stays colour
    cap = cv2.VideoCapture(str(tmp_path / "ir.mkv"))
    ok, got = cap.read()
    cap.release()
    assert ok and np.array_equal(got[..., 0], cv2.cvtColor(first, cv2.COLOR_BGR2GRAY))  # lossless grey levels
