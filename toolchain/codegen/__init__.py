"""`idtool codegen`: the IDS ECU's C, rendered from the calibrated configuration.

config.py gathers what the ECU runs (detectors, context indicator, localization table, CAN
layouts) into one float32 description; scaling.py derives the fixed-point one from it (every
value an int16 count of its own binary unit); reference.py executes either, one operation at a
time in the order the generated C performs them (the oracle the C is tested against), in the
arithmetic of arith.py; render.py fills templates/ with it.
"""

from .config import IdsConfig, build_config
from .reference import ReferenceIds
from .render import render
from .scaling import reference_ids

__all__ = ["IdsConfig", "ReferenceIds", "build_config", "reference_ids", "render"]
