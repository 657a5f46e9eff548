"""`idtool codegen`: render the IDS ECU's C from the calibrated configuration."""

from __future__ import annotations

import argparse

from ..codegen.render import TARGETS
from ..stages import codegen_stage
from ..system import load_system
from . import add_localization_argument, localization_of

__all__ = ["add_parser", "run"]


def add_parser(sub: argparse._SubParsersAction, summary: str) -> None:
    p = sub.add_parser("codegen", help=summary,
                       description="Render the calibrated detectors, the context indicator, the localization "
                                   "table and the CAN layouts into C: float32, no heap, no stdio, tables in "
                                   "flash on AVR. Identical inputs give byte-identical files.")
    p.add_argument("--target", choices=TARGETS, default="avr")
    p.add_argument("--numeric", choices=("float", "fixed"), default="float",
                   help="float32, or fixed point for 8-bit targets: int16 counts of per-variable binary units (int32 "
                        "where 16 bits cannot resolve a residual)")
    p.add_argument("--calibration", default="generated/calibration.json")
    p.add_argument("--model", default="generated/model.json")
    add_localization_argument(p)
    p.add_argument("--system", default="dc_motor", help="built-in system name or path to a system TOML")
    p.add_argument("-o", "--output", default=None, metavar="DIR",
                   help="default: generated/<target>/ (float) or generated/<target>-fixed/")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    system = load_system(args.system)
    out_dir = args.output or f"generated/{args.target}" + ("-fixed" if args.numeric == "fixed" else "")
    print(codegen_stage(system, args.calibration, args.model, localization_of(args), args.target, args.numeric, out_dir))
    return 0
