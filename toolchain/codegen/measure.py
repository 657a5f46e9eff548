"""Cycles of the generated C on an ATmega328P under simavr, for the pipeline summary and the report.

The firmware harness and the libsimavr runner live in tests/c (the project keeps the target
runner beside the tests, as nanopb does), so this works in a source checkout with the AVR
toolchain and libsimavr installed; elsewhere it says so and returns None.
"""

from __future__ import annotations

import importlib.util
import sys
import tempfile
from pathlib import Path

import numpy as np

from ..sim import sampled, scenario, simulate
from ..system import SystemDescription
from .arith import to_q16

DRIVER = Path(__file__).resolve().parents[2] / "tests" / "ids_c.py"


def _driver():
    if not DRIVER.is_file():
        return None, "the simavr runner is in a source checkout's tests/c"
    module = sys.modules.get("idtool_ids_c")
    if module is None:
        spec = importlib.util.spec_from_file_location("idtool_ids_c", DRIVER)
        module = importlib.util.module_from_spec(spec)
        sys.modules[spec.name] = module  # dataclasses look their module up there
        spec.loader.exec_module(module)
    missing = module.avr_tools_missing()
    return (None, missing) if missing else (module, None)


def avr_cycles(c_dir: Path, system: SystemDescription, name: str = "S3", duration: float = 30.0,
               seed: int = 5) -> tuple[dict | None, str | None]:
    """({min, median, max, stack} of ids_step over one scenario trace, None) or (None, why not)."""
    ids_c, why = _driver()
    if ids_c is None:
        return None, why
    c_dir = Path(c_dir)
    fixed = "IDS_NUMERIC_FIXED" in (c_dir / "ids.h").read_text()
    log = sampled(simulate(system, scenario(name, duration), duration, seed))
    values = log.samples[list(system.signals)].to_numpy(float)
    if fixed:
        values = np.array([[to_q16(v) for v in row] for row in values], dtype=np.int64)
    loops = (c_dir / "ids.h").read_text().split("#define IDS_LOOPS ")[1].split()[0]
    with tempfile.TemporaryDirectory() as tmp:
        build = ids_c.build_avr(c_dir, Path(tmp))
        res = ids_c.run_avr(build, ids_c.step_records(values), int(loops), Path(tmp) / "stack.txt")
        stack = int((Path(tmp) / "stack.txt").read_text())
    c = res.cycles[(res.status & 8) == 0]
    return {"min": int(c.min()), "median": int(np.median(c)), "max": int(c.max()), "stack": stack, "trace": name}, None
