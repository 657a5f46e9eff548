"""`idtool assess` on the DC motor, 60 s horizon, every attack point: `make bench` (or
`.venv/bin/python bench/assess.py`).

Ours: the whole stage, as `idtool assess` runs it. That is reading the artifacts and the
calibration logs, then per attack point and signal the closed loop's state-space model and its
SOCP at a dozen horizons. The state-space form keeps the program sparse: the states are
variables, each sample's dynamics one equality.

The anchor, in the same run: the naive solve of the same bounds at the 60 s horizon alone. It
is one dense program per attack, with the attack sequence as the only variable and every
residual a dense lower-triangular Toeplitz matrix of the closed loop's impulse response (no
structure exploited). The bounds of the two are compared.

Goal: all loops and points within 10 s on 2 cores.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
from figures import Figure, at_most, write
from machine import load

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from toolchain.assess import assess, attack_box, attack_targets, dense_bound, deviation_model  # noqa: E402
from toolchain.detectors.artifact import load_detectors, load_model  # noqa: E402
from toolchain.detectors.detector import generating_loops  # noqa: E402
from toolchain.system import load_system  # noqa: E402

HORIZON_S = 60.0
GOAL_S = 10.0


def main() -> None:
    before = load()
    system = load_system("dc_motor")
    cal, model = REPO / "generated" / "calibration.json", REPO / "generated" / "model.json"
    start = time.perf_counter()
    result = assess(system, cal, model, HORIZON_S)
    ours = time.perf_counter() - start

    model_data = load_model(model, system)
    detectors = load_detectors(cal, system, model_data)
    generators = generating_loops(system, detectors)
    N = int(round(HORIZON_S / system.sample_time))
    start = time.perf_counter()
    dense = {}
    for point, signal in attack_targets(system, detectors, ("sensor_output", "actuator_input", "controller_input",
                                                             "controller_output", "masquerade")):
        dev = deviation_model(system, detectors, point, signal, generators)
        for output in system.roles.plant_outputs:
            dense[point, signal, output] = dense_bound(dev, detectors, output, N, 0.0, result["worst_context"],
                                                       attack_box(system, signal))
    naive = time.perf_counter() - start
    after = load()

    print(f"DC motor, {HORIZON_S:g} s ({N} samples), {len(result['entries'])} bounds")
    print(f"{'attack':36s} {'ours':>10s} {'naive dense':>12s}")
    worst = 0.0
    for e in result["entries"]:
        d = dense[e["point"], e["signal"], e["output"]]
        scale = max(abs(d), 1e-9)
        worst = max(worst, abs((e["bound"] or np.inf) - d) / scale if abs(d) > 1e-9 else abs(e["bound"] or 0.0))
        print(f"{e['point'] + ' ' + e['signal'] + ' -> ' + e['output']:36s} {e['bound']:10.4g} {d:12.4g}")
    print(f"time: ours {ours:.1f} s (12 horizons each), naive {naive:.1f} s (the 60 s horizon only); "
          f"largest relative difference of the bounds {worst:.1e}")
    write("assess", "idtool assess on the DC motor, 60 s horizon, every attack point", [
        at_most("all points, 60 s horizon (whole stage, a dozen horizons each)", ours, GOAL_S, "s",
                f"naive dense solve, the 60 s horizon alone: {naive:.1f} s"),
        Figure("largest relative difference, ours against the dense solve", worst, ""),
    ], before, after)


if __name__ == "__main__":
    main()
