"""Calibration accuracy on a full rig set (20 pairs, as `wisar rig render` writes by default): W within half
a visible pixel, the intrinsics and the mount rotation close to the truth."""

import numpy as np
import pytest

from stimuli.calibration.pipeline import calibrate_folder
from stimuli.calibration.homography import rotation_angle_deg
from tests.helpers.calibration import w_error_px

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def full(rig_set):
    folder, truth = rig_set(pairs=20, seed=5)
    return truth, calibrate_folder(folder, show_progress=False)


def test_W_maps_the_whole_ir_image_within_half_a_visible_pixel_of_the_true_W(full):
    truth, result = full
    err = w_error_px(result.calibration.W_ir_to_visible, np.array(truth["mount"]["W_ir_to_visible"]))
    assert err.max() <= 0.5


def test_full_set_meets_the_intrinsic_and_rotation_targets(full):
    truth, result = full
    cal = result.calibration
    assert sum(p.used for p in result.pairs) >= 19
    for cam, c in (("visible", cal.visible), ("ir", cal.ir)):
        K = np.array(truth["mount"][cam]["K"])
        assert abs(c.K[0, 0] / K[0, 0] - 1) < 0.005 and abs(c.K[1, 1] / K[1, 1] - 1) < 0.005
        assert np.abs(c.K[:2, 2] - K[:2, 2]).max() < 2.0
    R_true = np.array(truth["mount"]["R_ir_to_visible"])
    assert rotation_angle_deg(cal.R_ir_to_visible @ R_true.T) < 0.1
