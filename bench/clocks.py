"""The pipeline under realistic ECU clocks beside ideal ones: `make bench` (or
`.venv/bin/python bench/clocks.py`).

The DC motor's reference logs are simulated again with the testbed's `realistic` clock profile
(datasets/dc_motor/system.toml: per-ECU drift of -120..+240 ppm, send jitter up to 1.5-2.5 ms,
one frame in a thousand lost), with the same commands and seeds as the committed ones
(datasets/dc_motor/README.md). Then identify, calibrate (P = 1e-6) and localize (10 runs per
scenario, the runs on realistic clocks too) run on them, and the figures are printed beside the
committed pipeline's (ideal clocks): the fits, the calibrations' false alarms, detection, delays
and localization on held-out runs, and the false alarms of each IDS on a fresh 300 s nominal log
of realistic clocks.

Goals: every loop identified within 2 points of its ideal fit; no false alarm on the realistic
nominal log for the IDS calibrated on realistic logs; detection and localization as with ideal
clocks (every held-out attack run detected where the ideal pipeline detects it).
"""

from __future__ import annotations

import json
import sys
import tempfile
import time
from pathlib import Path

from machine import load, load_note
from realistic import REPO, StageFailed, calibrate_and_localize, identify, run, simulate_logs

GEN = REPO / "generated"


def alarms_on(log: Path, calibration: Path, model: Path, localization: Path) -> int:
    summary = json.loads(run(["detect", str(log), "--json", "--calibration", str(calibration), "--model", str(model),
                              "--localization", str(localization)]).strip().splitlines()[-1])
    return summary["alarms"]


def fits(model: Path) -> dict[str, float]:
    data = json.loads(model.read_text())
    return {name: v.get("fit_percent") for name, v in data["validation"].items()}


def quality(localization: Path) -> dict[str, dict]:
    return json.loads(localization.read_text())["quality"]["scenarios"]


OUTPUT = REPO / "docs" / "measurements" / "clocks.md"  # what README and docs/frames.md cite


def main() -> int:
    lines: list[str] = []

    def say(text: str = "") -> None:  # each line to the terminal and to OUTPUT
        lines.append(text)
        print(text)

    status = _run(say)
    OUTPUT.parent.mkdir(parents=True, exist_ok=True)
    OUTPUT.write_text("# The pipeline under realistic ECU clocks\n\nWritten by `bench/clocks.py` (`make bench`); "
                      "do not edit.\n\n```\n" + "\n".join(lines) + "\n```\n")
    return status


def _run(print) -> int:
    load_before = load()
    start = time.perf_counter()  # the whole comparison, simulation included
    failed = None
    with tempfile.TemporaryDirectory(prefix="idtool-clocks-") as tmp:
        d = Path(tmp)
        simulate_logs(d)
        fresh = d / "fresh.log"
        run(["simulate", "--scenario", "nominal", "--duration", "300", "--seed", "7", "--clocks", "realistic",
             "-o", str(fresh)])
        ideal_ids = (GEN / "calibration.json", GEN / "model.json", GEN / "localization.json")
        real_ids = (d / "calibration.json", d / "model.json", d / "localization.json")
        fa_ideal, fa_real = alarms_on(fresh, *ideal_ids), None
        fit_i, q_i, q_r = fits(GEN / "model.json"), quality(GEN / "localization.json"), {}
        identify(d)
        fit_r = fits(d / "model.json")
        try:
            calibrate_and_localize(d)
            fa_real, q_r = alarms_on(fresh, *real_ids), quality(d / "localization.json")
        except StageFailed as exc:
            failed = str(exc)
        seconds = time.perf_counter() - start
    load_after = load()
    print(f"pipeline under realistic ECU clocks ({seconds:.0f} s), {load_note(load_before, load_after)}")
    print(f"{'identify: fit %':32s} {'ideal':>8s} {'realistic':>10s}  goal: within 2 points")
    misses = []
    for name in fit_i:
        a, b = fit_i[name], fit_r.get(name)
        if a is None:  # a controller's law is judged by its residual, not a simulation fit
            print(f"  {name:30s} {'-':>8s} {'-':>10s}  (a controller law: no simulation fit)")
            continue
        ok = b is not None and b >= a - 2.0
        misses += [] if ok else [f"fit of {name}"]
        print(f"  {name:30s} {a:8.2f} {b if b is not None else float('nan'):10.2f}  {'met' if ok else 'MISSED'}")
    if failed:
        print(f"calibrate on the realistic logs: MISSED: {failed}")
        misses.append("calibration on realistic clocks")
    print(f"{'detect: alarms, 300 s nominal':32s} {'ideal IDS':>8s} {'realistic':>10s}  goal: 0 for the realistic IDS")
    print(f"  {'(realistic clocks)':30s} {fa_ideal:8d} {'-' if fa_real is None else fa_real:>10}  "
          f"{'met' if fa_real == 0 else 'MISSED'}")
    misses += [] if fa_real == 0 else ["false alarms of the realistic IDS"]
    print(f"{'localize (held-out runs)':32s} {'detected':>17s} {'delay median':>14s} {'localized':>15s}")
    for scen, qi in q_i.items() if q_r else ():
        qr = q_r.get(scen, {})
        if "detection_rate" not in qi:
            print(f"  {scen:8s} false alarms per hour: ideal {qi['false_alarms_per_hour']:.1f}, "
                  f"realistic {qr.get('false_alarms_per_hour', float('nan')):.1f}")
            continue
        det = f"{qi['detection_rate']:.0%} / {qr.get('detection_rate', 0):.0%}"
        delay = f"{qi.get('delay_median')} / {qr.get('delay_median')}"
        loc = f"{qi.get('localization_accuracy', 0):.0%} / {qr.get('localization_accuracy', 0):.0%}"
        ok = qr.get("detection_rate", 0) >= qi["detection_rate"]
        misses += [] if ok else [f"detection of {scen}"]
        print(f"  {scen:8s} {det:>23s} {delay:>14s} {loc:>15s}  {'met' if ok else 'MISSED'} (ideal / realistic)")
    print("missed: " + ", ".join(misses) if misses else "every goal met")
    return 0 if not misses else 1


if __name__ == "__main__":
    sys.exit(main())
