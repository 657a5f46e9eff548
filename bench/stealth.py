"""The worst stealthy attacks of `idtool assess`, verified in noisy testbeds, and the detectors
compared by their bound at the same false-alarm target: `make bench` (or
`.venv/bin/python bench/stealth.py`).

Verification: for the DC motor and lane keeping, the sensor and the actuator attacks on the
first plant output, solved over 10 s with the noise margin `--margin auto` finds in the
calibration's own nominal residuals (the share of each threshold's square root the attacker
leaves to the noise) and the thresholds at their nominal context, injected into the physics testbed
and the model-based testbed, RUNS noisy runs each beside their twins without the attack
(toolchain.stealth_check). Goals: no alarm in at least 95 % of the runs; the median deviation
reached within 20 % of the bound; the attack scaled by 1.2 alarms in most runs.

Comparison: calibration.json's, as calibrate computed it (calibrate.impact): the paper's
plant-only fixed-threshold baseline, the paper's adaptive estimation and thresholding, and
idtool's chosen detectors, each without and with the CUSUM on top, noise-free, over 10 s.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

from figures import Figure, at_least, at_most, write
from machine import load

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from toolchain.assess import assess, deviation_text  # noqa: E402
from toolchain.stealth_check import check_entry  # noqa: E402
from toolchain.system import load_system  # noqa: E402

SYSTEMS = {"dc_motor": REPO / "generated", "lane_keeping": REPO / "generated" / "lane_keeping"}
HORIZON_S = 10.0
MARGIN = "auto"
RUNS = 50
TOLERANCE = 0.2  # the median deviation reached within this share of the bound


def main() -> None:
    before = load()
    figures = []
    print(f"worst stealthy attacks over {HORIZON_S:g} s, noise margin {MARGIN}, {RUNS} noisy runs each")
    print(f"{'system':13s} {'attack':28s} {'testbed':8s} {'margin':>6s} {'bound':>9s} {'silent':>7s} {'reached':>8s} "
          f"{'x1.2 alarms':>11s}")
    started = time.perf_counter()
    for name, root in SYSTEMS.items():
        system = load_system(name)
        cal, model = root / "calibration.json", root / "model.json"
        output = system.roles.plant_outputs[0]
        result = assess(system, cal, model, HORIZON_S, ("sensor_output", "actuator_input"), MARGIN, "nominal")
        entries = [e for e in result["entries"] if e["output"] == output and e["bound"]
                   and e["signal"] in (output, system.roles.plant_inputs[0])]
        for e in entries:
            for testbed in ("physics", "model"):
                c = check_entry(system, cal, model, e, RUNS, testbed=testbed)
                loud = check_entry(system, cal, model, e, RUNS, testbed=testbed, scale=1.2)
                what = f"{name} {e['point']} {e['signal']} ({testbed})"
                print(f"{name:13s} {e['point'] + ' ' + e['signal']:28s} {testbed:8s} {e['margin']:6.2f} {e['bound']:9.4g} "
                      f"{c.silent_share:7.0%} {c.reached_share:8.2f} {1 - loud.silent_share:11.0%}")
                figures += [at_least(f"{what}: runs without an alarm", 100 * c.silent_share, 95, "%"),
                            Figure(f"{what}: median deviation reached / bound", c.reached_share, "",
                                   goal=f"{1 - TOLERANCE:g} to {1 + TOLERANCE:g}",
                                   met=bool(abs(c.reached_share - 1) <= TOLERANCE)),
                            Figure(f"{what}: runs that alarm with the attack x1.2", 100 * (1 - loud.silent_share), "%",
                                   goal="> 50 %", met=bool(loud.silent_share < 0.5))]
    checked = time.perf_counter() - started

    for name, root in SYSTEMS.items():
        system = load_system(name)
        impact = json.loads((root / "calibration.json").read_text())["impact"]
        unit = system.signals[impact["output"]].unit
        print(f"\n{name}: stealthy bound on {impact['output']} over {impact['horizon_s']:g} s at the same P (noise-free)")
        for row in impact["rows"]:
            print(f"  {deviation_text(row['bound'], unit):>14s}  {deviation_text(row['with_cusum'], unit):>14s} with CUSUM  "
                  f"{row['detectors']}")
        rows = {r["detectors"]: r for r in impact["rows"]}
        chosen = rows["idtool's chosen detectors"]
        baseline = next(r for k, r in rows.items() if k.startswith("the paper's baseline"))
        paper = [r for k, r in rows.items() if k.startswith("the paper's adaptive")]
        anchor = "; ".join([f"paper's baseline {deviation_text(baseline['bound'], unit)}"]
                           + [f"{r['detectors'].split(' (')[0].removeprefix('the ')} {deviation_text(r['bound'], unit)}"
                              for r in paper])
        figures += [at_most(f"{name}: stealthy bound, idtool's chosen detectors", chosen["bound"],
                            min(r["bound"] for r in paper) if paper else chosen["bound"], unit, anchor),
                    Figure(f"{name}: stealthy bound, idtool's chosen detectors with CUSUM", chosen["with_cusum"], unit)]
    after = load()
    print(f"\n{len(figures)} figures; the simulation checks took {checked:.0f} s")
    write("stealth", f"worst stealthy attacks verified in noisy testbeds (margin {MARGIN}, {RUNS} runs), and the "
                     "detectors compared by their bound", figures, before, after)


if __name__ == "__main__":
    main()
