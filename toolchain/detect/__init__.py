"""Calibration of the detectors (`idtool calibrate`): noise, filters, thresholds, and the
simulated attacks the options are judged on."""

__all__: list[str] = []
