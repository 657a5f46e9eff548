"""Localization throughput: `make bench` (or `.venv/bin/python bench/localize.py`).

Issue target: 13 scenarios x 200 runs x 60 s of simulated time in <= 30 s wall on 2 cores.
Measured here on a sample of that campaign (every scenario, --runs per scenario, 60 s each),
serially and on 2 processes, and extrapolated to the full campaign; the anchor is the target
itself and real time (a hardware testbed runs 1 s per simulated second).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from toolchain.localize.montecarlo import ATTACK_SCENARIOS, plan, run_all  # noqa: E402
from toolchain.system import load_system  # noqa: E402

FULL_RUNS, DURATION, TARGET_S = 200, 60.0, 30.0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=8, help="runs per scenario in the measured sample (spawning 2 workers costs about 2 s, so a small sample hides the second core)")
    args = ap.parse_args()
    specs = plan(args.runs, 0, ATTACK_SCENARIOS + ("S1",), DURATION, load_system("dc_motor"))[: 13 * args.runs]
    cal, model = str(REPO / "generated" / "calibration.json"), str(REPO / "generated" / "model.json")
    rows = []
    for jobs in (1, 2):
        t = time.perf_counter()
        run_all(specs, "dc_motor", cal, model, jobs)
        wall = time.perf_counter() - t
        rate = len(specs) / wall
        rows.append((f"idtool, {jobs} process{'es' if jobs > 1 else ''}", rate, 13 * FULL_RUNS / rate,
                     len(specs) * DURATION / wall))
    print(f"{'':28s} {'runs/s':>8s} {'13x200x60 s campaign':>22s} {'x real time':>12s}")
    print(f"{'target (issue 5)':28s} {13 * FULL_RUNS / TARGET_S:8.1f} {TARGET_S:20.0f} s {13 * FULL_RUNS * DURATION / TARGET_S:12.0f}")
    print(f"{'hardware testbed (real time)':28s} {1 / DURATION:8.3f} {13 * FULL_RUNS * DURATION:20.0f} s {1:12.0f}")
    for name, rate, campaign, speed in rows:
        print(f"{name:28s} {rate:8.2f} {campaign:20.0f} s {speed:12.0f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
