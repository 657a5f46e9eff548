"""The figures of the last `make bench` that miss their goals: `.venv/bin/python bench/check.py`.

Exit status 0 when every figure with a goal meets it, 1 otherwise (and when a bench with
goals has not run)."""

from __future__ import annotations

import sys

from figures import read_all
from machine import SLOWER
from measurements import EXPECTED


def main() -> int:
    runs = {r["bench"]: r for r in read_all()}
    misses = [f"{bench}: not run" for bench in EXPECTED if bench not in runs]
    for bench, run in runs.items():
        for f in run["figures"]:
            if f["met"] is False:
                misses.append(f"{bench}: {f['name']}: {f['ours']:.4g} {f['unit']}, goal {f['goal']} ({run['machine']})")
    for line in misses:
        print(line)
    for line in slowed(runs):
        print(line)
    total = sum(f["met"] is not None for run in runs.values() for f in run["figures"])
    print(f"{total - sum(' not run' not in m for m in misses)} of {total} figures meet their goals"
          + (f"; {len(misses)} to look at" if misses else ""))
    return 1 if misses else 0


def slowed(runs: dict[str, dict]) -> list[str]:
    """The runs measured on a machine slower than the fastest run's by more than SLOWER (their
    speed probes): their times read high, whatever the load said."""
    probes = {bench: min(p for p in run["probe_s"] if p) for bench, run in runs.items()
              if any(run.get("probe_s") or [])}
    if not probes:
        return []
    fastest = min(probes.values())
    return [f"{bench}: measured on a machine {probe / fastest:.2f}x slower than the fastest run's "
            f"(speed probe {probe:.3f} s against {fastest:.3f} s): its times read high"
            for bench, probe in probes.items() if probe > SLOWER * fastest]


if __name__ == "__main__":
    sys.exit(main())
