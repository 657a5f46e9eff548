"""`idtool check --system FILE [LOG ...]`: validate a description against its DBC and logs."""

from __future__ import annotations

import argparse

from ..check import check_system, timing_lines, warmup_lines
from ..detectors.artifact import load_model, read_artifact
from ..health import health, health_lines
from ..localize.sensitivity_report import sensitivity_lines
from ..system import load_system

__all__ = ["add_parser", "run"]


def add_parser(sub: argparse._SubParsersAction, summary: str) -> None:
    p = sub.add_parser("check", help=summary,
                       description="Load the system description (every key, the DBC's messages and signals), read "
                                   "the logs as the stages will (refusing what they would refuse, with the file and "
                                   "the place), and say what each stage will be able to do: the loops it can "
                                   "identify from them, the detectors calibrate can build, the testbed localize "
                                   "will use and the scenarios it cannot run, the C codegen will write.")
    p.add_argument("logs", nargs="*", metavar="LOG", help="logs the stages will read (CSV or CAN)")
    p.add_argument("--system", required=True, help="built-in system name or path to a system TOML")
    p.add_argument("--channel", help="the system's bus in CAN logs of several channels")
    p.add_argument("--calibration", help="a calibration.json of this system: also say how long each detector's "
                                         "filter runs time-varying after the IDS starts (its warm-up), and with "
                                         "--model, each detector's health")
    p.add_argument("--model", help="the model.json the calibration was made from (for the health verdicts)")
    p.add_argument("--localization", help="a localization.json of this system: also say the smallest attack of each "
                                          "scenario the IDS detects")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    system = load_system(args.system)
    lines = check_system(system, args.logs, args.channel)
    if args.calibration:
        lines += warmup_lines(system, args.calibration)
        cal = read_artifact(args.calibration, system, "calibration", "run `idtool calibrate` first")
        lines += timing_lines(args.calibration, cal)
        if args.model:
            model = load_model(args.model, system)
            lines += ["health of each detector:", *health_lines(health(system, model, cal))]
    if args.localization:
        loc = read_artifact(args.localization, system, "localization", "run `idtool localize` first")
        lines += sensitivity_lines(loc.get("sensitivity"))
    for line in lines:
        print(line)
    return 0
