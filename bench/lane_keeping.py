"""Closed-loop MIMO identification benchmark: the lane-keeping plant (4 states, steering ->
lateral and yaw error) from the 20-minute closed-loop reference log, idtool beside SIPPY.

    .venv/bin/python bench/lane_keeping.py [--sippy-python .venv-bench/bin/python]

The vehicle cannot be run open loop (it leaves its lane), so the data come from the LQG loop
itself, and the inputs correlate with the noise. idtool uses predictor-based subspace
identification (PBSID-opt); SIPPY (sippy_unipi 1.0.1) runs N4SID, MOESP and its closed-loop
PARSIM-K, all at order 4 on the same samples, each in its own process. Accuracy: the worst
magnitude and phase error of G(e^jwT) against the true discretized model over 0.3-10 rad/s, and
the fast pole pair (true 0.443 +- 0.243j).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from identify import run_worker  # noqa: E402

FREQUENCIES = np.array([0.3, 1.0, 3.0, 10.0])  # rad/s
TS = 0.1


def worker_idtool(path: str) -> dict:
    from toolchain.ident.subspace import pbsid

    data = np.load(path)
    u, y = data["u"], data["y"]
    cut = int(round(0.7 * len(u)))  # identify's split: the last 30 % choose the order
    start = time.perf_counter()
    m = pbsid([(u[:cut], y[:cut])], [(u[cut:], y[cut:])], centre=False)
    return {"seconds": time.perf_counter() - start, "A": m.A.tolist(), "B": m.B.tolist(), "C": m.C.tolist(),
            "D": m.D.tolist(), "order": int(m.A.shape[0])}


def worker_sippy(path: str, method: str) -> dict:
    from sippy_unipi import system_identification

    data = np.load(path)
    u, y = data["u"], data["y"]
    start = time.perf_counter()
    model = system_identification(y.T, u.T, method, SS_fixed_order=4, SS_f=20, SS_p=20)
    A, B, C, D = (np.atleast_2d(np.asarray(x, float)) for x in (model.A, model.B, model.C, model.D))
    return {"seconds": time.perf_counter() - start, "A": A.tolist(), "B": B.tolist(), "C": C.tolist(),
            "D": D.tolist(), "order": int(A.shape[0])}


def errors(result: dict, true) -> tuple[float, float, str]:
    """(worst |G/G_true| - 1, worst phase error in degrees, fast poles) over FREQUENCIES."""
    A, B, C, D = (np.asarray(result[k], float) for k in "ABCD")
    Ad, Bd, Cd = true
    mag, phase = 0.0, 0.0
    for w in FREQUENCIES:
        z = np.exp(1j * w * TS)
        ratio = (C @ np.linalg.solve(z * np.eye(A.shape[0]) - A, B) + D) / (Cd @ np.linalg.solve(z * np.eye(4) - Ad, Bd))
        mag = max(mag, float(np.max(np.abs(np.abs(ratio) - 1.0))))
        phase = max(phase, float(np.max(np.abs(np.angle(ratio, deg=True)))))
    poles = np.sort_complex(np.linalg.eigvals(A))
    fast = poles[np.argmin(np.abs(poles - (0.443 + 0.243j)))]
    return mag, phase, f"{fast.real:.3f} {'+-' if abs(fast.imag) > 1e-9 else ''} {abs(fast.imag):.3f}j"


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--sippy-python", default=str(ROOT / ".venv-bench" / "bin" / "python"))
    parser.add_argument("--timeout", type=float, default=300.0)
    parser.add_argument("--worker", nargs="+")
    args = parser.parse_args()
    if args.worker:
        tool, path, *rest = args.worker
        print(json.dumps(worker_idtool(path) if tool == "idtool" else worker_sippy(path, rest[0])))
        return
    from toolchain.logs import read_log
    from toolchain.sim.lane_keeping import LaneKeepingProfile, discrete_model
    from toolchain.system import load_system

    system = load_system("lane_keeping")
    table = read_log(ROOT / "datasets" / "lane_keeping" / "identify.csv", system).samples
    true = discrete_model(LaneKeepingProfile.from_system(system), system.sample_time, bus_units=True)
    with tempfile.TemporaryDirectory() as tmp:
        path = str(Path(tmp) / "data.npz")
        np.savez(path, u=table[["steering"]].to_numpy(), y=table[["lateral_error", "yaw_error"]].to_numpy())
        rows = [("idtool PBSID-opt (order chosen: BIC on held-out data)",
                 run_worker(sys.executable, ["idtool", path], args.timeout, __file__))]
        if Path(args.sippy_python).exists():
            for method in ("N4SID", "MOESP", "PARSIM-K"):
                rows.append((f"SIPPY 1.0.1 {method} (order 4)",
                             run_worker(args.sippy_python, ["sippy", path, method], args.timeout, __file__)))
        else:
            rows.append(("SIPPY", {"error": f"no bench venv at {args.sippy_python} (make bench creates it)"}))
    print(f"lane-keeping plant from {len(table):,} closed-loop samples (LQG loop, camera noise, wind turbulence); "
          f"errors against the true model over {FREQUENCIES.min():g}-{FREQUENCIES.max():g} rad/s")
    print(f"{'tool':55s} {'time':>8s} {'peak RSS':>9s} {'order':>5s} {'|G| error':>10s} {'phase':>7s}  fast poles")
    for name, r in rows:
        if "error" in r:
            print(f"{name:55s} {r['error']}")
            continue
        mag, phase, fast = errors(r, true)
        print(f"{name:55s} {r['seconds']:7.2f}s {r['peak_mb']:7.0f}MB {r['order']:5d} {100 * mag:9.1f}% {phase:6.1f}°  {fast}")


if __name__ == "__main__":
    main()
