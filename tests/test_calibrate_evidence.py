"""Calibration end to end: the committed artifacts regenerated, and the artifact deterministic.
Apart from test_calibrate.py's building blocks (and test_calibrate_rate.py) so that the suite's
two workers share the heavy tests."""

from __future__ import annotations

import contextlib
import io
import json
from pathlib import Path

import pytest

from tests.same_output import SOLVER_RTOL, assert_same_output
from toolchain.cli import main

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_CALIBRATE = ["calibrate", "--pfa", "1e-6", "--model", "generated/model.json"]  # as generated/ was made


def _calibrate_default(out: Path) -> str:
    """calibrate on the default dataset, as generated/calibration.json was made (from the
    repository's root: the artifact records its inputs' paths); what it printed."""
    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(ROOT)
        printed = io.StringIO()
        with contextlib.redirect_stdout(printed):
            assert main(DEFAULT_CALIBRATE + ["-o", str(out)]) == 0
    return printed.getvalue()


@pytest.fixture(scope="module")
def default_calibration(tmp_path_factory):
    """One calibration of the default dataset, shared: (its path, what calibrate printed)."""
    out = tmp_path_factory.mktemp("calibration") / "calibration.json"
    return out, _calibrate_default(out)


def test_committed_artifacts_are_what_the_stages_write(tmp_path, monkeypatch, default_calibration):
    """generated/ holds the output for the default dataset: regenerated, byte for byte."""
    monkeypatch.chdir(ROOT)
    model = tmp_path / "model.json"
    assert main(["identify", "-o", str(model)]) == 0  # default logs: the system's [datasets]
    assert_same_output(model.read_bytes(), (ROOT / "generated" / "model.json").read_bytes(), "model.json")
    calibration, _ = default_calibration
    assert_same_output(calibration.read_bytes(), (ROOT / "generated" / "calibration.json").read_bytes(), "calibration.json",
                       SOLVER_RTOL)


def test_calibration_artifact_is_complete_and_deterministic(tmp_path, default_calibration):
    """The same inputs twice, in one process (nothing cached between runs): the same bytes."""
    first, printed = default_calibration
    again = tmp_path / "again.json"
    _calibrate_default(again)
    assert again.read_bytes() == first.read_bytes()
    data = json.loads(first.read_text())
    assert data["pfa"] == 1e-6 and set(data["detectors"]) == {"speed", "controller", "current", "armature"}
    for det in data["detectors"].values():
        assert {"Q", "R", "K", "Sigma", "dof", "threshold", "estimation", "achieved_pfa", "pfa_upper_95",
                "samples_used"} <= set(det)
        assert det["threshold"]["kind"] in ("fixed", "adaptive") and det["pfa_upper_95"] > 1e-6
    assert "paper hand-set" in printed and "confirming 1e-06 takes about 3e+06 samples" in printed
