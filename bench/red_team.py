"""The network attacker's tactics against the committed IDS: `make bench` (or
`.venv/bin/python bench/red_team.py [--runs N] [--jobs J]`).

For the DC motor (its realistic clock profile: drifting, jittering, lossy ECUs, and the IDS a user
of such ECUs builds: identify, calibrate and localize on logs of those clocks, bench/realistic.py)
and lane keeping (its ideal clocks, the committed IDS), each tactic of toolchain.redteam runs RUNS noisy runs of the physics event
testbed, closed loop (a suppressed sensor frame is missed by the controller too), through the IDS
as the ECU runs it (frames -> FrameSampler -> the reference of the generated C). Per tactic: the
time to the first alarm (median and 95th percentile, in samples) from the attack's start, or for
a trick that only touches timing from the trick's start, and the plant output's largest deviation
from a twin run without the attack before that alarm; beside the same attack without the trick,
run on the same seeds. A run whose nominal part raised a false alarm before the trick is left out
(and counted): the IDS may still be in alarm when the trick comes.

Goals: no tactic delays detection by more than one sample over its plain attack (median and 95th
percentile); a tactic that only touches timing is detected within 2 samples of its trick, but
for a take-over that changes nothing but the sender's clock (the relay), which no pair of frames
can show: within the blocks the rate is judged by (toolchain.timing.RATE_PERIODS).
"""

from __future__ import annotations

import argparse
import functools
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
from figures import Figure, at_most, write
from machine import load, load_note
from realistic import build

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from toolchain.assess import assess  # noqa: E402
from toolchain.calibrate.thresholds import clopper_pearson_upper  # noqa: E402
from toolchain.redteam import nominal, run_tactic, stealthy_tactics, tactics  # noqa: E402
from toolchain.system import load_system  # noqa: E402

CLOCKS = {"dc_motor": "realistic", "lane_keeping": "ideal"}  # each system's clock profile in the runs
RUNS = 20
FIRST_SEED = 100
NOMINAL_RUNS, NOMINAL_DURATION = 20, 60.0  # false alarms: nominal runs on the system's clocks
STEALTH_HORIZON = 10.0  # s, as bench/stealth.py
OUTPUT = REPO / "docs" / "measurements" / "red_team.md"  # what docs/threat-model.md cites


@functools.lru_cache(maxsize=None)  # once per worker: assess solves a program
def _all_tactics(name: str, artifacts: str):
    system = load_system(name)
    root = Path(artifacts)
    out = tactics(system)
    result = assess(system, root / "calibration.json", root / "model.json", STEALTH_HORIZON, ("sensor_output",), "auto",
                    "nominal")
    output = system.roles.plant_outputs[0]
    entry = next((e for e in result["entries"] if e["output"] == output and e["signal"] == output and e["attack"]), None)
    return out + (stealthy_tactics(system, entry) if entry else [])


def _one(args):
    name, artifacts, index, seed = args
    system = load_system(name)
    if index < 0:
        return name, index, seed, run_tactic(system, nominal(), seed, Path(artifacts), CLOCKS[name],
                                             duration=NOMINAL_DURATION)
    tactic = _all_tactics(name, artifacts)[index]
    return name, index, seed, run_tactic(system, tactic, seed, Path(artifacts), CLOCKS[name])


def _delays(outcomes, start: float, period: float, of: str = "first_alarm") -> np.ndarray:
    """Samples from `start` to each run's first alarm (inf: none)."""
    return np.array([np.inf if getattr(o, of) is None else (getattr(o, of) - start) / period for o in outcomes])


def _q(d: np.ndarray, q: float) -> float:
    return float(np.quantile(d, q)) if np.isfinite(d).all() else float(np.sort(d)[int(np.ceil(q * (len(d) - 1)))])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=RUNS)
    parser.add_argument("--jobs", type=int, default=2)
    args = parser.parse_args()
    lines: list[str] = []

    def say(text: str) -> None:  # each line to the terminal and to OUTPUT
        lines.append(text)
        print(text)

    before = load()
    started = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="idtool-red-team-") as tmp:
        artifacts = {"dc_motor": str(build(Path(tmp), args.jobs)), "lane_keeping": str(REPO / "generated" / "lane_keeping")}
        built = time.perf_counter() - started
        plans = {name: _all_tactics(name, root) for name, root in artifacts.items()}
        work = [(name, artifacts[name], i, FIRST_SEED + r) for name, ts in plans.items() for i in range(len(ts))
                for r in range(args.runs)]
        work += [(name, artifacts[name], -1, FIRST_SEED + 1000 + r) for name in CLOCKS for r in range(NOMINAL_RUNS)]
        results: dict[tuple[str, int], list] = {}
        with ProcessPoolExecutor(args.jobs) as pool:
            for name, index, seed, outcome in pool.map(_one, work, chunksize=4):
                results.setdefault((name, index), []).append(outcome)
    elapsed = time.perf_counter() - started
    figures = []
    say(f"red team: {args.runs} noisy runs per tactic, first alarm in samples after the attack (timing-only "
          "tricks: after the trick)")
    say(f"{'system':13s} {'tactic':92s} {'detected':>8s} {'median':>7s} {'p95':>7s} {'plain':>13s} "
          f"{'deviation':>10s}")
    for name, ts in plans.items():
        system = load_system(name)
        period = system.sample_time
        unit = system.signals[system.roles.plant_outputs[0]].unit
        quiet = results[name, -1]
        samples, timing = sum(o.samples for o in quiet), sum(o.timing_samples for o in quiet)
        residual = sum(o.first_alarm is not None and o.kind != "timing" for o in quiet)
        say(f"{name:13s} nominal, {NOMINAL_RUNS} runs of {NOMINAL_DURATION:g} s on its {CLOCKS[name]} clocks: "
              f"{timing} samples with a timing alarm in {samples} (rate <= {clopper_pearson_upper(timing, samples):.2g} at "
              f"95 %); {residual} runs with a residual alarm")
        figures += [at_most(f"{name}: samples with a timing alarm in {samples} nominal samples", timing, 0, "samples"),
                    Figure(f"{name}: 95 % bound on the timing false-alarm rate per sample",
                           clopper_pearson_upper(timing, samples), ""),
                    at_most(f"{name}: nominal runs with a residual alarm, of {NOMINAL_RUNS}", residual, 0, "runs")]
        # a run whose nominal part alarmed before the trick says nothing of the tactic (the IDS may
        # still be in alarm when it comes): left out of the statistics, and counted
        by_name = {t.name: (t, [o for o in results[name, i] if not o.alarms_before]) for i, t in enumerate(ts)}
        for tactic, outcomes in by_name.values():
            start = tactic.trick_at if tactic.timing_only or tactic.attack_at is None else tactic.attack_at
            d = _delays(outcomes, start, period)
            detected = float(np.isfinite(d).mean())
            deviation = float(np.median([o.deviation for o in outcomes]))
            early = args.runs - len(outcomes)  # runs with a false alarm before the trick
            plain = by_name.get(tactic.plain)
            pd_ = _delays(plain[1], plain[0].attack_at, period) if plain else None
            plain_text = f"{_q(pd_, 0.5):5.1f}/{_q(pd_, 0.95):5.1f}" if plain else "-"
            say(f"{name:13s} {tactic.name:92s} {detected:8.0%} {_q(d, 0.5):7.1f} {_q(d, 0.95):7.1f} {plain_text:>13s} "
                  f"{deviation:10.4g} {unit}" + (f"  ({early} runs left out: a false alarm before the trick)" if early else ""))
            what = f"{name}: {tactic.name}"
            if plain is not None:
                anchor = f"the same attack without the trick: median {_q(pd_, 0.5):.1f}, p95 {_q(pd_, 0.95):.1f} samples"
                figures += [at_most(f"{what}: median samples to the first alarm", _q(d, 0.5), _q(pd_, 0.5) + 1, "samples",
                                    anchor),
                            at_most(f"{what}: 95th percentile samples to the first alarm", _q(d, 0.95),
                                    _q(pd_, 0.95) + 1, "samples", anchor)]
            elif tactic.clock_only and CLOCKS[name] == "ideal":
                figures.append(Figure(f"{what}: 95th percentile samples from the trick to the first alarm (ideal clocks: "
                                      "the relay is the genuine sender, frame for frame)", _q(d, 0.95), "samples"))
            elif tactic.timing_only:
                figures.append(at_most(f"{what}: 95th percentile samples from the trick to the first alarm",
                                       _q(d, 0.95), tactic.within, "samples"))
            else:
                figures.append(Figure(f"{what}: median samples to the first alarm", _q(d, 0.5), "samples"))
            if tactic.name.endswith("suppressed, then the attack"):
                dt = _delays(outcomes, tactic.trick_at, period, "first_timing_alarm")
                figures.append(at_most(f"{what}: 95th percentile samples from the first suppressed frame to its "
                                       "timing alarm", _q(dt, 0.95), 2, "samples"))
            figures.append(Figure(f"{what}: median deviation of the plant before the first alarm", deviation, unit))
    after = load()
    say(f"\nthe DC motor's realistic-clock IDS built in {built:.0f} s; {len(work)} runs (and their twins) in "
          f"{elapsed - built:.0f} s on {args.jobs} workers")
    write("red_team", f"the network attacker's tactics, {args.runs} noisy runs each", figures, before, after)
    OUTPUT.write_text("# The network attacker's tactics\n\nWritten by `bench/red_team.py` (`make bench`); do not edit. "
                      f"The machine: {load_note(before, after)}.\n\n```\n" + "\n".join(lines) + "\n```\n")


if __name__ == "__main__":
    main()
