"""Residual generation and threshold verification throughput, beside per-sample Kalman loops.

    .venv/bin/python bench/calibrate.py [--samples 1000000] [--bench-python .venv-bench/bin/python]

The same steady-state filter (the reference speed model with its calibrated Q, R) runs over the
same data three ways: idtool's vectorized path (the innovation filter through lfilter, then
r' Sigma^-1 r > g), the paper's two-step recursion one sample at a time in numpy, and filterpy's
KalmanFilter predict/update loop (in the bench venv). Also: Monte Carlo samples per second of the
threshold check under the Gaussian noise model.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

A = [[0.9054, 1.0], [0.0, 0.0]]
B = [[0.0453], [0.0545]]
C = [[1.0, 0.0]]
Q = [[0.005 * 0.42, 0.005 * 0.49], [0.005 * 0.49, 0.005 * 0.58]]
R = [[0.81]]


def data(n: int):
    rng = np.random.default_rng(0)
    u = np.repeat(rng.integers(30, 241, n // 20 + 1).astype(float), 20)[:n]
    from scipy.signal import lfilter

    y = lfilter([0, 0.0453, 0.0545], [1, -0.9054], u) + 0.9 * rng.standard_normal(n)
    return u, y


def filterpy_worker(n: int) -> dict:
    from filterpy.kalman import KalmanFilter

    u, y = data(n)
    kf = KalmanFilter(dim_x=2, dim_z=1, dim_u=1)
    kf.F, kf.B, kf.H = np.array(A), np.array(B), np.array(C)
    kf.Q, kf.R = np.array(Q), np.array(R)
    start = time.perf_counter()
    alarms = 0
    for k in range(n):
        kf.predict(u=np.array([[u[k - 1]]]) if k else None)
        kf.update(np.array([[y[k]]]))
        r = kf.y
        alarms += float((r.T @ kf.SI @ r)[0, 0]) > 23.93
    return {"seconds": time.perf_counter() - start, "alarms": int(alarms)}


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--samples", type=int, default=1_000_000)
    parser.add_argument("--bench-python", default=str(ROOT / ".venv-bench" / "bin" / "python"))
    parser.add_argument("--filterpy-worker", type=int)
    args = parser.parse_args()
    if args.filterpy_worker:
        print(json.dumps(filterpy_worker(args.filterpy_worker)))
        return
    from toolchain.calibrate.thresholds import monte_carlo_rate
    from toolchain.detectors.kalman import per_sample_residuals, steady_state

    n = args.samples
    u, y = data(n)
    f = steady_state(A, B, C, [[0.0]], Q, R)
    start = time.perf_counter()
    z = f.power(f.residuals(u, y))
    alarms = int(np.sum(z > 23.93))
    vec = time.perf_counter() - start
    loop_n = min(n, 100_000)
    start = time.perf_counter()
    zl = f.power(per_sample_residuals(f, u[:loop_n], y[:loop_n]))
    loop = (time.perf_counter() - start) * n / loop_n
    assert np.allclose(zl, z[:loop_n], atol=1e-8)
    rows = [("idtool vectorized (lfilter innovation filter)", vec, alarms),
            (f"numpy per-sample two-step recursion (timed on {loop_n:,}, scaled)", loop, None)]
    if Path(args.bench_python).exists():
        fp_n = min(n, 100_000)
        proc = subprocess.run([args.bench_python, __file__, "--filterpy-worker", str(fp_n)], capture_output=True,
                              text=True, cwd=ROOT)
        if proc.returncode == 0:
            out = json.loads(proc.stdout.strip().splitlines()[-1])
            rows.append((f"filterpy KalmanFilter loop (timed on {fp_n:,}, scaled)", out["seconds"] * n / fp_n, None))
        else:
            rows.append(("filterpy", float("nan"), (proc.stderr.strip().splitlines() or ["failed"])[-1][:60]))
    rng = np.random.default_rng(0)
    start = time.perf_counter()
    monte_carlo_rate(1, 23.93, rng, 10_000_000)
    mc = time.perf_counter() - start
    print(f"residual generation + threshold check, {n:,} samples, 2-state filter")
    print(f"{'path':62s} {'seconds':>9s} {'samples/s':>12s} {'vs idtool':>10s}")
    for name, seconds, note in rows:
        print(f"{name:62s} {seconds:9.3f} {n / seconds:12.3g} {seconds / vec:9.0f}x")
    print(f"{'Monte Carlo of the threshold check (Gaussian model)':62s} {mc:9.3f} {1e7 / mc:12.3g}")


if __name__ == "__main__":
    main()
