"""Calibration of the visible + IR camera mount from heated-wire rig images (thesis 2.3.1, 3.1-3.3).

The calibration.json format lives in :mod:`wisar_common.formats.calibration`; the pipeline in
:mod:`stimuli.calibration.pipeline`. Nothing is imported here, so that listing the commands
(``wisar --help``) does not load OpenCV.
"""
