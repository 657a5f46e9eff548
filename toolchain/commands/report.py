"""`idtool report`: the HTML report with the paper's kind of figures."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..stages import report_stage
from ..system import load_system
from . import add_localization_argument, localization_of

__all__ = ["add_parser", "run"]


def add_parser(sub: argparse._SubParsersAction, summary: str) -> None:
    p = sub.add_parser("report", help=summary,
                       description="Identification fits and residual tests, residual powers against thresholds "
                                   "for every scenario (like the paper's Figs. 3-5), the derived localization table "
                                   "beside Table II, calibration, the baseline and the generated C's footprint.")
    p.add_argument("--calibration", default="generated/calibration.json")
    p.add_argument("--model", default="generated/model.json")
    add_localization_argument(p)
    p.add_argument("--code", nargs="*", default=None, metavar="DIR",
                   help="generated C folders to measure (default: the avr and avr-fixed folders beside the artifacts)")
    p.add_argument("--assessment", default=None, metavar="FILE",
                   help="idtool assess's assessment.json (default: the one beside the calibration, where it exists)")
    p.add_argument("--system", default="dc_motor", help="built-in system name or path to a system TOML")
    p.add_argument("-o", "--output", default="generated/report", metavar="DIR")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    system = load_system(args.system)
    base = Path(args.calibration).parent
    code = [Path(d) for d in args.code] if args.code is not None else [base / "avr", base / "avr-fixed"]
    assessment = Path(args.assessment) if args.assessment else base / "assessment.json"
    print(report_stage(system, args.calibration, args.model, localization_of(args), code, args.output,
                       assessment if args.assessment or assessment.is_file() else None))
    return 0
