"""Calibration (`idtool calibrate`): the search over each loop's detector options (noise,
thresholds, the load schedule, the statistic's window) that builds the detectors of
toolchain/detectors/ from the logs, to a false-alarm target. It builds detectors and does not hold
their runtime; trials.py, the simulated attacks the options are judged on, is its one part that
reaches the simulator."""

__all__: list[str] = []
