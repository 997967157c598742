"""The annotation tool's model on a real sequence (../shared/real/video/tno_fel, skipped where absent):
a stimulus set whose videos are TNO's folders of numbered frames, read frame by frame and after seeks as
the PNG files hold them, and the IR proposal that marks the walking person hot and the heath not."""

from __future__ import annotations

import json
import shutil

import cv2
import numpy as np
import pytest

from tests.helpers.real import real_path

pytestmark = pytest.mark.slow

#: (x, y, w, h) of the walking person in frame 10 of Nato_camp_sequence (both bands registered), by eye.
PERSON_10 = (260.0, 120.0, 30.0, 55.0)
GROUND_10 = (60.0, 200.0, 30.0, 55.0)


@pytest.fixture()
def tno_set(tmp_path):
    from wisar_common.formats.calibration import save_calibration
    from stimuli.calibration.factory import calibration_from_similarity
    from stimuli.stimulus_set import TARGET_COLUMNS

    seq = real_path("video", "tno_fel", "Nato_camp_sequence")
    root = tmp_path / "set"
    (root / "targets").mkdir(parents=True)
    # a test's own copy under pytest's temporary folder (never in the project)
    shutil.copytree(seq / "visual", root / "videos" / "visual")
    shutil.copytree(seq / "thermal", root / "videos" / "thermal")
    save_calibration(calibration_from_similarity(1.0, 0.0, 0.0, visible_size=(360, 270), ir_size=(360, 270)),
                     root / "calibration.json")
    videos = []
    for n in range(1, 10):
        vid = f"v{n}" if n <= 8 else "t1"
        videos.append({"id": vid, "role": "study" if n <= 8 else "training", "number": n if n <= 8 else None,
                       "visible": "videos/visual", "ir": "videos/thermal", "fps": 10.0, "frames": 32,
                       "targets": f"targets/{vid}_targets.csv"})
        (root / f"targets/{vid}_targets.csv").write_text(",".join(TARGET_COLUMNS) + "\n")
    (root / "manifest.json").write_text(json.dumps({"format": "wisar-stimuli/2", "name": "tno",
                                                    "calibration": "calibration.json", "videos": videos,
                                                    "fusion": {"threshold": "scene"}}))
    return root, seq


def test_a_set_of_real_frame_folders_passes_check_and_reads_frame_by_frame(tno_set):
    from stimuli.check import check_set
    from stimuli.stimulus_set import load_set
    from study.annotate import PairSource

    root, seq = tno_set
    assert check_set(root) == []
    v = load_set(root).videos[0]
    source = PairSource(v.visible, v.ir, fps=v.fps)
    try:
        assert source.fps == 10.0 and source.visible_size == (360, 270)
        files_v = sorted((seq / "visual").iterdir())
        files_i = sorted((seq / "thermal").iterdir())
        for k in (0, 1, 10, 3, 31):  # in order, then a seek back, then to the end
            vis, ir = source.get(k)
            assert np.array_equal(vis, cv2.imread(str(files_v[k]), cv2.IMREAD_COLOR))
            assert np.array_equal(ir, cv2.imread(str(files_i[k]), cv2.IMREAD_GRAYSCALE))
    finally:
        source.close()


def test_the_ir_proposal_marks_the_real_walking_person_hot_and_the_heath_not(tno_set):
    from wisar_common.formats.calibration import load_calibration
    from stimuli.fusion import FramePipeline
    from stimuli.stimulus_set import load_set
    from study.annotate import Annotation, PairSource, propose_ir

    root, _ = tno_set
    v = load_set(root).videos[0]
    pipe = FramePipeline(load_calibration(root / "calibration.json"), threshold="scene")
    source = PairSource(v.visible, v.ir, fps=v.fps)
    try:
        ann = Annotation(32, (360, 270))
        person, ground = ann.new_target("person"), ann.new_target("person")
        for t, box in ((person, PERSON_10), (ground, GROUND_10)):
            ann.set_key(t, 10, box)
        assert propose_ir(person, source, pipe, threshold="scene")[0]
        assert not propose_ir(ground, source, pipe, threshold="scene")[0]
    finally:
        source.close()
