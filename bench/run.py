"""Benchmarks, one command: `make bench` (or `.venv/bin/python bench/run.py`).

Prints a table with the anchor's figure beside ours, both measured in this run:
- simulation: the networked testbed against real time (the anchor a hardware testbed has);
- reading a CAN log into sampled signals: idtool's read_log against the plain python-can +
  cantools loop with pandas.merge_asof that cantools' users write by hand (notes/can-logs.md).
"""

from __future__ import annotations

import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

import can
import pandas as pd

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from toolchain.logs import read_log  # noqa: E402
from toolchain.sim import scenario, simulate, write_outputs  # noqa: E402
from toolchain.system import load_system  # noqa: E402

SIM_SECONDS = 300.0


def timed(fn):
    """(result, seconds, peak traced MB): timed on a plain run, memory on a second, traced one
    (tracemalloc slows Python code several-fold, so it must not be in the timing)."""
    start = time.perf_counter()
    result = fn()
    elapsed = time.perf_counter() - start
    tracemalloc.start()
    fn()
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return result, elapsed, peak


def anchor_read(path: Path, system) -> pd.DataFrame:
    """python-can reader + cantools decode + merge_asof onto the anchor frames."""
    db = system.load_dbc()
    records = {}
    for msg in can.LogReader(str(path)):
        decoded = db.decode_message(msg.arbitration_id, msg.data)
        for name, sig in system.signals.items():
            if sig.can_id == msg.arbitration_id:
                records.setdefault(name, []).append((msg.timestamp, decoded[sig.dbc_signal]))
    anchor = system.roles.sample_anchor
    table = pd.DataFrame(records[anchor], columns=["t", anchor])
    for name, rows in records.items():
        if name != anchor:
            other = pd.DataFrame(rows, columns=["t", name])
            table = pd.merge_asof(table, other, on="t", direction="backward",
                                  tolerance=0.8 * system.sample_time)
    return table


def main() -> None:
    system = load_system("dc_motor")
    rows = []
    result, sim_s, sim_mem = timed(lambda: simulate(system, scenario("nominal", SIM_SECONDS), SIM_SECONDS, 1))
    frames = len(result.frames)
    rows.append((f"simulate nominal, {SIM_SECONDS:.0f} s", f"{SIM_SECONDS / sim_s:,.0f}x real time",
                 "1x (hardware testbed)", f"{sim_s:.2f} s, {sim_mem / 1e6:.0f} MB peak"))
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "nominal.log"
        write_outputs(result, [path])
        ours, ours_s, ours_mem = timed(lambda: read_log(path, system))
        theirs, theirs_s, theirs_mem = timed(lambda: anchor_read(path, system))
    rows.append((f"read .log -> samples, {frames:,} frames", f"{frames / ours_s / 1e3:,.0f} k frames/s "
                 f"({ours_mem / 1e6:.0f} MB)", f"{frames / theirs_s / 1e3:,.0f} k frames/s ({theirs_mem / 1e6:.0f} MB)",
                 f"{len(ours.samples):,} samples; anchor keeps no frame table, no grid checks"))
    width = [max(len(r[i]) for r in rows + [("what", "idtool", "anchor", "notes")]) for i in range(4)]
    header = ("what", "idtool", "anchor", "notes")
    for r in [header, tuple("-" * w for w in width)] + rows:
        print(" | ".join(c.ljust(w) for c, w in zip(r, width)))


if __name__ == "__main__":
    main()
