"""`idtool pipeline`: the whole job in one command, each stage skipped when up to date."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from ..assess import bound_lines
from ..codegen.measure import avr_cycles
from ..detectors.artifact import calibration_logs
from ..errors import InputError
from ..health import health, health_lines
from ..localize.sensitivity_report import sensitivity_lines
from ..pipeline import Pipeline
from ..system import load_system
from . import count, real

__all__ = ["add_parser", "run", "summary"]


def add_parser(sub: argparse._SubParsersAction, summary: str) -> None:
    p = sub.add_parser("pipeline", help=summary,
                       description="Run every stage on the system's default logs (datasets/<system>) or on yours, "
                                   "writing everything under --out; a stage whose inputs, arguments and outputs are "
                                   "unchanged since its last run (recorded in <out>/pipeline.json) is skipped.")
    p.add_argument("--system", default="dc_motor", help="built-in system name or path to a system TOML")
    p.add_argument("--identify-logs", nargs="+", default=None, metavar="LOG")
    p.add_argument("--nominal", nargs="+", default=None, metavar="LOG", help="nominal logs for calibration")
    p.add_argument("--load", nargs="*", default=None, metavar="LOG", help="load logs for calibration")
    p.add_argument("--pfa", type=real(0, 0.5, above=True), default=1e-6)
    p.add_argument("--runs", type=count(2, 1_000_000), default=10, help="Monte Carlo runs per scenario for localize")
    p.add_argument("--jobs", type=count(1, 256), default=2)
    p.add_argument("--seed", type=count(), default=0)
    p.add_argument("--target", action="append", default=None, choices=("avr", "host", "cortex-m"),
                   help="codegen targets (repeatable; default avr)")
    p.add_argument("--no-report", action="store_true")
    p.add_argument("--force", action="store_true", help="rerun every stage")
    p.add_argument("--out", default="generated", metavar="DIR")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    system = load_system(args.system)
    if args.jobs < 1:
        raise InputError("--jobs", f"must be at least 1, got {args.jobs}")
    pipe = Pipeline(system, args.system, Path(args.out), args.pfa, args.runs, args.jobs, args.seed,
                    tuple(args.target or ["avr"]), ("float", "fixed"), args.identify_logs, args.nominal, args.load,
                    not args.no_report)
    print(f"idtool pipeline: system {system.name!r} -> {args.out}/")
    pipe.run(force=args.force)
    print()
    print(summary(pipe))
    return 0


def localization_lines(loc: dict) -> list[str]:
    """What the IDS detects and the localization table, as the pipeline prints them; no table
    of attacks is said as such, not printed empty as a result."""
    lines = sensitivity_lines(loc.get("sensitivity"))
    attacked = [r for r in loc["rows"] if any(s != "S1" for s in r["scenarios"])]
    if not attacked:
        return lines + ["localization table: none. No scenario's attack was detected "
                        + ("at any magnitude its signal allows (above)" if loc.get("scenarios_undetected") else
                           "in the runs") + ": the IDS's alarms will read \"pattern not in the localization table\""]
    lines.append(f"localization table ({', '.join(loc['signals'])}):")
    for r in loc["rows"]:
        lines.append(f"  {' '.join(map(str, r['pattern']))}  -> {r['attack']:40s} ({', '.join(r['scenarios'])})")
    q = loc["quality"]["summary"]
    return lines + [f"  held out: detection >= {100 * q['min_detection_rate']:.0f} %, localization >= "
                    f"{100 * q['min_localization_accuracy']:.0f} %, false alarms in nominal and S1: "
                    f"{q['false_alarms_nominal_and_S1']}"]


def summary(pipe: Pipeline) -> str:
    p = pipe.paths()
    model = json.loads(p["model"].read_text())
    cal = json.loads(p["calibration"].read_text())
    loc = json.loads(p["localization"].read_text())
    lines = ["models (fit on held-out data: simulation; k-step prediction where marked):"]
    for name, v in model["validation"].items():
        fit = "    -" if v.get("fit_percent") is None else f"{v['fit_percent']:5.1f}"
        how = "  (10-step prediction: closed-loop data)" if "prediction" in v.get("fit_is", "") else ""
        lines.append(f"  {name:12s} {fit} %  structure {v.get('structure')}{how}")
    lines.append(f"detectors at P = {cal['pfa']:g} per sample:")
    for name, d in cal["detectors"].items():
        thr = d["threshold"]
        g = f"g = {thr['g']:.4g}" if thr["kind"] == "fixed" else f"g = {thr['a']:.4g} max(c, {thr['c0']:.3g}) + {thr['b']:.4g}"
        if d.get("window_weights"):
            g += f" (matched window of {d['window']})"
        elif d.get("window", 1) > 1:
            g += f" (sum of {d['window']} powers)"
        if d.get("rounding_deadband"):
            g += f" (beyond {d['rounding_deadband']:g} of rounding)"
        lines.append(f"  {name:12s} {d['estimation']['kind']:19s} {g:38s} achieved P {d['achieved_pfa']:.2g} "
                     f"(95 % bound {d['pfa_upper_95']:.2g})")
        if d["report"].get("regime", {}).get("adopted"):
            lines.append(f"  {'':12s} regime: {d['report']['regime']['rule']}")
    lines.append("health of each detector (what its evidence says of the IDS's sensitivity):")
    lines += health_lines(health(pipe.system, model, cal))
    if loc.get("testbed") == "model":
        lines.append("localization from the model-based testbed (no physics testbed simulates this system)"
                     + (f"; not run: {', '.join(loc['scenarios_not_run'])}" if loc.get("scenarios_not_run") else ""))
    lines += localization_lines(loc)
    assessment = json.loads(p["assessment"].read_text())
    lines.append(f"stealthy attacks (idtool assess, {assessment['entries'][0]['horizon_s']:g} s, noise-free): the largest "
                 "deviation with every residual below its threshold" if assessment["entries"] else "stealthy attacks: none")
    lines += bound_lines(pipe.system, assessment)
    lines.append("generated C:")
    for t in pipe.targets:
        for n in pipe.numerics:
            d = pipe.codegen_dir(t, n)
            sizes = ", ".join(f"{f.name} {f.stat().st_size} B" for f in sorted(d.glob("ids*")))
            lines.append(f"  {d}/: {sizes}")
            if t == "avr":
                trace = (None if pipe.system.testbed is not None else
                         calibration_logs(p["calibration"], cal, "the cycles run on it")["nominal"][0][0])
                cycles, why = avr_cycles(d, pipe.system, log=trace)
                lines.append(f"    ATmega328P, {n}: " + (f"{cycles['median']} cycles per step (median over {cycles['trace']}, "
                                                          f"max {cycles['max']}), peak stack {cycles['stack']} B"
                                                          if cycles else f"cycles not measured ({why})"))
    if pipe.report:
        lines.append(f"report: {p['report']}")
    return "\n".join(lines)
