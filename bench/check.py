"""The figures of the last `make bench` that miss their goals: `.venv/bin/python bench/check.py`.

Exit status 0 when every figure with a goal meets it, 1 otherwise (and when a bench with
goals has not run)."""

from __future__ import annotations

import sys

from figures import read_all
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
    total = sum(f["met"] is not None for run in runs.values() for f in run["figures"])
    print(f"{total - sum(' not run' not in m for m in misses)} of {total} figures meet their goals"
          + (f"; {len(misses)} to look at" if misses else ""))
    return 1 if misses else 0


if __name__ == "__main__":
    sys.exit(main())
