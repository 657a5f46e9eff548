"""`idtool simulate`: run the networked testbed for one scenario and write its logs."""

from __future__ import annotations

import argparse

from ..errors import InputError
from ..sim import SCENARIO_NAMES, parse_load, scenario, simulate, write_outputs
from ..sim.outputs import check_output_paths
from ..sim.run import check_run
from ..sim.scenarios import read_attack_file, with_extra
from ..sim.testbed import with_clocks
from ..system import load_system
from . import count, real

__all__ = ["add_parser", "run"]


def add_parser(sub: argparse._SubParsersAction, summary: str) -> None:
    p = sub.add_parser("simulate", help=summary,
                       description="Simulate the networked closed loop (each ECU on a simulated CAN bus) "
                                   "for one scenario of the paper's Table I, and write the sampled CSV "
                                   "and/or the raw CAN log (the suffix chooses: .csv, .log, .asc).")
    p.add_argument("--scenario", required=True, metavar="NAME",
                   help=f"one of {', '.join(SCENARIO_NAMES)}")
    p.add_argument("--system", default="dc_motor", help="built-in system name or path to a system TOML")
    p.add_argument("--duration", type=real(0, above=True), default=30.0, help="seconds to simulate (default 30)")
    p.add_argument("--seed", type=count(), default=0, help="random seed; same seed -> identical files")
    p.add_argument("--load", action="append", metavar="START:STOP:TORQUE[:RAMP[:CHANNEL]]", default=None,
                   help="load episode in s and the system's load unit (DC motor: N m of torque; lane keeping: N of "
                        "side wind, or degrees of road bank with CHANNEL bank); repeatable; replaces the scenario's own load")
    p.add_argument("--no-load", action="store_true", help="remove the scenario's load episodes")
    p.add_argument("--magnitude", type=real(), default=None,
                   help="attack magnitude, of the kind the system's [scenarios] table gives (default: its "
                        "value; for the DC motor 0.10 = +10 %% of the signal's current value)")
    p.add_argument("--attack-window", nargs=2, type=real(0), metavar=("START", "STOP"),
                   help="attack start and stop in s (default: the middle third of the run)")
    p.add_argument("--attack-file", metavar="CSV",
                   help="add the attack sequences of this file (point,signal,t_s,offset: what `idtool assess` "
                        "writes as the worst stealthy attacks) to the scenario, scaled by --magnitude (default 1)")
    p.add_argument("--attack-start", type=real(0), default=None, metavar="S",
                   help="when the --attack-file sequence starts, in s (default: a third into the run)")
    p.add_argument("--clocks", metavar="PROFILE", help="the testbed's ECU clocks: ideal, or one of the system's "
                                                       "[simulator.clock_profiles] (drift, send jitter, frame loss)")
    p.add_argument("-o", "--output", action="append", required=True, metavar="FILE",
                   help="output file, repeatable: .csv (sampled signals + ground truth), .log or .asc (CAN)")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    check_output_paths(args.output)
    if args.attack_window and args.attack_window[1] <= args.attack_window[0]:
        raise InputError("--attack-window", f"{args.attack_window[0]:g} {args.attack_window[1]:g}: the stop must come "
                                            "after the start")
    system = load_system(args.system)
    if args.clocks is not None:
        system = with_clocks(system, args.clocks)
    chosen = scenario(args.scenario, args.duration, None if args.attack_file else args.magnitude,
                      tuple(args.attack_window) if args.attack_window else None, system=system)
    if args.no_load:
        chosen = with_extra(chosen, loads=())
    if args.load:
        chosen = with_extra(chosen, loads=tuple(parse_load(text) for text in args.load))
    if args.attack_file:
        start = args.attack_start if args.attack_start is not None else round(args.duration / 3.0, 3)
        scale = 1.0 if args.magnitude is None else args.magnitude
        chosen = with_extra(chosen, attacks=read_attack_file(args.attack_file, system, start, scale))
    check_run(system, chosen, args.duration, windows=True)
    result = simulate(system, chosen, args.duration, args.seed)
    written = write_outputs(result, args.output)
    injected = sum(f.injected for f in result.frames)
    print(f"{chosen.name}: {result.samples} samples, {len(result.frames)} frames"
          f"{f' ({injected} injected)' if injected else ''}")
    for path in written:
        print(f"  wrote {path}")
    return 0
