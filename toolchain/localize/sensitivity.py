"""What the IDS can see, in numbers: the smallest attack of each scenario it detects.

For each scenario with an attack, the smallest magnitude that the IDS detects within WITHIN
samples of the attack's start in at least SHARE of the runs, on the testbed localize uses. The
search brackets it, as a bisection would, but in two campaigns instead of a dozen small ones:
first every doubling from the most the signal allows down to 1/2^COARSE_DEPTH of the system's
default, then FINE_STEPS magnitudes inside the doubling that brackets it. Each campaign is one
run_all over every scenario at once, spread over the workers and simulated in lockstep batches
(a bisection's steps were too small for either: five times slower). The runs of a scenario keep
their seeds, windows and loads at every magnitude, so that the share detected changes with the
magnitude and not with the noise; the minimum is the smallest magnitude from which every larger
one tried is detected too.

The localization table is then built at magnitudes the IDS detects: the system's own where its
description declares them (`[scenarios]`), else TABLE_MULTIPLE times the minimum. A scenario the
IDS detects at no magnitude the signal allows is no row of the table: it is listed, with why.
"""

from __future__ import annotations

import numpy as np

from ..sim.scenarios import declared_magnitude, scenario
from ..system import SystemDescription, scenario_defaults
from .montecarlo import Campaign, LocalizeOptions, RunSpec, run_all
from .sensitivity_report import magnitude_text

__all__ = ["COARSE_DEPTH", "FINE_STEPS", "SHARE", "TABLE_MULTIPLE", "WITHIN", "sensitivity"]

WITHIN = 10  # samples from the attack's start: what "detected" means here
SHARE = 0.95  # of the runs
COARSE_DEPTH = 5  # the doublings reach down to 1/32 of the system's default magnitude
FINE_STEPS = 3  # magnitudes inside the doubling that brackets the minimum: a resolution of 2^(1/4), 19 %
TABLE_MULTIPLE = 2.0  # the table's attacks, where the description declares none: this many times the minimum
TABLE_SHARE = 0.5  # a scenario detected in fewer of its runs than this at any magnitude is no row of the table
MAX_RELATIVE = 1.0  # a relative attack goes up to +100 % of the signal
POOL_MIN_RUNS = 400
MAX_OFFSET_SPREADS = 4.0  # an offset goes up to this many times the signal's nominal spread (without a declared range)


def _ceiling(system: SystemDescription, kind: str, signal: str, spread: float) -> float:
    """The largest magnitude the search tries: +100 % for a relative attack; for an offset the
    signal's declared range, else MAX_OFFSET_SPREADS times its nominal spread."""
    if kind == "relative":
        return MAX_RELATIVE
    declared = system.signals[signal].valid_range
    if declared is not None:
        return float(declared[1] - declared[0])
    return MAX_OFFSET_SPREADS * spread


def _specs(name: str, magnitude: float, runs: int, seed: int, duration: float, load: float,
           sample_time: float) -> list[RunSpec]:
    """A scenario's runs at one magnitude: the same seeds, windows and loads at every magnitude,
    as localize plans them (montecarlo.plan) but for their end: WITHIN + 10 samples after the
    latest start, as far as "detected" looks."""
    rng = np.random.default_rng([seed, sum(map(ord, name))])
    end = float(np.round(min(duration, duration / 3.0 + 3.0 + (WITHIN + 10) * sample_time), 2))
    out = []
    for _ in range(runs):
        start = float(np.round(rng.uniform(duration / 3.0 - 3.0, duration / 3.0 + 3.0), 2))
        load_start = float(np.round(rng.uniform(duration / 10.0, duration / 5.0), 2))
        out.append(RunSpec(name, int(rng.integers(2 ** 31)), end, float(magnitude),
                           (start, float(np.round(start + duration / 3.0, 2))),
                           (load_start, float(np.round(duration - load_start, 2)), load), True))
    return out


def _detected(records: list[dict]) -> float:
    return float(np.mean([r["delay"] is not None and r["delay"] <= WITHIN for r in records]))


def _coarse(default: float, ceiling: float) -> list[float]:
    """The doublings from the ceiling down to COARSE_DEPTH halvings below the default."""
    out, m = [], ceiling
    while m >= default / 2.0 ** COARSE_DEPTH:
        out.append(m)
        m /= 2.0
    return sorted(out)


def _smallest(shares: dict[float, float]) -> float | None:
    """The smallest magnitude from which every magnitude tried is detected in SHARE of the runs."""
    found = None
    for m in sorted(shares, reverse=True):
        if shares[m] < SHARE:
            break
        found = m
    return found


def sensitivity(system: SystemDescription, campaign: Campaign, options: LocalizeOptions, spreads: dict[str, float],
                progress=None) -> dict[str, dict]:
    """Per scenario of `options` with an attack (relative or offset: a constant injection's
    magnitude is a value, not a size), its smallest detected magnitude and what the table takes,
    from `options.sensitivity_runs` runs per magnitude of `options.duration` s; `spreads`:
    each attacked signal's spread (max - min) in a nominal run, the scale of "share of range".
    Two campaigns: every scenario at every doubling from the most the signal allows down to
    1/32 of its default, then FINE_STEPS magnitudes inside the bracket the first found.

    Returns
    -------
    dict
        scenario -> {signal, kind, unit, minimum (None: not detected within the ceiling),
        share_of_range, detected_share, ceiling, tried, table_magnitude, table_from, why}."""
    runs, seed, duration, jobs = options.sensitivity_runs, options.seed, options.duration, options.jobs
    scenarios = options.scenarios
    load = scenario_defaults(system).load
    state: dict[str, dict] = {}
    for name in scenarios:
        scen = scenario(name, duration, system=system)
        if not scen.attacks or scen.attacks[0].kind not in ("relative", "offset"):
            continue
        attack = scen.attacks[0]
        spread = spreads.get(attack.signal) or 1.0
        ceiling = _ceiling(system, attack.kind, attack.signal, spread)
        state[name] = {"signal": attack.signal, "kind": attack.kind, "spread": spread, "ceiling": ceiling,
                       "unit": "of the signal's value" if attack.kind == "relative" else system.signals[attack.signal].unit,
                       "tried": {}, "next": _coarse(min(attack.magnitude, ceiling), ceiling)}

    def search_round() -> None:
        plan_ = [(n, m) for n, st in state.items() for m in st["next"]]
        specs = [spec for n, m in plan_ for spec in _specs(n, m, runs, seed, duration, load, system.sample_time)]
        if not specs:
            return
        # a process pool starts in seconds: below POOL_MIN_RUNS one process is sooner (the same records)
        records = run_all(specs, campaign, jobs if len(specs) >= POOL_MIN_RUNS else 1)
        for i, (n, m) in enumerate(plan_):
            state[n]["tried"][m] = _detected(records[i * runs:(i + 1) * runs])
        for st in state.values():
            st["next"] = []

    search_round()
    if progress is not None:
        progress(1, 2)
    for st in state.values():  # the finer magnitudes inside the bracket: between the doubling below and the found one
        found = _smallest(st["tried"])
        below = [m for m in st["tried"] if found is not None and m < found]
        if below:
            lo = max(below)
            st["next"] = [float(lo * (found / lo) ** (k / (FINE_STEPS + 1))) for k in range(1, FINE_STEPS + 1)]
    search_round()
    if progress is not None:
        progress(2, 2)
    out = {}
    for n, st in state.items():
        declared = declared_magnitude(n, system)
        entry = {"signal": st["signal"], "kind": st["kind"], "unit": st["unit"], "runs": runs, "within_samples": WITHIN,
                 "share_required": SHARE, "ceiling": st["ceiling"],
                 "tried": [[m, share] for m, share in sorted(st["tried"].items())]}
        minimum = _smallest(st["tried"])
        if minimum is None:
            best = max(st["tried"].values())
            at_best = min(m for m, share in st["tried"].items() if share == best)
            entry.update(minimum=None, share_of_range=None, best_share=best)
            if best < TABLE_SHARE:  # not a row: the table would hold what the IDS does not see
                entry.update(table_magnitude=None, table_from=None,
                             why=(f"detected within {WITHIN} samples in {best:.0%} of the runs at most, even at "
                                  f"{magnitude_text(st['kind'], st['unit'], st['ceiling'])} (the most the signal allows): the "
                                  "attack's effect stays inside what the residuals' thresholds let through"))
            else:
                entry.update(table_magnitude=declared if declared is not None else min(TABLE_MULTIPLE * at_best,
                                                                                         st["ceiling"]),
                             table_from=("the system's [scenarios]" if declared is not None else
                                         f"{TABLE_MULTIPLE:g} x the smallest magnitude detected in {best:.0%}"),
                             why=(f"detected within {WITHIN} samples in {best:.0%} of the runs at most, from "
                                  f"{magnitude_text(st['kind'], st['unit'], at_best)} on: the runs it misses are ones the attack "
                                  "hardly moves (a relative bias on a signal near 0) or the thresholds let through"))
        else:
            share_of_range = minimum if st["kind"] == "relative" else minimum / st["spread"]
            entry.update(minimum=minimum, share_of_range=share_of_range, detected_share=st["tried"][minimum],
                         table_magnitude=declared if declared is not None else TABLE_MULTIPLE * minimum,
                         table_from=("the system's [scenarios]" if declared is not None
                                     else f"{TABLE_MULTIPLE:g} x the minimum: the description declares none"))
        out[n] = entry
    return out
