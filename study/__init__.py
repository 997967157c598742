"""wisar-fusion, stage 2: the lab (schedules, the session runner, display, audio, data log, CLI)."""
