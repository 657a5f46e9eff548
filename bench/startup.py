"""How long each command takes to start, beside cantools': `make bench` (or
`.venv/bin/python bench/startup.py [--repeat N]`).

Each command runs as a user runs it, the console script in a fresh process, REPEAT times; the
figure is the median wall time. The anchor is `cantools --help` (a CLI of the same kind, whose
subcommands load on use), measured in the same run on the same interpreter.

Goals: `idtool --help` within 0.5 s, `idtool detect` on a 10 s CAN log of the DC motor within
1.5 s (the committed IDS: its artifacts read and checked, the log sampled frame by frame).
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from figures import Figure, at_most, write
from machine import load

REPO = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
REPEAT = 5
GOALS = {"--help": 0.5, "detect": 1.5}  # s


def wall_s(argv: list[str], repeat: int) -> float:
    """The median wall time of `argv` over `repeat` fresh processes (each must succeed)."""
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        subprocess.run(argv, cwd=REPO, check=True, capture_output=True)
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=REPEAT)
    args = parser.parse_args()
    idtool, cantools = str(BIN / "idtool"), str(BIN / "cantools")
    with tempfile.TemporaryDirectory(prefix="idtool-startup-") as tmp:
        log = Path(tmp) / "s2.log"
        subprocess.run([idtool, "simulate", "--scenario", "S2", "--duration", "10", "--seed", "5", "-o", str(log)],
                       cwd=REPO, check=True, capture_output=True)
        commands = {
            "--help": [idtool, "--help"],
            "detect": [idtool, "detect", str(log)],
            "decode": [idtool, "decode", str(log), "-o", str(Path(tmp) / "s2.csv")],
            "check": [idtool, "check", "--system", "dc_motor", str(log)],
            "calibrate --help": [idtool, "calibrate", "--help"],
        }
        before = load()
        anchor = wall_s([cantools, "--help"], args.repeat)
        ours = {name: wall_s(argv, args.repeat) for name, argv in commands.items()}
        after = load()
    print(f"start-up, median of {args.repeat} fresh processes; cantools --help {anchor:.2f} s")
    figures = []
    for name, seconds in ours.items():
        what = f"idtool {name}" + (" (a 10 s CAN log)" if name in ("detect", "decode", "check") else "")
        print(f"  {what:40s} {seconds:6.2f} s  ({seconds / anchor:.1f}x cantools --help)")
        label = f"{what}: wall time"
        text = f"cantools --help: {anchor:.2f} s"
        figures.append(at_most(label, seconds, GOALS[name], "s", text) if name in GOALS else
                       Figure(label, seconds, "s", text))
    write("startup", f"each command's start-up, median of {args.repeat} runs", figures, before, after)


if __name__ == "__main__":
    main()
