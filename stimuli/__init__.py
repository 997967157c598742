"""wisar-fusion, stage 1: what participants see (calibration, fusion, stimulus sets)."""
