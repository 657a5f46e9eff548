"""`idtool codegen`: the IDS ECU's C, rendered from the calibrated configuration.

config.py gathers what the ECU runs (detectors, context indicator, localization table, CAN
layouts) into one float32 description; scaling.py derives the fixed-point one from it (every
value an int16 count of its own binary unit); reference.py executes either, one operation at a
time in the order the generated C performs them (the oracle the C is tested against), in the
arithmetic of arith.py; render.py fills templates/ with it.

The names below are loaded from their modules on first use (toolchain.lazy), so that the IDS's
runtime, which needs config.py and scaling.py, does not load jinja2 with render.py.
"""

from __future__ import annotations

from ..lazy import lazy_names

_HOME = {"IdsConfig": "config", "build_config": "config", "ReferenceIds": "reference", "render": "render",
         "reference_ids": "scaling"}

__all__ = sorted(_HOME)
__getattr__ = lazy_names(__name__, _HOME)
