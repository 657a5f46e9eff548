"""Calibration end to end: the committed artifacts regenerated, and the artifact deterministic.
Apart from test_calibrate.py's building blocks (and test_calibrate_rate.py) so that the suite's
two workers share the heavy tests."""

from __future__ import annotations

import json
from pathlib import Path

from tests.same_output import SOLVER_RTOL, assert_same_output
from tests.test_calibrate import DATASET, REFERENCE
from toolchain.cli import main


def test_committed_artifacts_are_what_the_stages_write(tmp_path, monkeypatch):
    """generated/ holds the output for the default dataset: regenerated, byte for byte."""
    root = Path(__file__).resolve().parents[1]
    monkeypatch.chdir(root)
    model, calibration = tmp_path / "model.json", tmp_path / "calibration.json"
    assert main(["identify", "-o", str(model)]) == 0  # default logs: the system's [datasets]
    assert_same_output(model.read_bytes(), (root / "generated" / "model.json").read_bytes(), "model.json")
    assert main(["calibrate", "--pfa", "1e-6", "--model", "generated/model.json", "-o", str(calibration)]) == 0
    assert_same_output(calibration.read_bytes(), (root / "generated" / "calibration.json").read_bytes(), "calibration.json",
                       SOLVER_RTOL)


def test_calibration_artifact_is_complete_and_deterministic(tmp_path, capsys):
    out1, out2 = tmp_path / "a.json", tmp_path / "b.json"
    args = ["calibrate", str(DATASET / "nominal.csv"), "--load", str(DATASET / "load.csv"), "--pfa", "1e-6",
            "--model", str(REFERENCE / "generated" / "model.json"), "--impact-horizon", "0"]
    assert main(args + ["-o", str(out1)]) == 0
    assert main(args + ["-o", str(out2)]) == 0
    assert out1.read_bytes() == out2.read_bytes()
    data = json.loads(out1.read_text())
    assert data["pfa"] == 1e-6 and set(data["detectors"]) == {"speed", "controller", "current", "armature"}
    for det in data["detectors"].values():
        assert {"Q", "R", "K", "Sigma", "dof", "threshold", "estimation", "achieved_pfa", "pfa_upper_95",
                "samples_used"} <= set(det)
        assert det["threshold"]["kind"] in ("fixed", "adaptive") and det["pfa_upper_95"] > 1e-6
    out = capsys.readouterr().out
    assert "paper hand-set" in out and "confirming 1e-06 takes about 3e+06 samples" in out
