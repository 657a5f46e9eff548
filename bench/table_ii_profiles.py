"""Which platform semantics come closest to the paper's Table II: `.venv/bin/python bench/table_ii_profiles.py`.

The pattern an attack leaves depends on how the ECUs consume duplicated frames (the system
description's [platform]). This runs the localization campaign (--runs per scenario, the
committed calibration, which describes the physics) under every combination of
controller_trigger, actuator_apply and ids_sample and prints, per combination, how many of
Table II's eight rows the derived table reproduces, which, the worst detection rate and
localization accuracy, and the time the campaign took (every combination runs in lockstep
batches, sim/batch.py).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from quality import worst  # noqa: E402  (bench/quality.py)

from toolchain.localize import LocalizeOptions, localize  # noqa: E402
from toolchain.system import load_system  # noqa: E402

COMBINATIONS = [(trigger, apply, sample) for trigger in ("each_frame", "periodic_latest")
                for apply in ("each_frame", "latest") for sample in ("last", "first")]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=40)
    ap.add_argument("--jobs", type=int, default=2)
    args = ap.parse_args()
    system = load_system("dc_motor")
    cal, model = str(REPO / "generated" / "calibration.json"), str(REPO / "generated" / "model.json")
    print(f"{'controller_trigger':18s} {'actuator_apply':14s} {'ids_sample':10s} {'rows agree':>10s} "
          f"{'which (Table II order)':>22s} {'worst detection':>16s} {'worst localized':>16s} {'time':>7s}")
    for trigger, apply, sample in COMBINATIONS:
        platform = (f"controller_trigger={trigger}", f"actuator_apply={apply}", f"ids_sample={sample}")
        t = time.perf_counter()
        result = localize(system, "dc_motor", cal, model, LocalizeOptions(runs=args.runs, jobs=args.jobs, platform=platform))
        wall = time.perf_counter() - t
        agrees = [c["agrees"] for c in result["paper_table_ii"]]
        w = worst(result["quality"])
        (det_name, det), (loc_name, loc) = w["detection_rate"], w["localization_accuracy"]
        which = "".join("x" if a else "." for a in agrees)
        print(f"{trigger:18s} {apply:14s} {sample:10s} {sum(agrees):6d} of {len(agrees)} {which:>22s} "
              f"{det:10.0%} {det_name:>5s} {loc:10.0%} {loc_name:>5s} {wall:6.1f}s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
