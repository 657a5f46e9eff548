"""The speed detector's decision latency against false alarms under load: `.venv/bin/python bench/latency_tradeoff.py`.

The scheduled speed detector runs its load gain from `lead` samples before the context (DC
current) rises above its nominal band, so an alarm is final `lead` samples late. A load shows
in the speed before the current sensor's RC filter (0.13 s, 2.6 samples) lets the context
cross the band: a short lead leaves load onsets as false alarms, a long one delays every
detection. This recalibrates with each lead (calibrate's SCHEDULE_LEAD) and runs the
campaign on every scenario (--runs per scenario, half held out), printing what each lead gives
beside the goals.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from quality import worst  # noqa: E402  (bench/quality.py)

from toolchain.calibrate import search as calibration  # noqa: E402
from toolchain.localize import LocalizeOptions, localize  # noqa: E402
from toolchain.system import load_system  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--leads", type=int, nargs="+", default=[2, 3, 4, 6, 8])
    ap.add_argument("--runs", type=int, default=200)
    ap.add_argument("--jobs", type=int, default=2)
    args = ap.parse_args()
    system = load_system("dc_motor")
    model = str(REPO / "generated" / "model.json")
    nominal, load = system.default_logs("nominal"), system.default_logs("load")
    print(f"{'lead':>4s} {'S1 FA/h':>8s} {'attack runs FA/h':>17s} {'worst detection':>16s} "
          f"{'median delay, +bias':>20s} {'worst localized':>16s}")
    print(f"{'goal':>4s} {0:8.1f} {'':>17s} {'>= 99 %':>16s} {'<= 3':>20s} {'>= 99 %':>16s}")
    with tempfile.TemporaryDirectory() as tmp:
        for lead in args.leads:
            calibration.SCHEDULE_LEAD = lead
            cal = Path(tmp) / f"calibration-{lead}.json"
            options = calibration.CalibrateOptions(pfa=1e-6)
            cal.write_bytes(calibration.calibrate(system, model, nominal, load, options).to_json_bytes())
            result = localize(system, "dc_motor", str(cal), model, LocalizeOptions(runs=args.runs, jobs=args.jobs))
            w = worst(result["quality"])
            (det_name, det), (loc_name, loc), (d_lo, d_hi) = w["detection_rate"], w["localization_accuracy"], w["delays"]
            s1 = result["quality"]["scenarios"]["S1"]["false_alarms_per_hour"]
            print(f"{lead:4d} {s1:8.1f} {w['false_alarms_per_hour']:13.1f} max {det:11.0%} {det_name:>4s} "
                  f"{d_lo:9.0f} - {d_hi:<9.0f} {loc:11.0%} {loc_name:>4s}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
