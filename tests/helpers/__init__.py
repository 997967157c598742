"""What the test modules share; no tests here.

- :mod:`tests.helpers.cache`: :class:`DataCache`, the one store of generated test data (each item made once
  per test session under pytest's temporary folder); ``tests/conftest.py`` exposes each item as a
  session-scoped fixture.
- :mod:`tests.helpers.env`: ``headless_env`` (SDL's dummy drivers for subprocesses) and ``wisar`` (the
  command line as a subprocess).
- :mod:`tests.helpers.files`: ``rows`` / ``header`` of a CSV file.
- :mod:`tests.helpers.synth`: the short synthetic stimulus set (10 videos of 3 s, true calibration).
- :mod:`tests.helpers.demo`: the reduced ``wisar demo`` run.
- :mod:`tests.helpers.rigsets`: rendered calibration rig sets (default and "unseen" renderings).
- :mod:`tests.helpers.calibration`: ``w_error_px``, the error of an IR-to-visible homography over the image.
- :mod:`tests.helpers.sessions`: hand-written session folders and stimulus set (docs/formats.md).
- :mod:`tests.helpers.study_tables`: a synthetic 32-run trials table with planted effects, and the model fit.
- :mod:`tests.helpers.footage`: a cheap flyover renderer for the sync and annotate tests.
- :mod:`tests.helpers.xvfb`: a private X server for the real-window tests.
"""
