"""`idtool identify`: models of every monitored loop from logs, and their validation report."""

from __future__ import annotations

import argparse

from ..ident.identify import METHODS, IdentifyOptions
from ..stages import identify_stage
from ..system import load_system

__all__ = ["add_parser", "run"]


def add_parser(sub: argparse._SubParsersAction, summary: str) -> None:
    p = sub.add_parser("identify", help=summary,
                       description="Identify every loop of the system description (plant, controller, "
                                   "context) as discrete state space from one or more logs, with a "
                                   "validation report; write generated/model.json.")
    p.add_argument("logs", nargs="*", metavar="LOG",
                   help="CSV or CAN logs, several combined (default: the system's [datasets] identify logs)")
    p.add_argument("--system", default="dc_motor", help="built-in system name or path to a system TOML")
    p.add_argument("--method", default="auto", choices=METHODS,
                   help="plant estimator: auto (output error on open-loop logs, setpoint IV on closed-loop "
                        "ones), oe, iv, arx (biased: for comparison only)")
    p.add_argument("--detrend", action="store_true",
                   help="remove each log's linear drift from every signal first (slopes reported, not modelled)")
    p.add_argument("-o", "--output", default="generated/model.json", metavar="FILE", help="model artifact")
    p.add_argument("--channel", help="the system's bus in CAN logs of several channels (as the logs name it)")
    p.add_argument("--open-loop", action="append", default=[], metavar="LOG",
                   help="a log to take as open loop whatever its data say (repeatable; added to the logs)")
    p.add_argument("--closed-loop", action="append", default=[], metavar="LOG",
                   help="a log to take as closed loop whatever its data say (repeatable; added to the logs)")
    p.add_argument("--json", action="store_true", help="print the report as JSON instead of text")
    p.add_argument("--plot", metavar="DIR", help="write PNGs of measured vs simulated output and residual tests")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    system = load_system(args.system)
    modes = {p: "open" for p in args.open_loop} | {p: "closed" for p in args.closed_loop}
    logs = [*args.logs, *(p for p in modes if p not in args.logs)] or system.default_logs("identify")
    options = IdentifyOptions(method=args.method, detrend=args.detrend, channel=args.channel, modes=modes)
    print(identify_stage(system, logs, args.output, options, args.plot, args.json))
    return 0
