"""Real attacks on real systems nobody here made (../shared/datasets/real): each trained on its
benign logs, then judged on its attacks as `detect` judges them. bench/real_attacks.py measures
the same cases in full (the pipeline, every offline attack, the smallest detectable bias).

Each test skips, with the path it looked for, where that folder is absent."""

from __future__ import annotations

import contextlib
import io
import json

import pandas as pd

from tests.conftest import REPO, real_data
from toolchain.can_codec import frame_key
from toolchain.canlog import read_frames, write_frames
from toolchain.cli import main
from toolchain.runtime import IdsRuntime, frame_events, log_events
from toolchain.system import load_system
from toolchain.tamper import OfflineAttack, first_alarm_after, tamper

FIXTURES = REPO / "tests" / "fixtures" / "real"


def _train(system: str, identify: list, nominal: list, pfa: float, out) -> dict:
    """identify and calibrate, quietly; the calibration's detectors."""
    with contextlib.redirect_stdout(io.StringIO()):
        assert main(["identify", "--system", system, *map(str, identify), "-o", str(out / "model.json")]) == 0
        assert main(["calibrate", "--system", system, "--model", str(out / "model.json"), "--pfa", f"{pfa:g}",
                     *map(str, nominal), "-o", str(out / "calibration.json")]) == 0
    return json.loads((out / "calibration.json").read_text())["detectors"]


def _ids(system, out) -> IdsRuntime:
    return IdsRuntime(system, out / "calibration.json", out / "model.json", None)


def _slice_to(frames, t0: float, t1: float, path):
    start = float(frames["t"].iloc[0])
    part = frames[(frames["t"] >= start + t0) & (frames["t"] < start + t1)]
    write_frames([(int(round(t * 1e6)), frame_key(int(i), bool(e)), d)
                  for t, i, e, d in zip(part["t"], part["can_id"], part["extended"], part["data"])], path, ".log")
    return path


def test_the_real_stm32_motor_alarms_at_its_bias_and_not_at_its_start(tmp_path):
    """The 4 s open-loop log, trained on itself at P = 1e-3: its start from standstill is a
    regime of its own, so the unbiased log is quiet and a +10 % speed bias from 2.01 s alarms at
    its first sample."""
    log = real_data("dc-motor-stm32", "random_input_rsp.csv")
    detectors = _train("stm32_motor", [log], [log], 1e-3, tmp_path)
    assert detectors["speed"]["report"]["regime"]["adopted"]
    rows = log.read_text().splitlines()
    biased = [rows[0]] + [", ".join([t, v, f"{float(w) * 1.1:f}" if float(t) >= 2.01 - 1e-9 else w])
                          for t, v, w in ((x.strip() for x in row.split(",")) for row in rows[1:])]
    (tmp_path / "biased.csv").write_text("\n".join(biased) + "\n")
    system = load_system("stm32_motor")
    assert list(log_events(_ids(system, tmp_path), log)) == []
    events = list(log_events(_ids(system, tmp_path), tmp_path / "biased.csv"))
    assert events and 2.01 - 1e-9 <= events[0].t <= 2.01 + 2 * system.sample_time


def test_the_motec_cars_standstill_no_longer_sets_its_moving_threshold(tmp_path):
    """Trained on the first 60 s, judged on the last 30 s (held out): the standstill's dead zone
    is a regime, the threshold elsewhere at least 10 times lower; the held-out part is quiet and
    a 0.5 m/s speed bias, or a replay of 8 s before, alarms at its first sample."""
    frames = read_frames(real_data("can", "motec", "can_sample.log"))
    system_path = str(FIXTURES / "motec_car.toml")
    detectors = _train(system_path, [_slice_to(frames, 0, 30, tmp_path / "id.log")],
                       [_slice_to(frames, 0, 60, tmp_path / "nominal.log")], 1e-6, tmp_path)
    speed = detectors["speed"]
    assert speed["regime"]["signal"] == "speed" and speed["regime"]["low"] is None  # speed at its floor, 0
    assert speed["threshold"]["g"] * 10 <= speed["regime"]["g"]
    system = load_system(system_path)
    held = read_frames(_slice_to(frames, 60, 1e9, tmp_path / "test.log"))
    assert frame_events(_ids(system, tmp_path), held) == []
    t0 = float(held["t"].iloc[0])
    for attack in (OfflineAttack("speed", "bias", 10.0, 20.0, 0.5), OfflineAttack("speed", "replay", 10.0, 20.0, 8.0)):
        attacked, changed = tamper(system, held, attack)
        first = first_alarm_after(frame_events(_ids(system, tmp_path), attacked), t0 + attack.start)
        assert first is not None and first - float(held["t"][changed].min()) <= 2 * system.sample_time, attack


def test_the_crysys_masquerade_is_found_inside_its_window_and_nothing_else(tmp_path):
    folder = real_data("can", "crysys")
    benign = folder / "S-1-1-benign.log"
    system_path = str(FIXTURES / "crysys_car.toml")
    _train(system_path, [benign], [benign], 1e-3, tmp_path)
    lines, labelled = [], []
    for line in (folder / "S-1-1-malicious-CONST-msg-mod-0x410.log").read_text().splitlines():
        fields = line.split()
        lines.append(" ".join(fields[:3]))
        if fields[3] != "False" or fields[4] != "False":
            labelled.append(float(fields[0].strip("()")))
    (tmp_path / "malicious.log").write_text("\n".join(lines) + "\n")
    events = list(log_events(_ids(load_system(system_path), tmp_path), tmp_path / "malicious.log"))
    start, end = min(labelled), max(labelled)
    assert events and all(start <= e.t <= end for e in events), [(e.t, e.residuals) for e in events]
    assert all(e.kind == "residual" for e in events)  # the log's end is no silence


def test_the_j1939_torque_injection_alarms_within_a_sample_and_nothing_before(tmp_path):
    folder = real_data("can", "j1939")
    system_path = str(FIXTURES / "j1939_truck.toml")
    _train(system_path, [folder / "normal.log"], [folder / "normal.log"], 1e-4, tmp_path)
    labels = pd.read_csv(folder / "labeled_TSC1.csv", usecols=["timestamp", "label"])
    start = float(labels["timestamp"][labels["label"] != "normal"].min())
    system = load_system(system_path)
    events = list(log_events(_ids(system, tmp_path), folder / "tsc1.log"))
    assert events and start - 1e-9 <= events[0].t <= start + 2 * system.sample_time, [e.t for e in events]
