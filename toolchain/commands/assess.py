"""`idtool assess`: how far a stealthy attacker can push each plant output without an alarm."""

from __future__ import annotations

import argparse

from ..errors import InputError
from ..stages import assess_stage
from ..system import load_system
from . import real

__all__ = ["add_parser", "run"]


def add_parser(sub: argparse._SubParsersAction, summary: str) -> None:
    p = sub.add_parser("assess", help=summary,
                       description="For every attack point the system's topology has, the largest deviation of "
                                   "each plant output that an attacker who knows the models, the filters and the "
                                   "thresholds reaches with every residual below its threshold at every sample: a "
                                   "second-order cone program over the attack sequence (cvxpy), noise-free, with a "
                                   "noise margin. Writes the bound, its curve over time and the worst attack.")
    p.add_argument("--horizon", type=real(0, 86_400, above=True), default=60.0, metavar="S",
                   help="seconds of attack (default 60)")
    p.add_argument("--points", default=None, metavar="P,P",
                   help="attack points: sensor_output, actuator_input, controller_input, controller_output, "
                        "masquerade (default: every one the topology has)")
    p.add_argument("--margin", default="0",
                   help="the share of each threshold's square root left to the noise, 0 to < 1 (default 0); auto: "
                        "per bound, the smallest that keeps the worst attack silent on 95 %% of windows of the "
                        "calibration's own nominal residuals")
    p.add_argument("--context", choices=("worst", "nominal"), default="worst",
                   help="where the adaptive thresholds stand: worst (default), at the largest context of the "
                        "calibration logs; nominal, at their floor, as without a load")
    p.add_argument("--calibration", default="generated/calibration.json")
    p.add_argument("--model", default="generated/model.json")
    p.add_argument("--system", default="dc_motor", help="built-in system name or path to a system TOML")
    p.add_argument("-o", "--output", default="generated/assessment.json", metavar="FILE")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    system = load_system(args.system)
    points = tuple(p.strip() for p in args.points.split(",") if p.strip()) if args.points else None
    if args.margin == "auto":
        margin = "auto"
    else:
        try:
            margin = float(args.margin)
        except ValueError:
            raise InputError("--margin", f"must be a number in [0, 1) or auto, got {args.margin!r}") from None
    print(assess_stage(system, args.calibration, args.model, args.output, args.horizon, points, margin, args.context))
    return 0
