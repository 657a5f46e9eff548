"""The detectors the IDS runs, each kind defined once.

params.py    the parameters of each kind, named as calibration.json names them
kalman.py    the steady-state Kalman filter and its residuals (every kind's filter)
replica.py   the saturating controller replica
detector.py  a loop's detector: its residuals, statistic and alarms over whole logs, and its JSON
artifact.py  model.json and calibration.json read back, and a log's signals as a loop reads them

The per-sample form the ECU runs is toolchain/codegen/reference.py; its C is templates/loops/.
"""

from .params import Replica, Schedule, Threshold

__all__ = ["Replica", "Schedule", "Threshold"]
