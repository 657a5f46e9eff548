"""`idtool localize`: derive the attack characterization table from simulations and judge it."""

from __future__ import annotations

import argparse
import time
from collections import Counter
from pathlib import Path

from ..artifacts import AtomicOutputs
from ..errors import InputError
from ..localize import localize, to_csv, to_json_bytes, to_markdown
from ..progress import Progress
from ..system import load_system


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("localize", help="derive the attack localization table from Monte Carlo runs of S1-S13",
                       description="Run the calibrated detectors on simulations of nominal operation and of every "
                                   "scenario S1-S13 (varying seed, setpoints, load, attack start and magnitude), "
                                   "derive the table of residual patterns -> attack target and class from what "
                                   "they show, and report detection, delay, false alarms and localization accuracy "
                                   "on held-out runs, beside the paper's Table II and a plant-only baseline.")
    p.add_argument("--runs", type=int, default=10, help="runs per scenario; half build the table, half are held out")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--jobs", type=int, default=1, help="processes to spread the runs over")
    p.add_argument("--calibration", default="generated/calibration.json")
    p.add_argument("--model", default="generated/model.json")
    p.add_argument("--system", default="dc_motor", help="built-in system name or path to a system TOML")
    p.add_argument("--platform", action="append", default=[], metavar="KEY=VALUE",
                   help="change a platform semantic of the system description for these runs, e.g. "
                        "ids_sample=first, controller_trigger=periodic_latest, actuator_apply=latest, "
                        "injection_rate=1 (repeatable): the derived table follows")
    p.add_argument("--clocks", metavar="PROFILE", help="simulate the runs on this clock profile of the system's "
                                                       "testbed (ideal, or one of [simulator.clock_profiles])")
    p.add_argument("--testbed", choices=("physics", "model"),
                   help="where the runs are simulated: the system's physics testbed (default where it has one) or "
                        "the model-based testbed built from model.json, calibration.json and the calibration's logs")
    p.add_argument("-o", "--output", default="generated/localization.json", metavar="FILE",
                   help="the artifact; the same table is written beside it as .md and .csv")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    out_path = Path(args.output)
    if out_path.suffix.lower() != ".json":
        raise InputError(args.output, "the localization artifact must be a .json file")
    if args.jobs < 1:
        raise InputError("--jobs", f"must be at least 1, got {args.jobs}")
    system = load_system(args.system)
    started, how = time.perf_counter(), Counter()
    result = localize(system, args.system, args.calibration, args.model, args.runs, args.seed, args.jobs,
                      platform=tuple(args.platform), progress=Progress("localize: Monte Carlo runs"), how=how,
                      clocks=args.clocks, testbed=args.testbed)
    wall = time.perf_counter() - started
    markdown = to_markdown(result)
    with AtomicOutputs() as out:
        out.write_bytes(out_path, to_json_bytes(result))
        out.write_bytes(out_path.with_suffix(".md"), markdown.encode())
        out.write_bytes(out_path.with_suffix(".csv"), to_csv(result).encode())
    print(markdown)
    runs = sum(how.values())
    ways = "; ".join(way if n == runs else f"{n} {way}" for way, n in sorted(how.items()))
    print(f"{runs} runs in {wall:.1f} s ({runs / wall:.1f} runs/s on {args.jobs} process{'es' if args.jobs > 1 else ''}, {ways})")
    print(f"wrote {out_path}, {out_path.with_suffix('.md')}, {out_path.with_suffix('.csv')}")
    return 0
