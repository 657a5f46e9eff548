"""The committed reference logs are exactly what the commands in their README produce."""

from __future__ import annotations

import shlex
from pathlib import Path

import pytest

from tests.same_output import assert_same_output
from toolchain.cli import main
from toolchain.logs import read_log

DATASETS = Path(__file__).resolve().parents[1] / "datasets"
DATASET = DATASETS / "dc_motor"


def _commands(name: str = "dc_motor") -> list[list[str]]:
    lines = [line.strip() for line in (DATASETS / name / "README.md").read_text().splitlines()]
    return [shlex.split(line)[1:] for line in lines if line.startswith("idtool simulate ")]


def test_readme_lists_the_three_reference_logs():
    outputs = {Path(a).name for cmd in _commands() for i, a in enumerate(cmd) if cmd[i - 1] == "-o"}
    assert outputs == {"openloop.csv", "nominal.csv", "nominal.log", "load.csv", "load.log"}
    outputs = {Path(a).name for cmd in _commands("lane_keeping") for i, a in enumerate(cmd) if cmd[i - 1] == "-o"}
    assert outputs == {"identify.csv", "nominal.csv", "nominal.log", "load.csv", "load.log"}


@pytest.mark.parametrize("command", _commands() + _commands("lane_keeping"),
                         ids=lambda c: ("lane_keeping-" if "lane_keeping" in c else "") + c[c.index("--scenario") + 1]
                         + ("-" + c[c.index("--duration") + 1] if "lane_keeping" in c else ""))
def test_each_reference_log_is_regenerated_byte_for_byte(command, tmp_path, capsys):
    dataset = DATASETS / ("lane_keeping" if "lane_keeping" in command else "dc_motor")
    redirected, targets = [], []
    for i, arg in enumerate(command):
        if i and command[i - 1] == "-o":
            targets.append(Path(arg))
            arg = str(tmp_path / Path(arg).name)
        redirected.append(arg)
    assert main(redirected) == 0
    for target in targets:
        assert_same_output((tmp_path / target.name).read_bytes(), (dataset / target.name).read_bytes(), target.name)


def test_reference_logs_are_usable(system):
    openloop = read_log(DATASET / "openloop.csv", system, require=["speed", "pwm", "current"])
    assert openloop.samples.t.iloc[-1] >= 600 - 0.05
    assert openloop.samples.pwm.nunique() > 100  # persistently exciting: many levels
    load = read_log(DATASET / "load.log", system)
    assert load.samples.current.max() > 1.2  # the load episodes show in the context signal
    total = sum(p.stat().st_size for p in DATASET.iterdir())
    assert total < 5e6
