"""wisar-fusion, stage 1: what participants see (calibration, fusion, stimulus sets)."""

__version__ = "0.1.0"
