"""`idtool localize`: derive the attack characterization table from simulations and judge it."""

from __future__ import annotations

import argparse

from ..localize import LocalizeOptions
from ..stages import localize_stage
from ..system import load_system
from . import count

__all__ = ["add_parser", "run"]


def add_parser(sub: argparse._SubParsersAction, summary: str) -> None:
    p = sub.add_parser("localize", help=summary,
                       description="Run the calibrated detectors on simulations of nominal operation and of every "
                                   "scenario S1-S13 (varying seed, setpoints, load, attack start and magnitude), "
                                   "derive the table of residual patterns -> attack target and class from what "
                                   "they show, and report detection, delay, false alarms and localization accuracy "
                                   "on held-out runs, beside the paper's Table II and a plant-only baseline.")
    p.add_argument("--runs", type=count(2, 1_000_000), default=10,
                   help="runs per scenario; half build the table, half are held out")
    p.add_argument("--seed", type=count(), default=0)
    p.add_argument("--sensitivity-runs", type=count(0, 1_000_000), metavar="N",
                   help="runs per magnitude in the search for each attack's smallest detected magnitude (default: "
                        "--runs; 0: not searched, the table at the description's magnitudes)")
    p.add_argument("--jobs", type=count(1, 256), default=1, help="processes to spread the runs over")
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
    system = load_system(args.system)
    options = LocalizeOptions(runs=args.runs, seed=args.seed, jobs=args.jobs, platform=tuple(args.platform),
                              clocks=args.clocks, testbed=args.testbed, sensitivity_runs=args.sensitivity_runs)
    print(localize_stage(system, args.system, args.calibration, args.model, args.output, options))
    return 0
