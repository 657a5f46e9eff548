"""Localization throughput: `make bench` (or `.venv/bin/python bench/localize.py`).

Goal: 13 scenarios x 200 runs x 60 s of simulated time in <= 30 s wall on 2 cores.
Measured here: the whole campaign, as `idtool localize --runs 200 --jobs 2` runs it, on the
physics testbed (lockstep batches of runs, sim/batch.py; on realistic clocks each run on its own
calendar, sim/event_batch.py, whose cost per run on S3 is shown beside the event simulator's) and
on the model-based testbed (its runs stepped together, sim/model_testbed.py; goal: no slower than
the physics batches), and in the
same run the path they replaced, each run through the event simulator one by one, on a sample of
--sample runs per scenario, extrapolated. Real time
(a hardware testbed: 1 s per simulated second) and the target are printed beside them.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from figures import Figure, at_most, write  # noqa: E402
from machine import load, load_note  # noqa: E402

from toolchain.localize.montecarlo import ATTACK_SCENARIOS, Campaign, Evaluator, plan, run_all  # noqa: E402
from toolchain.sim import sampled, simulate  # noqa: E402
from toolchain.sim.event_batch import EventBatch  # noqa: E402
from toolchain.system import load_system  # noqa: E402

FULL_RUNS, DURATION, TARGET_S, SCENARIO_COUNT = 200, 60.0, 30.0, 13
S3_BATCH_RUNS = 2 * FULL_RUNS  # S2's and S3's runs: one batch of the campaign on realistic clocks


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=FULL_RUNS, help="runs per scenario of the measured campaign")
    ap.add_argument("--sample", type=int, default=2, help="runs per scenario through the event simulator one by one")
    ap.add_argument("--jobs", type=int, default=2)
    args = ap.parse_args()
    system = load_system("dc_motor")
    scenarios = ATTACK_SCENARIOS + ("S1",)
    cal, model = str(REPO / "generated" / "calibration.json"), str(REPO / "generated" / "model.json")
    specs = plan(args.runs, 0, scenarios, DURATION, system)
    rows = []
    before = load()

    campaigns = {}
    for testbed, clocks in (("physics", None), ("physics", "realistic"), ("model", None)):
        t = time.perf_counter()
        run_all(specs, Campaign("dc_motor", cal, model, clocks=clocks, testbed=testbed), args.jobs)
        wall = time.perf_counter() - t
        label = f"idtool, {testbed} testbed{', realistic clocks' if clocks else ''}, batches, {args.jobs} processes"
        campaigns[(testbed, clocks)] = wall * SCENARIO_COUNT * FULL_RUNS / len(specs)
        rows.append((label, len(specs) / wall, campaigns[(testbed, clocks)]))

    per_run = calendar_cost(cal, model)

    sample = plan(args.sample, 0, scenarios, DURATION, system)
    ev = Evaluator("dc_motor", cal, model)
    t = time.perf_counter()
    for spec in sample:
        ev(spec)
    rate = len(sample) / (time.perf_counter() - t)
    rows.append(("event simulator one by one, 1 process", rate, SCENARIO_COUNT * FULL_RUNS / rate))

    total = SCENARIO_COUNT * FULL_RUNS
    after = load()
    print(f"{'':48s} {'runs/s':>8s} {'13x200x60 s campaign':>22s} {'x real time':>12s}")
    print(f"{'target':48s} {total / TARGET_S:8.1f} {TARGET_S:20.0f} s {total * DURATION / TARGET_S:12.0f}")
    print(f"{'hardware testbed (real time)':48s} {1 / DURATION:8.3f} {total * DURATION:20.0f} s {1:12.0f}")
    for name, rate, campaign in rows:
        print(f"{name:48s} {rate:8.1f} {campaign:20.1f} s {rate * DURATION:12.0f}")
    print(f"Machine {load_note(before, after)}.")
    print(f"(idtool measured on {len(specs)} runs of {DURATION:g} s; the one-by-one path on {len(sample)}, extrapolated)")
    one_by_one = (f"event simulator one by one {SCENARIO_COUNT * FULL_RUNS / rate:.0f} s; "
                  f"a hardware testbed {total * DURATION:.0f} s")
    write("localize", f"The localization campaign ({SCENARIO_COUNT} x {FULL_RUNS} x {DURATION:g} s)", [
        at_most("campaign, physics testbed, ideal clocks", campaigns[("physics", None)], TARGET_S, "s", one_by_one),
        at_most("campaign, physics testbed, realistic ECU clocks", campaigns[("physics", "realistic")], TARGET_S, "s",
                one_by_one),
        at_most("campaign, model-based testbed, over the physics one's", campaigns[("model", None)]
                / campaigns[("physics", None)], 1.0, "x", f"physics testbed {campaigns[('physics', None)]:.1f} s"),
        Figure(f"realistic clocks: one 60 s run of S3 in a batch of {S3_BATCH_RUNS} on their own calendars",
               per_run["batch"],
               "ms", f"the same runs through the event simulator one by one {per_run['event']:.0f} ms"),
        Figure("realistic clocks, S3 batch: its log, a run (sampled as a CAN log is read)", per_run["logs"], "ms"),
        Figure("realistic clocks, S3 batch: its plant's noise and load, a run", per_run["init"], "ms"),
    ], before, after)
    return 0


def calendar_cost(cal: str, model: str, runs: int = S3_BATCH_RUNS, one_by_one: int = 4) -> dict[str, float]:
    """Per run, in ms: a batch of S3 runs on realistic clocks (sim/event_batch.py) and two of
    its parts (the plant's set-up: noise, load, torque response; the sampled logs), and the
    same runs through the event simulator."""
    ev = Evaluator("dc_motor", cal, model, clocks="realistic")
    specs = plan(runs, 0, ("S3",), DURATION, ev.system)
    scenarios, seeds = [ev.scenario_of(s) for s in specs], [s.seed for s in specs]
    start = time.perf_counter()
    batch = EventBatch(ev.system, scenarios, DURATION, seeds)
    set_up = time.perf_counter() - start
    logs_s = []
    make_logs = batch._logs

    def timed_logs():
        t = time.perf_counter()
        out = make_logs()
        logs_s.append(time.perf_counter() - t)
        return out
    batch._logs = timed_logs
    batch.run()
    total = time.perf_counter() - start
    t = time.perf_counter()
    for scen, seed in zip(scenarios[:one_by_one], seeds):
        sampled(simulate(ev.system, scen, DURATION, seed))
    event = (time.perf_counter() - t) / one_by_one
    return {"batch": total / runs * 1e3, "logs": logs_s[0] / runs * 1e3, "init": set_up / runs * 1e3,
            "event": event * 1e3}


if __name__ == "__main__":
    sys.exit(main())
