"""The DC motor's IDS built from logs of its `realistic` ECU clocks, as a user whose ECUs have
those clocks builds it; shared by bench/clocks.py and bench/red_team.py.

The logs are the reference logs of datasets/dc_motor/README.md (same commands and seeds),
simulated again with `--clocks realistic`; identify, calibrate (P = 1e-6) and localize run on
them through the CLI, as a user runs them.
"""

from __future__ import annotations

import contextlib
import io
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from toolchain.cli import main as idtool  # noqa: E402

COMMANDS = [  # datasets/dc_motor/README.md, with --clocks realistic
    ["simulate", "--scenario", "openloop", "--duration", "600", "--seed", "1", "-o", "openloop.log"],
    ["simulate", "--scenario", "nominal", "--duration", "120", "--seed", "2", "-o", "nominal.log"],
    ["simulate", "--scenario", "S1", "--duration", "120", "--seed", "3", "--load", "10:30:0.2:0.5",
     "--load", "45:65:0.4:0.5", "--load", "80:100:0.6:0.5", "-o", "load.log"],
]
LOCALIZE_RUNS = 10  # per scenario, on realistic clocks too


class StageFailed(Exception):
    pass


def run(argv: list[str]) -> str:
    """One idtool command; its stdout, or StageFailed with its last line of stderr."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        status = idtool(argv)
    if status != 0:
        raise StageFailed(f"idtool {argv[0]} refused: {err.getvalue().strip().splitlines()[-1]}")
    return out.getvalue()


def simulate_logs(directory: Path) -> None:
    """openloop.log, nominal.log and load.log in `directory`, on realistic clocks."""
    for argv in COMMANDS:
        run(argv[:-1] + [str(directory / argv[-1])] + ["--clocks", "realistic"])


def identify(directory: Path) -> Path:
    model = directory / "model.json"
    run(["identify", *(str(directory / name) for name in ("openloop.log", "nominal.log", "load.log")), "-o", str(model)])
    return model


def calibrate_and_localize(directory: Path, jobs: int = 2) -> None:
    """calibration.json and localization.json beside model.json (StageFailed: a stage refused)."""
    run(["calibrate", "--pfa", "1e-6", str(directory / "nominal.log"), "--load", str(directory / "load.log"),
         "--model", str(directory / "model.json"), "-o", str(directory / "calibration.json")])
    run(["localize", "--runs", str(LOCALIZE_RUNS), "--jobs", str(jobs), "--clocks", "realistic", "--calibration",
         str(directory / "calibration.json"), "--model", str(directory / "model.json"), "-o",
         str(directory / "localization.json")])


def build(directory: Path, jobs: int = 2) -> Path:
    """The whole IDS in `directory` (its logs, model, calibration and localization)."""
    simulate_logs(directory)
    identify(directory)
    calibrate_and_localize(directory, jobs)
    return directory
