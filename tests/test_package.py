"""`pip install .` (not editable) gives a working idtool: the wheel is built, installed away from
the checkout, and run from an empty directory, where nothing of the source tree can stand in."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def test_the_wheel_installs_and_runs_a_stage_from_an_empty_directory(tmp_path):
    wheels, site, work = tmp_path / "wheels", tmp_path / "site", tmp_path / "empty"
    work.mkdir()
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(wheels),
                    str(REPO)], check=True, capture_output=True, text=True)
    wheel = next(wheels.glob("idtool-*.whl"))
    # installed without its dependencies (this environment has them) and without -e
    subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target", str(site), str(wheel)],
                   check=True, capture_output=True, text=True)
    env = dict(os.environ, PYTHONPATH=str(site))
    idtool = site / "bin" / "idtool"

    def run(*argv: str, cwd: Path = work) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, str(idtool), *argv], cwd=cwd, env=env, capture_output=True, text=True)

    where = subprocess.run([sys.executable, "-c", "import toolchain; print(toolchain.__file__)"], cwd=work, env=env,
                           capture_output=True, text=True, check=True).stdout.strip()
    assert Path(where).is_relative_to(site), where
    assert run("--help").returncode == 0
    sim = run("simulate", "--scenario", "S2", "--duration", "2", "-o", "s2.log")
    assert sim.returncode == 0, sim.stderr
    decoded = run("decode", "s2.log", "-o", "s2.csv")
    assert decoded.returncode == 0, decoded.stderr
    assert (work / "s2.csv").read_text().startswith("t,")
    # the committed artifacts name their logs relative to the checkout; the templates come from the wheel
    codegen = run("codegen", "--target", "host", "-o", str(work / "c"), cwd=REPO)
    assert codegen.returncode == 0, codegen.stderr
    def body(path: Path) -> bytes:  # past the banner, which names the inputs' paths
        return path.read_bytes().split(b"\n", 1)[1]

    assert body(work / "c" / "ids.c") == body(REPO / "generated" / "avr" / "ids.c")
