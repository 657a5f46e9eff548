"""Cycles of the generated C on an ATmega328P under simavr, for the pipeline summary and the report.

The firmware harness and the libsimavr runner ship in the package (codegen/c_harness, driven by
codegen.harness, which the tests use too); where the AVR toolchain or libsimavr is not
installed, this says so and returns None.
"""

from __future__ import annotations

import bisect
import hashlib
import re
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np

from ..logs import read_log
from ..sim import sampled, scenario, simulate
from ..system import SystemDescription
from . import harness
from .arith import to_counts

__all__ = ["avr_cycles", "avr_flash", "avr_object", "cycles_by_function", "input_exponents"]


def _driver():
    missing = harness.avr_tools_missing()
    return (None, missing) if missing else (harness, None)


def avr_object(c_dir: Path, out: Path) -> Path:
    """A generated ids.c compiled for the ATmega328P as the flash figures count it (avr-gcc -Os)."""
    obj = Path(out) / "ids.o"
    subprocess.run(["avr-gcc", "-mmcu=atmega328p", "-Os", "-std=gnu99", "-c", str(Path(c_dir) / "ids.c"), "-o", str(obj)],
                   check=True, capture_output=True)
    return obj


def avr_flash(c_dir: Path) -> int | None:
    """Flash of a generated ids.c on the ATmega328P (avr-gcc -Os, text + data); None without avr-gcc."""
    if shutil.which("avr-gcc") is None or shutil.which("avr-size") is None:
        return None
    with tempfile.TemporaryDirectory() as tmp:
        sizes = _sections(avr_object(c_dir, Path(tmp)))
    return sizes.get(".text", 0) + sizes.get(".data", 0) + sizes.get(".progmem.data", 0)


def _sections(path: Path) -> dict[str, int]:
    text = subprocess.run(["avr-size", "-A", str(path)], check=True, capture_output=True, text=True).stdout
    return {m.group(1): int(m.group(2)) for m in re.finditer(r"^(\.[\w.]+)\s+(\d+)", text, re.M)}


_MEASURED: dict[tuple, dict] = {}


def input_exponents(c_dir: Path, system: SystemDescription) -> list[int]:
    """A fixed-point build's input units, as its ids_config.h states them (IDS_SIGNAL_<NAME>_EXP)."""
    text = (Path(c_dir) / "ids_config.h").read_text()
    return [int(re.search(rf"^#define IDS_SIGNAL_{name.upper()}_EXP (-?\d+)$", text, re.M).group(1)) for name in system.signals]


def avr_cycles(c_dir: Path, system: SystemDescription, scenarios: tuple[str, ...] = ("S3",), duration: float = 30.0,
               seed: int = 5, log: Path | None = None, profile: bool = False) -> tuple[dict | None, str | None]:
    """({cycles: every judged step's count, min, median, max, stack, state, trace}, None) over the
    scenario traces (on the system's testbed), or over `log`'s samples (a system without a
    testbed), or (None, why not). Remembered per content of the generated files, so the
    pipeline's summary does not measure again what its report stage measured. With `profile`,
    also `by_function`: the mean cycles of a step in each function of the firmware (the IDS's own
    and libgcc's soft-float routines), from simavr's count per program address."""
    ids_c, why = _driver()
    if ids_c is None:
        return None, why
    c_dir = Path(c_dir)
    if log is None and system.testbed is None:
        return None, "no testbed to run a scenario trace on, and no log given"
    key = (tuple(hashlib.sha256((c_dir / f).read_bytes()).hexdigest() for f in ("ids.h", "ids_config.h", "ids.c")),
           tuple(scenarios), duration, seed, None if log is None else str(log), profile)
    if key in _MEASURED:
        return _MEASURED[key], None
    header = (c_dir / "ids.h").read_text()
    fixed = "IDS_NUMERIC_FIXED" in header
    loops = int(header.split("#define IDS_LOOPS ")[1].split()[0])
    cycles, stack, steps, by_address = [], 0, 0, {}
    with tempfile.TemporaryDirectory() as tmp:
        build = ids_c.build_avr(c_dir, Path(tmp))
        traces = [Path(log).name] if log is not None else list(scenarios)
        for name in traces:
            sampled_log = (read_log(log, system, require=list(system.signals)) if log is not None
                           else sampled(simulate(system, scenario(name, duration, system=system), duration, seed)))
            values = sampled_log.samples[list(system.signals)].to_numpy(float)
            if fixed:
                exps = input_exponents(c_dir, system)
                width = 16 if "typedef int16_t ids_value_t" in header else 32
                values = np.array([[to_counts(v, e, width) for v, e in zip(row, exps)] for row in values],
                                  dtype=np.int16 if width == 16 else np.int32)
            res = ids_c.run_avr(build, ids_c.step_records(values), loops, Path(tmp) / "stack.txt",
                                Path(tmp) / "profile.txt" if profile else None)
            cycles.append(res.cycles[(res.status & 8) == 0])
            steps += len(res.cycles)
            stack = max(stack, int((Path(tmp) / "stack.txt").read_text()))
            if profile:
                for address, spent in ids_c.read_profile(Path(tmp) / "profile.txt").items():
                    by_address[address] = by_address.get(address, 0) + spent
        elf = _sections(build.elf)
        by_function = cycles_by_function(build.elf, by_address, steps) if profile else None
    c = np.concatenate(cycles)
    result = {"cycles": c, "min": int(c.min()), "median": int(np.median(c)), "max": int(c.max()), "stack": stack,
              "state": elf.get(".bss", 0) + elf.get(".data", 0)
              - ids_c.mailbox_bytes(loops, len(system.signals), 2 if "typedef int16_t ids_value_t" in header else 4),
              "trace": ", ".join(traces), **({"by_function": by_function} if profile else {})}
    _MEASURED[key] = result
    return result, None


def cycles_by_function(elf: Path, by_address: dict[int, int], steps: int) -> dict[str, float]:
    """Cycles per step by the function each program address lies in: the nearest code symbol at
    or before it (avr-nm; libgcc's entry points without a size count as functions), largest first."""
    symbols = []
    for line in subprocess.run(["avr-nm", str(elf)], check=True, capture_output=True, text=True).stdout.splitlines():
        parts = line.split()
        if len(parts) == 3 and parts[1] in "tT":  # code only: __stack and the like are weak absolute symbols
            symbols.append((int(parts[0], 16), parts[2].split(".")[0]))
    symbols.sort()
    starts = [address for address, _ in symbols]
    totals: dict[str, int] = {}
    for address, spent in by_address.items():
        i = bisect.bisect_right(starts, address) - 1
        name = symbols[i][1] if i >= 0 else "(before the first symbol)"
        totals[name] = totals.get(name, 0) + spent
    return {name: spent / max(steps, 1) for name, spent in sorted(totals.items(), key=lambda kv: -kv[1])}
