"""`idtool calibrate`: Kalman Q/R from data and thresholds for a false-alarm target, per loop."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..artifacts import AtomicOutputs
from ..detect.calibrate import ESTIMATIONS, THRESHOLDS, calibrate
from ..errors import InputError, NumericalError
from ..progress import Progress
from ..system import load_system


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("calibrate", help="tune the Kalman filters and thresholds to a false-alarm target",
                       description="Configure one detector per monitored loop: steady-state Kalman filter with "
                                   "Q, R from the data (ALS, cross-checked by innovation ML), a threshold on the "
                                   "residual power for the per-sample false-alarm probability --pfa, and context "
                                   "awareness (adaptive estimation or adaptive thresholding) scored on load logs.")
    p.add_argument("logs", nargs="*", metavar="LOG",
                   help="nominal logs, no load and no attack (default: the system's [datasets] nominal logs)")
    p.add_argument("--pfa", type=float, required=True, help="per-sample false-alarm probability, e.g. 1e-6")
    p.add_argument("--load", nargs="+", default=None, metavar="LOG",
                   help="logs with load episodes, for context awareness (default: the system's [datasets] load logs)")
    p.add_argument("--model", default="generated/model.json", help="from idtool identify")
    p.add_argument("--system", default="dc_motor", help="built-in system name or path to a system TOML")
    p.add_argument("--seed", type=int, default=0, help="seed of the Monte Carlo and of the simulated S2 check")
    p.add_argument("--choose", action="append", default=[], metavar="LOOP=ESTIMATION/THRESHOLD",
                   help="force a loop's context handling, e.g. speed=adaptive/fixed (the paper's adaptive "
                        "estimation) or speed=fixed/adaptive (adaptive thresholding); estimation: fixed, adaptive, "
                        "additive, disturbance, scheduled, adaptive-scheduled; threshold: fixed, adaptive")
    p.add_argument("--require-consistent", action="store_true",
                   help="fail (exit 2, nothing written) unless every loop's tuning is accepted: mean NIS inside "
                        "its interval and Ljung-Box-white innovations on the nominal logs (without it, an "
                        "unaccepted tuning is kept, marked \"accepted\": false, and warned about)")
    p.add_argument("--channel", help="the system's bus in CAN logs of several channels (as the logs name it; "
                                     "recorded with each log, for codegen)")
    p.add_argument("-o", "--output", default="generated/calibration.json", metavar="FILE")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    if Path(args.output).suffix.lower() != ".json":
        raise InputError(args.output, "the calibration artifact must be a .json file")
    system = load_system(args.system)
    choices = {}
    for text in args.choose:
        loop, _, rest = text.partition("=")
        estimation, _, threshold = rest.partition("/")
        if loop not in system.loops or estimation not in ESTIMATIONS or threshold not in THRESHOLDS:
            raise InputError("--choose", f"expected LOOP=ESTIMATION/THRESHOLD with LOOP one of {', '.join(system.loops)}, "
                                         f"ESTIMATION one of {', '.join(ESTIMATIONS)}, THRESHOLD one of "
                                         f"{', '.join(THRESHOLDS)}; got {text!r}")
        choices[loop] = (estimation, threshold)
    nominal = args.logs or system.default_logs("nominal")
    load = args.load if args.load is not None else (system.default_logs("load") if "load" in system.datasets else [])
    result = calibrate(system, args.model, nominal, load, args.pfa, args.seed, choices=choices,
                       progress=Progress("calibrate: attack checks and loops"), channel=args.channel)
    rejected = [name for name, rep in result.reports.items() if not rep["consistency"]["accepted"]]
    if args.require_consistent and rejected:
        verdict = result.reports[rejected[0]]["consistency"]["verdict"]
        raise NumericalError(nominal[0], f"loop {rejected[0]!r}: no tuning accepted ({verdict})"
                                         + (f"; also {', '.join(rejected[1:])}" if rejected[1:] else ""))
    with AtomicOutputs() as out:
        out.write_bytes(args.output, result.to_json_bytes())
    for name, det in result.detectors.items():
        rep = result.reports[name]
        thr = rep["threshold"]
        noise = rep["noise"]
        kind = (f"g = {det.threshold:.4g}" if det.threshold_kind == "fixed"
                else f"g = {det.threshold_a:.4g} * c + {det.threshold:.4g}")
        if det.window_weights:
            kind += f" on a matched window of {det.window} (weights {', '.join(f'{w:.3f}' for w in det.window_weights)})"
        elif det.window > 1:
            kind += f" on the sum of {det.window} powers"
        if det.rounding_deadband:
            kind += f" on the residual beyond the command's rounding ({det.rounding_deadband:g})"
        print(f"{name}: Q = {noise['Q'].tolist()}, R = {noise['R'].tolist()} (ML: R = {noise['mle']['R'].tolist()}); "
              f"paper hand-set {noise['paper_hand_set']}")
        print(f"  K = {det.filt.K.ravel().round(6).tolist()}, Sigma = {det.filt.Sigma.ravel().round(6).tolist()}, "
              f"{det.estimation} estimation, {det.threshold_kind} threshold {kind} ({thr['basis']})")
        print(f"  false alarms: {thr['alarms_on_calibration_data']} in {thr['samples_used']} nominal samples, rate "
              f"<= {thr['pfa_upper_95']:.2g} at 95 %; {thr.get('claim', '')}")
        print(f"  consistency: mean NIS {rep['consistency']['mean_nis']:.3f} in {[round(v, 3) for v in rep['consistency']['nis_interval_99']]}"
              f", Ljung-Box p = {rep['consistency']['ljung_box_p']:.2g}")
        print(f"  chosen: {rep['chosen']['why']}")
        if not rep["consistency"]["accepted"]:
            print(f"  warning: tuning not accepted ({noise.get('used', 'als')} kept, the closest): "
                  f"{rep['consistency']['verdict']}")
    print(f"wrote {args.output}")
    return 0
