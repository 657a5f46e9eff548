"""Identification benchmark: all three DC-motor models from 1e6-sample logs, beside SIPPY.

    .venv/bin/python bench/identify.py [--samples 1000000] [--sippy-python .venv-bench/bin/python]

Each tool runs in its own process on the same data (an .npz written here), so time and peak
memory (max RSS) are measured alike; idtool and SIPPY's N4SID run --repeats times each,
alternated, and the median time is reported. SIPPY (sippy_unipi==1.0.1, in its own venv:
`make bench` makes it) identifies the speed model only, by N4SID and by OE; idtool identifies speed, current
and controller. Accuracy: the speed model's pole and DC gain against the generating model.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from scipy.signal import lfilter

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from figures import Figure, at_least, at_most, write  # noqa: E402
from machine import load, load_note  # noqa: E402

TRUE_POLE, TRUE_B = 0.9054, (0.0453, 0.0545)  # PWM -> speed (rpm), the testbed's identified model
TRUE_GAIN = sum(TRUE_B) / (1 - TRUE_POLE)
SIPPY_OE_TIMEOUT = 120.0  # s: SIPPY's OE has never finished 1e6 samples in 10 minutes here


def make_data(n: int, seed: int = 0) -> dict[str, np.ndarray]:
    """Open-loop PWM excitation -> encoder-quantized speed and noisy current; and a closed-loop
    stretch for the controller (PI, Kp 2.5, Ki 15.5, rounded and clamped to 0..255)."""
    rng = np.random.default_rng(seed)
    holds = rng.integers(1, 41, size=n)
    levels = rng.integers(30, 241, size=n).astype(float)
    u = np.repeat(levels, holds)[:n]
    speed = lfilter([0, *TRUE_B], [1, -TRUE_POLE], u)
    speed = np.round(speed / 2.0) * 2.0  # 600 ppr over 50 ms: 2 rpm per pulse
    current = lfilter([0, 0.0069, -0.00687], np.poly([0.905, 0.69]), u) + 0.03 * rng.standard_normal(n)
    setpoint = np.repeat(rng.integers(80, 181, size=n // 60 + 1).astype(float), 60)[:n]
    y, integral, last_v = 0.0, 0.0, 0.0
    x = np.zeros(2)
    meas, cmd = np.empty(n), np.empty(n)
    for k in range(n):  # closed loop, sample by sample (rounding and saturation are nonlinear)
        meas[k] = y
        e = setpoint[k] - y
        integral += 0.05 * (15.5 * e + 0.01 * (min(max(last_v, 0.0), 255.0) - last_v))
        last_v = 2.5 * e + integral
        cmd[k] = np.floor(min(max(last_v, 0.0), 255.0) + 0.5)
        y_true = TRUE_POLE * x[0] + TRUE_B[0] * cmd[k] + x[1]
        x = np.array([y_true, TRUE_B[1] * cmd[k]])
        y = np.round(x[0] / 2.0) * 2.0
    return {"u": u, "speed": speed, "current": current, "setpoint": setpoint, "cl_speed": meas, "cl_pwm": cmd}


def worker_idtool(path: str) -> dict:
    import pandas as pd

    from toolchain.ident.identify import identify_logs
    from toolchain.logs import SampledLog
    from toolchain.system import load_system

    data = np.load(path)
    system = load_system("dc_motor")
    n = len(data["u"])
    t = np.round(np.arange(n) * 0.05, 9)
    open_loop = pd.DataFrame({"t": t, "speed": data["speed"], "pwm": data["u"], "current": data["current"]})
    closed = pd.DataFrame({"t": t, "setpoint": data["setpoint"], "speed": data["cl_speed"], "pwm": data["cl_pwm"]})
    del data, t  # the worker holds the logs as idtool reads them, nothing more
    logs = [SampledLog(Path("open.npz"), system, open_loop), SampledLog(Path("closed.npz"), system, closed)]
    start = time.perf_counter()
    result = identify_logs(system, logs)
    elapsed = time.perf_counter() - start
    speed = result.loops["speed"].report
    pid = result.loops["controller"].report["pid"]
    return {"seconds": elapsed, "pole": float(max(np.real(speed["poles"]))), "gain": float(speed["dc_gain"]),
            "models": 3, "extra": f"Kp {pid['Kp']:.3f} Ki {pid['Ki']:.3f}"}


def worker_sippy(path: str, method: str) -> dict:
    from sippy_unipi import system_identification

    data = np.load(path)
    u, y = data["u"], data["speed"]
    start = time.perf_counter()
    if method == "N4SID":
        model = system_identification(y, u, "N4SID", SS_fixed_order=1, SS_f=10, SS_p=10)
        A, B, C, D = (np.atleast_2d(np.asarray(m)) for m in (model.A, model.B, model.C, model.D))
        pole = float(np.max(np.abs(np.linalg.eigvals(A))))
        gain = float((C @ np.linalg.solve(np.eye(A.shape[0]) - A, B) + D)[0, 0])
    else:
        model = system_identification(y, u, "OE", OE_orders=[2, 1, 0])
        num = np.atleast_1d(np.squeeze(model.NUMERATOR))
        den = np.atleast_1d(np.squeeze(model.DENOMINATOR))
        pole = float(np.max(np.abs(np.roots(den))))
        gain = float(np.sum(num) / np.sum(den))
    return {"seconds": time.perf_counter() - start, "pole": pole, "gain": gain, "models": 1, "extra": ""}


def run_worker(python: str, args: list[str], timeout: float, script: str = __file__) -> dict:
    """Run one tool in a child process (`script --worker ARGS`, printing one JSON line). Its peak
    memory is the child's own high-water mark (VmHWM in /proc, read as it runs): wait4's
    ru_maxrss would also count the parent's pages at the fork (this process holds the data)."""
    with tempfile.TemporaryFile("w+") as out, tempfile.TemporaryFile("w+") as err:
        proc = subprocess.Popen([python, script, "--worker", *args], stdout=out, stderr=err, cwd=ROOT)
        deadline = time.monotonic() + timeout
        peak_kb = 0
        while True:
            peak_kb = max(peak_kb, _high_water_kb(proc.pid))
            pid, status, _ = os.wait4(proc.pid, os.WNOHANG)
            if pid:
                break
            if time.monotonic() > deadline:
                proc.kill()
                os.wait4(proc.pid, 0)
                return {"error": f"did not finish in {timeout:.0f} s"}
            time.sleep(0.02)
        proc.returncode = os.waitstatus_to_exitcode(status)
        out.seek(0)
        err.seek(0)
        if proc.returncode != 0:
            return {"error": (err.read().strip().splitlines() or ["failed"])[-1][:90]}
        result = json.loads(out.read().strip().splitlines()[-1])
    result["peak_mb"] = peak_kb / 1024.0
    return result


def median_run(runs: list[dict]) -> dict:
    """The run of median time among fresh-process runs of one tool, with the largest peak RSS of
    them all (a single run's time varies by some 10 % here); the first error if one failed."""
    failed = [r for r in runs if "error" in r]
    if failed:
        return failed[0]
    ordered = sorted(runs, key=lambda r: r["seconds"])
    return {**ordered[(len(ordered) - 1) // 2], "peak_mb": max(r["peak_mb"] for r in runs),
            "all_seconds": [r["seconds"] for r in runs]}


def repeated(n: int) -> str:
    """The label's note of how many runs a median is of."""
    return f", median of {n} runs" if n > 1 else ""


def _high_water_kb(pid: int) -> int:
    """The process's peak resident memory so far (Linux: VmHWM of /proc/PID/status), kB."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1])
    except OSError:
        pass
    return 0


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--samples", type=int, default=1_000_000)
    parser.add_argument("--scaling", type=int, nargs="*", default=[100_000, 10_000_000],
                        help="further sizes idtool alone runs at, for the scaling figures")
    parser.add_argument("--sippy-python", default=str(ROOT / ".venv-bench" / "bin" / "python"))
    parser.add_argument("--timeout", type=float, default=600.0)
    parser.add_argument("--repeats", type=int, default=3, help="fresh-process runs of idtool and SIPPY N4SID (median)")
    parser.add_argument("--worker", nargs="+")
    args = parser.parse_args()
    if args.worker:
        tool, path, *rest = args.worker
        out = worker_idtool(path) if tool == "idtool" else worker_sippy(path, rest[0])
        print(json.dumps(out))
        return
    before = load()
    sized: dict[int, dict] = {}
    with tempfile.TemporaryDirectory() as tmp:
        path = str(Path(tmp) / "data.npz")
        np.savez(path, **make_data(args.samples))
        ours, n4sid = [], []
        have_sippy = Path(args.sippy_python).exists()
        for _ in range(args.repeats):  # alternated, so that a change of load falls on both
            ours.append(run_worker(sys.executable, ["idtool", path], args.timeout))
            if have_sippy:
                n4sid.append(run_worker(args.sippy_python, ["sippy", path, "N4SID"], args.timeout))
        rows = [(f"idtool (OE + controller LS + OE, all three models){repeated(args.repeats)}", median_run(ours))]
        sized[args.samples] = rows[0][1]
        if have_sippy:
            rows.append((f"SIPPY 1.0.1 N4SID (speed model only){repeated(args.repeats)}", median_run(n4sid)))
            rows.append(("SIPPY 1.0.1 OE (speed model only)",
                         run_worker(args.sippy_python, ["sippy", path, "OE"], SIPPY_OE_TIMEOUT)))
        else:
            rows.append(("SIPPY", {"error": f"no bench venv at {args.sippy_python} (make bench creates it)"}))
        for n in args.scaling:
            np.savez(path, **make_data(n))
            sized[n] = run_worker(sys.executable, ["idtool", path], args.timeout)
    after = load()
    print(f"identification of {args.samples:,} samples; true speed pole {TRUE_POLE}, DC gain {TRUE_GAIN:.4f} rpm/PWM")
    print(f"{'tool':55s} {'time':>9s} {'peak RSS':>9s} {'pole':>8s} {'DC gain':>8s}  notes")
    for name, r in rows:
        if "error" in r:
            print(f"{name:55s} {r['error']}")
            continue
        runs = f" (runs: {', '.join(f'{x:.2f}' for x in r['all_seconds'])} s)" if "all_seconds" in r else ""
        print(f"{name:55s} {r['seconds']:8.2f}s {r['peak_mb']:7.0f}MB {r['pole']:8.4f} {r['gain']:8.4f}  {r['extra']}{runs}")
    print("idtool alone, by size:")
    for n, r in sorted(sized.items()):
        print(f"  {n:>12,} samples: " + (r["error"] if "error" in r else
                                         f"{r['seconds']:8.2f} s, {r['peak_mb']:6.0f} MB peak RSS"))
    print(f"Machine {load_note(before, after)}.")
    write("identify", "Identification of the DC motor's loops", figures_of(args.samples, rows, sized), before, after)


def figures_of(samples: int, rows: list[tuple[str, dict]], sized: dict[int, dict]) -> list[Figure]:
    """The identification figures against their goals: time and memory at `samples`, the speed
    against SIPPY's N4SID (one model to our four), and linear scaling in time and memory."""
    ours = rows[0][1]
    n4sid = next((r for name, r in rows if "N4SID" in name), {"error": "not run"})
    anchor = "" if "error" in n4sid else f"SIPPY N4SID {n4sid['seconds']:.2f} s, {n4sid['peak_mb']:.0f} MB (speed model only)"
    if "error" in ours:
        return [Figure(f"identify, {samples:,} samples", float("nan"), "s", ours["error"], "runs", False)]
    out = [at_most(f"identify, every loop, {samples:,} samples: time", ours["seconds"], 2.0, "s", anchor),
           at_most(f"identify, {samples:,} samples: peak RSS", ours["peak_mb"], 400.0, "MB", anchor)]
    if "error" not in n4sid:
        out.append(at_least("speed-up over SIPPY N4SID, same data and run", n4sid["seconds"] / ours["seconds"], 10.0, "x",
                            anchor))
    ok = {n: r for n, r in sized.items() if "error" not in r}
    if len(ok) >= 2:
        large = max(ok)
        small = samples if samples in ok and samples != large else min(ok)
        per_sample = (ok[large]["seconds"] / large) / (ok[small]["seconds"] / small)
        out.append(at_most(f"time per sample at {large:,} over that at {small:,}", per_sample, 1.5, "x"))
        out.append(at_most(f"identify, {large:,} samples: peak RSS", ok[large]["peak_mb"], 2048.0, "MB"))
    out += [Figure(f"identify, {n:,} samples: time", r["seconds"], "s") for n, r in sorted(ok.items()) if n != samples]
    return out


if __name__ == "__main__":
    main()
