"""`idtool codegen`: render the IDS ECU's C from the calibrated configuration."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..artifacts import AtomicOutputs
from ..codegen import build_config, render
from ..codegen.render import TARGETS
from ..errors import InputError
from ..system import load_system
from . import add_localization_argument, localization_of


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("codegen", help="generate the IDS ECU's C (ids_config.h, ids.h, ids.c)",
                       description="Render the calibrated detectors, the context indicator, the localization "
                                   "table and the CAN layouts into C: float32, no heap, no stdio, tables in "
                                   "flash on AVR. Identical inputs give byte-identical files.")
    p.add_argument("--target", choices=TARGETS, default="avr")
    p.add_argument("--numeric", choices=("float", "fixed"), default="float",
                   help="float32, or fixed point for 8-bit targets: int16 counts of per-variable binary units (int32 where 16 bits cannot resolve a residual)")
    p.add_argument("--calibration", default="generated/calibration.json")
    p.add_argument("--model", default="generated/model.json")
    add_localization_argument(p)
    p.add_argument("--system", default="dc_motor", help="built-in system name or path to a system TOML")
    p.add_argument("-o", "--output", default=None, metavar="DIR",
                   help="default: generated/<target>/ (float) or generated/<target>-fixed/")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    system = load_system(args.system)
    try:
        cfg = build_config(system, args.calibration, args.model, localization_of(args))
        files = render(cfg, args.target, args.numeric)
    except ValueError as exc:
        raise InputError(args.calibration, str(exc)) from None
    out_dir = Path(args.output or f"generated/{args.target}" + ("-fixed" if args.numeric == "fixed" else ""))
    with AtomicOutputs() as out:
        for name, content in files.items():
            out.write_bytes(out_dir / name, content)
    print(f"{len(cfg.loops)} loops ({', '.join(f'{lp.name}: {lp.kind}' for lp in cfg.loops)}), "
          + (f"{len(cfg.patterns)} localization rows" if cfg.localized else "no localization (detection only)")
          + f", decision latency {cfg.lead} samples")
    print(f"wrote {', '.join(str(out_dir / n) for n in files)}")
    return 0
