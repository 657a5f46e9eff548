"""The machine's load around a benchmark, in one definition for every bench script."""

from __future__ import annotations

import os
import resource
import time
from dataclasses import dataclass

# A run is "quiet" when nothing else ran: the other processes' CPU time over the run under a
# tenth of one core. The load average alone cannot tell: it trails by a minute, so a bench
# started right after another (as `make bench` runs them) inherits its predecessor's load.
QUIET_OTHERS = 0.1  # cores


@dataclass(frozen=True)
class Load:
    """A snapshot: the 1-minute load average, the CPU time every process on the machine has
    spent (/proc/stat) and this process's own with its waited-for children's, in seconds."""

    average: float
    busy_s: float | None
    own_s: float
    at_s: float


def _busy_s() -> float | None:
    """CPU seconds of every process since boot: /proc/stat's first line less idle and iowait."""
    try:
        with open("/proc/stat") as f:
            ticks = [int(x) for x in f.readline().split()[1:]]
    except (OSError, ValueError):
        return None
    return (sum(ticks) - ticks[3] - ticks[4]) / os.sysconf("SC_CLK_TCK")


def load() -> Load:
    own = sum(getattr(resource.getrusage(who), field) for who in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN)
              for field in ("ru_utime", "ru_stime"))
    return Load(os.getloadavg()[0], _busy_s(), own, time.monotonic())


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
    if others is None:  # no /proc/stat: the load averages alone
        quiet = before.average < 0.5 and after.average < 1.5
        return f"{'quiet' if quiet else 'loaded'}: {averages}"
    return f"{'quiet' if others < QUIET_OTHERS else 'loaded'}: other processes {others:.2f} cores over the run ({averages})"
