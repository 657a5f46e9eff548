"""The detectors the IDS runs, one definition of each kind's parameters (params)."""

from .params import Replica, Schedule, Threshold

__all__ = ["Replica", "Schedule", "Threshold"]
