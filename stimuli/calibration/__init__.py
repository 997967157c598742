"""Calibration of the visible + IR camera mount from heated-wire rig images (thesis 2.3.1, 3.1-3.3)."""

from stimuli.calibration.format import (CameraCalibration, Calibration, load_calibration,  # noqa: F401
                                        save_calibration)
from stimuli.calibration.pipeline import (CalibrationOptions, CalibrationResult, PairResult,  # noqa: F401,E402
                                          calibrate_folder)
