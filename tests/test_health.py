"""The health verdict per detector (toolchain.health): each weak point named, with its cause
and the change to try; "weak" only where it costs detection."""

from __future__ import annotations

import copy
import json

from tests.conftest import REPO
from toolchain.health import health, health_lines
from toolchain.system import load_system

GEN = REPO / "generated"


def _artifacts(root):
    return json.loads((root / "model.json").read_text()), json.loads((root / "calibration.json").read_text())


def test_the_committed_dc_motor_is_sound_where_its_evidence_is_and_says_why_elsewhere():
    model, cal = _artifacts(GEN)
    verdicts = health(load_system("dc_motor"), model, cal)
    assert verdicts["current"].verdict == "sound" and not verdicts["current"].weaknesses
    speed = verdicts["speed"]  # a Gaussian threshold, innovations not white: the rate is less certain
    assert speed.verdict == "caution" and all(not w.costs_detection for w in speed.weaknesses)
    assert "not white" in speed.weaknesses[0].what and "higher model order" in speed.weaknesses[0].change
    assert "extrapolated" in speed.unconfirmed and "3e+06 samples" in speed.unconfirmed


def test_a_poor_fit_and_a_heavy_threshold_make_a_detector_weak_with_their_causes():
    model, cal = _artifacts(GEN / "lane_keeping")
    lateral = health(load_system("lane_keeping"), model, cal)["lateral"]
    assert lateral.verdict == "weak" and any("held-out data" in w.what for w in lateral.weaknesses)
    model, cal = _artifacts(GEN)
    heavy = copy.deepcopy(cal)
    chi2 = heavy["detectors"]["current"]["report"]["threshold"]["chi2_isf"]
    heavy["detectors"]["current"]["threshold"] = {"kind": "fixed", "g": 9 * chi2}
    current = health(load_system("dc_motor"), model, heavy)["current"]
    assert current.verdict == "weak"
    assert "9 times the Gaussian" in current.weaknesses[0].what and "3 times larger" in current.weaknesses[0].what
    assert "grid" in current.weaknesses[0].cause  # white innovations, a quantized sensor: its rounding
    lines = health_lines({"current": current})
    assert lines[0].split() == ["current", "weak"] and lines[1].startswith("    - threshold")
