"""Localization throughput: `make bench` (or `.venv/bin/python bench/localize.py`).

Issue target: 13 scenarios x 200 runs x 60 s of simulated time in <= 30 s wall on 2 cores.
Measured here: the whole campaign, as `idtool localize --runs 200 --jobs 2` runs it, on the
physics testbed (lockstep batches of runs, sim/batch.py) and on the model-based testbed (its runs
stepped together, sim/model_testbed.py; goal: no slower than the physics batches), and in the
same run the path they replaced, each run through the event simulator one by one, on a sample of
--sample runs per scenario, extrapolated. Real time
(a hardware testbed: 1 s per simulated second) and the target are printed beside them.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from machine import load, load_note  # noqa: E402

from toolchain.localize.montecarlo import ATTACK_SCENARIOS, Evaluator, plan, run_all  # noqa: E402
from toolchain.system import load_system  # noqa: E402

FULL_RUNS, DURATION, TARGET_S, SCENARIO_COUNT = 200, 60.0, 30.0, 13


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=FULL_RUNS, help="runs per scenario of the measured campaign")
    ap.add_argument("--sample", type=int, default=2, help="runs per scenario through the event simulator one by one")
    ap.add_argument("--jobs", type=int, default=2)
    args = ap.parse_args()
    system = load_system("dc_motor")
    scenarios = ATTACK_SCENARIOS + ("S1",)
    cal, model = str(REPO / "generated" / "calibration.json"), str(REPO / "generated" / "model.json")
    specs = plan(args.runs, 0, scenarios, DURATION, system)
    rows = []
    before = load()

    for testbed in ("physics", "model"):
        t = time.perf_counter()
        run_all(specs, "dc_motor", cal, model, args.jobs, testbed=testbed)
        wall = time.perf_counter() - t
        rows.append((f"idtool, {testbed} testbed, batches, {args.jobs} processes", len(specs) / wall,
                     wall * SCENARIO_COUNT * FULL_RUNS / len(specs)))

    sample = plan(args.sample, 0, scenarios, DURATION, system)
    ev = Evaluator("dc_motor", cal, model)
    t = time.perf_counter()
    for spec in sample:
        ev(spec)
    rate = len(sample) / (time.perf_counter() - t)
    rows.append(("event simulator one by one, 1 process", rate, SCENARIO_COUNT * FULL_RUNS / rate))

    total = SCENARIO_COUNT * FULL_RUNS
    after = load()
    print(f"{'':48s} {'runs/s':>8s} {'13x200x60 s campaign':>22s} {'x real time':>12s}")
    print(f"{'target':48s} {total / TARGET_S:8.1f} {TARGET_S:20.0f} s {total * DURATION / TARGET_S:12.0f}")
    print(f"{'hardware testbed (real time)':48s} {1 / DURATION:8.3f} {total * DURATION:20.0f} s {1:12.0f}")
    for name, rate, campaign in rows:
        print(f"{name:48s} {rate:8.1f} {campaign:20.1f} s {rate * DURATION:12.0f}")
    print(f"Machine {load_note(before, after)}.")
    print(f"(idtool measured on {len(specs)} runs of {DURATION:g} s; the one-by-one path on {len(sample)}, extrapolated)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
