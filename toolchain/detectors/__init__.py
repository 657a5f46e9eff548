"""The detectors the IDS runs, each kind defined once: its parameters (named as calibration.json
names them), its batch residuals and alarms (calibrate and localize), its per-sample reference
(the ECU's, a mixin of codegen.reference.ReferenceIds) and, beside it, its C fragment in
templates/loops/.

base.py       what every kind shares: the Threshold, the reference's loop state, filter steps, coasting
steady.py     the steady filter's per-sample step (its batch filter: kalman.py)
scheduled.py  the scheduled filter: Schedule, its load context and rules, batch and per sample
replica.py    the saturating controller replica: Replica, batch and per sample
kalman.py     the steady-state Kalman filter and its residuals
detector.py   a loop's detector: dispatch to its kind, the statistic and alarms, its JSON
artifact.py   model.json and calibration.json read back, and a log's signals as a loop reads them
"""

from .base import Threshold
from .replica import Replica
from .scheduled import Schedule

__all__ = ["Replica", "Schedule", "Threshold"]
