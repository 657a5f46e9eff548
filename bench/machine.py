"""The machine's load around a benchmark, in one definition for every bench script."""

from __future__ import annotations

import math
import os
import resource
import time
from dataclasses import dataclass

import numpy as np

# A run is "quiet" when nothing else ran: the other processes' CPU time over the run under a
# tenth of one core. The load average alone cannot tell: it trails by a minute, so a bench
# started right after another (as `make bench` runs them) inherits its predecessor's load.
QUIET_OTHERS = 0.1  # cores
# Nor can either see a host that runs this VM slower (its neighbours, its clock): on 2026-12-24
# the same campaign took 30.5 s and, an hour later with nothing else running, 39.5 s. A short
# fixed workload timed before and after tells: a run whose two probes differ by more than this
# factor is "loaded", and bench/check.py names the runs whose probe is that much slower than the
# fastest run's.
SLOWER = 1.25
PROBE_ROUNDS, PROBE_STEPS = 3, 40_000


@dataclass(frozen=True)
class Load:
    """A snapshot: the 1-minute load average, the CPU time every process on the machine has
    spent (/proc/stat) and this process's own with its waited-for children's, in seconds."""

    average: float
    busy_s: float | None
    own_s: float
    at_s: float
    probe_s: float | None = None  # the speed probe's time (probe_s()), None where not taken


def _busy_s() -> float | None:
    """CPU seconds of every process since boot: /proc/stat's first line less idle and iowait."""
    try:
        with open("/proc/stat") as f:
            ticks = [int(x) for x in f.readline().split()[1:]]
    except (OSError, ValueError):
        return None
    return (sum(ticks) - ticks[3] - ticks[4]) / os.sysconf("SC_CLK_TCK")


def probe_s() -> float:
    """The machine's speed now: the best of a few timings of a fixed workload like idtool's
    (an interpreted loop of small numpy calls and float arithmetic), in seconds."""
    best = math.inf
    for _ in range(PROBE_ROUNDS):
        start = time.perf_counter()
        x, total = np.zeros(8), 0.0
        for i in range(PROBE_STEPS):
            x = x * 0.5 + 1.0
            total += i * 0.5
        best = min(best, time.perf_counter() - start)
    return best


def load() -> Load:
    probe = probe_s()
    own = sum(getattr(resource.getrusage(who), field) for who in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN)
              for field in ("ru_utime", "ru_stime"))
    return Load(os.getloadavg()[0], _busy_s(), own, time.monotonic(), probe)


def others_cores(before: Load, after: Load) -> float | None:
    """Cores the other processes kept busy on average between two snapshots (None without
    /proc/stat). A child still running at `after` counts as another process."""
    if before.busy_s is None or after.busy_s is None or after.at_s <= before.at_s:
        return None
    return max(0.0, (after.busy_s - before.busy_s) - (after.own_s - before.own_s)) / (after.at_s - before.at_s)


def load_note(before: Load, after: Load) -> str:
    """'quiet' or 'loaded', with what it was told from."""
    others = others_cores(before, after)
    averages = f"load average {before.average:.2f} before, {after.average:.2f} after, {os.cpu_count()} cores"
    steady = True
    if before.probe_s and after.probe_s:
        steady = max(before.probe_s, after.probe_s) <= SLOWER * min(before.probe_s, after.probe_s)
        averages += f"; speed probe {before.probe_s:.3f} s before, {after.probe_s:.3f} s after"
    if others is None:  # no /proc/stat: the load averages alone
        quiet = before.average < 0.5 and after.average < 1.5 and steady
        return f"{'quiet' if quiet else 'loaded'}: {averages}"
    quiet = others < QUIET_OTHERS and steady
    return f"{'quiet' if quiet else 'loaded'}: other processes {others:.2f} cores over the run ({averages})"
