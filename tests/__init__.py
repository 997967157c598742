"""The test suite (a package, so ``tests.helpers`` imports the same under ``pytest`` and ``python -m pytest``)."""
