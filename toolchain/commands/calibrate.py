"""`idtool calibrate`: Kalman Q/R from data and thresholds for a false-alarm target, per loop."""

from __future__ import annotations

import argparse

from ..calibrate.impact import IMPACT_HORIZON
from ..calibrate.search import CHOOSE_BY, ESTIMATIONS, THRESHOLDS, CalibrateOptions
from ..errors import InputError
from ..stages import calibrate_stage
from ..system import load_system
from . import count, real

__all__ = ["add_parser", "run"]


def add_parser(sub: argparse._SubParsersAction, summary: str) -> None:
    p = sub.add_parser("calibrate", help=summary,
                       description="Configure one detector per monitored loop: steady-state Kalman filter with "
                                   "Q, R from the data (ALS, cross-checked by innovation ML), a threshold on the "
                                   "residual power for the per-sample false-alarm probability --pfa, and context "
                                   "awareness (adaptive estimation or adaptive thresholding) scored on load logs.")
    p.add_argument("logs", nargs="*", metavar="LOG",
                   help="nominal logs, no load and no attack (default: the system's [datasets] nominal logs)")
    p.add_argument("--pfa", type=real(0, 0.5, above=True), required=True, help="per-sample false-alarm probability, e.g. 1e-6")
    p.add_argument("--load", nargs="+", default=None, metavar="LOG",
                   help="logs with load episodes, for context awareness (default: the system's [datasets] load logs)")
    p.add_argument("--model", default="generated/model.json", help="from idtool identify")
    p.add_argument("--system", default="dc_motor", help="built-in system name or path to a system TOML")
    p.add_argument("--seed", type=count(), default=0, help="seed of the Monte Carlo and of the simulated S2 check")
    p.add_argument("--choose", action="append", default=[], metavar="LOOP=ESTIMATION/THRESHOLD",
                   help="force a loop's context handling, e.g. speed=adaptive/fixed (the paper's adaptive "
                        "estimation) or speed=fixed/adaptive (adaptive thresholding); estimation: fixed, adaptive, "
                        "additive, disturbance, scheduled, adaptive-scheduled; threshold: fixed, adaptive")
    p.add_argument("--require-consistent", action="store_true",
                   help="fail (exit 2, nothing written) unless every loop's tuning is accepted: mean NIS inside "
                        "its interval and Ljung-Box-white innovations on the nominal logs (without it, an "
                        "unaccepted tuning is kept, marked \"accepted\": false, and warned about)")
    p.add_argument("--impact-horizon", type=real(0, 86_400), default=IMPACT_HORIZON, metavar="S",
                   help="seconds over which each option's stealthy bound is computed (idtool assess's program, "
                        f"noise-free; default {IMPACT_HORIZON:g}; 0: none)")
    p.add_argument("--choose-by", choices=CHOOSE_BY, default="alarms",
                   help="alarms (default): the fewest false alarms under load among the options that detect the "
                        "simulated attacks; impact: the smallest stealthy bound among those with no more false "
                        "alarms under load than --pfa")
    p.add_argument("--channel", help="the system's bus in CAN logs of several channels (as the logs name it; "
                                     "recorded with each log, for codegen)")
    p.add_argument("-o", "--output", default="generated/calibration.json", metavar="FILE")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    system = load_system(args.system)
    choices = {}
    for text in args.choose:
        loop, _, rest = text.partition("=")
        estimation, _, threshold = rest.partition("/")
        if loop not in system.loops or estimation not in ESTIMATIONS or threshold not in THRESHOLDS:
            raise InputError("--choose", f"expected LOOP=ESTIMATION/THRESHOLD with LOOP one of {', '.join(system.loops)}, "
                                         f"ESTIMATION one of {', '.join(ESTIMATIONS)}, THRESHOLD one of "
                                         f"{', '.join(THRESHOLDS)}; got {text!r}")
        choices[loop] = (estimation, threshold)
    nominal = args.logs or system.default_logs("nominal")
    load = args.load if args.load is not None else (system.default_logs("load") if "load" in system.datasets else [])
    options = CalibrateOptions(pfa=args.pfa, seed=args.seed, choices=choices, channel=args.channel,
                               impact_horizon=args.impact_horizon or None, choose_by=args.choose_by,
                               require_consistent=args.require_consistent)
    print(calibrate_stage(system, args.model, nominal, load, args.output, options))
    return 0
