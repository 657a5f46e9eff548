"""A command loads what it uses: `idtool --help` none of the libraries (a command's own --help
loads that command), the light commands
(decode, detect, check) none of the heavy ones (python-control, cvxpy, matplotlib: seconds;
asammdf: python-can's MF4 support, loaded for an MF4 log only). Each runs in a fresh interpreter,
which then names the modules it holds."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
HEAVY = {"control", "cvxpy", "matplotlib", "asammdf"}
LIBRARIES = HEAVY | {"numpy", "scipy", "pandas", "can", "cantools", "jinja2"}
SLOW = {"scipy.signal", "scipy.stats"}  # 1.5 s of scipy that the IDS and check do not need (the simulators do)

RUN = """
import json, sys
{preload}
from toolchain.cli import main
try:
    status = main(json.loads(sys.argv[1]))
except SystemExit as stop:  # --help
    status = stop.code
print(json.dumps({"status": status, "modules": sorted(sys.modules)}), file=sys.stderr)
"""


def loaded(argv: list[str] | None, preload: str = "", cwd: Path = REPO) -> set[str]:
    """The top-level modules an interpreter holds after `preload` and `idtool argv` (after
    `import toolchain.cli` only, for None)."""
    code = "import sys, toolchain.cli; print(__import__('json').dumps({'status': 0, 'modules': sorted(sys.modules)}), " \
           "file=sys.stderr)" if argv is None else RUN.replace("{preload}", preload)
    done = subprocess.run([sys.executable, "-c", code, *([] if argv is None else [json.dumps(argv)])], cwd=cwd,
                          capture_output=True, text=True, timeout=120)
    report = json.loads(done.stderr.strip().splitlines()[-1])
    assert report["status"] == 0, done.stderr
    return {m.split(".")[0] for m in report["modules"]} | {m for m in report["modules"] if m in SLOW}


@pytest.mark.parametrize("argv", [None, ["--help"], ["--version"]], ids=["import", "help", "version"])
def test_the_cli_and_its_help_load_no_library(argv):
    assert not loaded(argv) & LIBRARIES


@pytest.fixture(scope="module")
def can_log(tmp_path_factory) -> Path:
    from toolchain.sim import scenario, simulate, write_outputs
    from toolchain.system import load_system

    path = tmp_path_factory.mktemp("loads") / "s2.log"
    write_outputs(simulate(load_system("dc_motor"), scenario("S2"), 4.0, 5), [path])
    return path


def test_detect_on_a_can_log_loads_no_heavy_library(can_log):
    assert not loaded(["detect", str(can_log)]) & (HEAVY | SLOW)


def test_decode_of_a_can_log_loads_no_heavy_library(can_log, tmp_path):
    assert not loaded(["decode", str(can_log), "-o", str(tmp_path / "s.csv")]) & HEAVY


def test_check_with_the_artifacts_loads_no_heavy_library(can_log):
    assert not loaded(["check", "--system", "dc_motor", str(can_log), "--calibration", "generated/calibration.json",
                       "--model", "generated/model.json", "--localization", "generated/localization.json"]) & (HEAVY | SLOW)


def test_what_a_command_loads_is_seen():
    """The other side of the tests above, so that they can fail: a library a command imports
    (here one the interpreter imports before --help) is in what `loaded` reports."""
    assert {"cvxpy", "control"} <= loaded(["--help"], preload="import cvxpy, control")
