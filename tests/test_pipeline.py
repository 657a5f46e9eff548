"""`idtool pipeline` (stages skipped when up to date) and `idtool report` (checked in headless
Chromium)."""

from __future__ import annotations

import html
import json
import re
import shutil
import subprocess

import pytest

from toolchain.cli import main

CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking"]


def _stages(out: str) -> dict[str, str]:
    return {m.group(1).strip(): m.group(2) for m in re.finditer(r"^  (\w[\w ]*?)\s{2,}(up to date|done)", out, re.M)}


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("pipeline")


def test_pipeline_runs_every_stage_then_skips_what_is_up_to_date(run_dir, capsys):
    args = ["pipeline", "--out", str(run_dir), "--runs", "2", "--jobs", "2"]
    assert main(args) == 0
    first = capsys.readouterr().out
    assert set(_stages(first).values()) == {"done"} and len(_stages(first)) == 7
    for needle in ("models (fit on held-out data", "detectors at P = 1e-06", "localization table", "stealthy attacks",
                   "generated C:", "report:"):
        assert needle in first
    assert (run_dir / "avr" / "ids.c").is_file() and (run_dir / "avr-fixed" / "ids.c").is_file()
    assert main(args) == 0
    assert set(_stages(capsys.readouterr().out).values()) == {"up to date"}
    # --jobs does not change results, so it does not make a stage stale
    assert main(args[:-1] + ["1"]) == 0
    assert set(_stages(capsys.readouterr().out).values()) == {"up to date"}
    assert json.loads((run_dir / "assessment.json").read_text())["entries"]
    # more localization runs: localize and what reads its table run again; the stages before it,
    # and assess, which does not read the table, do not
    table = (run_dir / "localization.json").read_bytes()
    assert main(["pipeline", "--out", str(run_dir), "--runs", "3", "--jobs", "2"]) == 0
    stages = _stages(capsys.readouterr().out)
    assert {name for name, how in stages.items() if how == "done"} == {"localize", "codegen avr float",
                                                                      "codegen avr fixed", "report"}
    assert (run_dir / "localization.json").read_bytes() != table


def test_report_renders_every_figure_in_headless_chromium(run_dir, tmp_path):
    page = run_dir / "report" / "report.html"
    if not page.is_file():
        assert main(["report", "--calibration", str(run_dir / "calibration.json"), "--model", str(run_dir / "model.json"),
                     "--localization", str(run_dir / "localization.json"), "-o", str(run_dir / "report")]) == 0
    text = page.read_text()
    figures = text.count("<img ")
    assert figures == 4 + 1 + 2 + 14  # identification per loop, the stealthy bounds, Figs. 6-7, residual powers per scenario
    assert "<h2>Stealthy attacks</h2>" in text
    shown = html.unescape(text)
    assert "the stealthy attacker's reach" in shown and "the paper's baseline" in shown  # calibrate's comparison
    assert len(list((run_dir / "report").glob("*.png"))) == figures
    browser = shutil.which("chromium") or shutil.which("chromium-browser")
    if browser is None:
        pytest.skip("chromium not installed (make test installs Debian's chromium as root)")
    dom = subprocess.run([browser, *CHROMIUM_FLAGS, "--virtual-time-budget=10000", "--dump-dom", page.as_uri()],
                         capture_output=True, text=True, timeout=120).stdout
    assert f"figures rendered: {figures} of {figures}" in dom
    shot = tmp_path / "report.png"
    subprocess.run([browser, *CHROMIUM_FLAGS, f"--screenshot={shot}", "--window-size=1000,3000", page.as_uri()],
                   capture_output=True, timeout=120)
    assert shot.is_file() and shot.stat().st_size > 10_000


def test_pipeline_refuses_a_missing_log_in_one_line(tmp_path, capsys):
    assert main(["pipeline", "--out", str(tmp_path), "--identify-logs", str(tmp_path / "none.csv")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("idtool: error: ") and "none.csv" in err[0]


def test_progress_is_drawn_only_on_a_terminal():
    import io

    from toolchain.progress import Progress

    class Tty(io.StringIO):
        def isatty(self):
            return True

    quiet, tty = io.StringIO(), Tty()
    for stream in (quiet, tty):
        bar = Progress("work", stream)
        for i in range(1, 4):
            bar(i, 3)
    assert quiet.getvalue() == ""
    assert "work [" in tty.getvalue() and "3/3" in tty.getvalue() and tty.getvalue().endswith("\n")
