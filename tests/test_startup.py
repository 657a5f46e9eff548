"""No window an attacker can open at the IDS's start or across a gap: the start-up allowance
(detectors/startup.py) instead of a muted warm-up, and gaps coasted instead of restarting."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from toolchain.codegen import reference_ids
from toolchain.detectors.artifact import load_detectors, load_model
from toolchain.detectors.startup import SETTLED_SHARE, Startup, startup_allowance
from toolchain.frameclock import GAP_SAMPLES
from toolchain.logs import read_log
from toolchain.runtime import FrameSampler, IdsRuntime
from toolchain.sim import scenario, simulate
from toolchain.system import load_system

REPO = Path(__file__).resolve().parents[1]
GENERATED = REPO / "generated"
SPEED = 0x110


@pytest.fixture(scope="module")
def dc_motor():
    system = load_system("dc_motor")
    return system, load_detectors(GENERATED / "calibration.json", system, load_model(GENERATED / "model.json", system))


def _ids(system):
    return IdsRuntime(system, GENERATED / "calibration.json", GENERATED / "model.json", GENERATED / "localization.json")


def _first_alarm(system, frames) -> float | None:
    """The IDS on frames (can_id, data, t_us), as `idtool detect` runs it: its first alarm's time."""
    ids, sampler = _ids(system), FrameSampler(system)
    for can_id, data, t_us in frames:
        for sample in sampler.on_frame(can_id, data, t_us / 1e6):
            ids.feed_sample(sample)
    for sample in sampler.flush():
        ids.feed_sample(sample)
    return ids.summary()["first_alarm_t"]


def _frames(system, name: str, start: float, duration: float = 20.0, seed: int = 3):
    run = simulate(system, scenario(name, duration, None, (start, duration) if name != "nominal" else None,
                                    system=system), duration, seed)
    return [(f.can_id, bytes(f.data), f.t_us) for f in run.frames]


def test_every_detector_records_its_warmup_and_the_staircase_covers_its_transient(dc_motor):
    """calibration.json holds each detector's warmup_samples and allowance; the allowance the ECU
    applies (halving) never falls below the derived one, and ends where that one is below 1 %."""
    system, detectors = dc_motor
    cal = json.loads((GENERATED / "calibration.json").read_text())
    for name, det in detectors.items():
        assert cal["detectors"][name]["warmup_samples"] == det.startup.samples
        assert 0 < det.startup.samples < round(5.0 / system.sample_time) * 2
    speed = detectors["speed"]
    g = speed.threshold.g
    bound = np.ones(speed.filt.A.shape[0])
    su = startup_allowance([speed.filt], bound, g, g)
    k = np.arange(su.samples + 50)
    M = speed.filt.A - speed.filt.L @ speed.filt.C
    W = np.linalg.cholesky(np.linalg.inv(speed.filt.Sigma)).T
    E = np.array([np.linalg.norm(W @ speed.filt.C @ np.linalg.matrix_power(M, j), axis=0).sum() for j in k])
    derived = 2 * np.sqrt(g) * E + E ** 2
    staircase = su.values(len(k))
    assert (staircase[: su.samples] >= derived[: su.samples]).all()
    assert (derived[su.samples:] <= SETTLED_SHARE * g).all()
    assert Startup().values(5).tolist() == [0.0] * 5


@pytest.mark.parametrize("offset", [0, 150, 400, 900, 1700])
def test_the_ids_booted_mid_run_raises_no_false_alarm(dc_motor, offset):
    """The IDS may start (or restart) while the motor runs: a filter started from zero then has
    the running state as its initial error, and the allowance covers it (nominal and load logs)."""
    system, _ = dc_motor
    for log_name in ("nominal.csv", "load.csv"):
        table = read_log(REPO / "datasets" / "dc_motor" / log_name, system).samples
        ids = _ids(system)
        for t, row in zip(table["t"].tolist()[offset:], table[ids.signals].itertuples(index=False, name=None)):
            ids.feed(list(row), t)
        assert ids.alarms == 0, (log_name, offset, ids.first_event)


def test_an_attack_just_after_boot_is_detected_at_once(dc_motor):
    """S2 (speed sensor +10 %) from t = 1 s: the IDS started at t = 0 is not muted; the alarm
    comes within a sample of the attack's first judged sample, as it does at t = 10 s."""
    system, _ = dc_motor
    early = _first_alarm(system, _frames(system, "S2", 1.0))
    late = _first_alarm(system, _frames(system, "S2", 10.0))
    assert early is not None and early <= 1.0 + 2 * system.sample_time + 1e-9, early
    assert late is not None and late <= 10.0 + 3 * system.sample_time, late


@pytest.mark.parametrize("suppressed", [1, 3, GAP_SAMPLES])
def test_suppressed_anchor_frames_before_an_attack_delay_nothing(dc_motor, suppressed):
    """An attacker who suppresses up to GAP_SAMPLES speed frames right before S2 gains nothing:
    the IDS coasts across the gap (the filters predict) instead of restarting."""
    system, _ = dc_motor
    frames = _frames(system, "S2", 10.0)
    plain = _first_alarm(system, frames)
    gap = (10.0 - suppressed * system.sample_time - 0.001) * 1e6
    tricked = [f for f in frames if not (f[0] == SPEED and gap <= f[2] < 10.0e6 - 1000)]
    assert len(frames) - len(tricked) == suppressed
    assert _first_alarm(system, tricked) == plain


def test_a_coasted_gap_in_a_nominal_run_raises_no_alarm(dc_motor):
    system, _ = dc_motor
    frames = _frames(system, "nominal", 0.0)
    assert _first_alarm(system, [f for f in frames if not (f[0] == SPEED and 9.49e6 <= f[2] < 9.999e6)]) is None


def test_the_replica_starts_as_after_a_saturation(dc_motor):
    """A controller replica needs no allowance: it boots resynchronizing (a time-varying filter
    from an unknown state), so its first residuals are on the chi-square scale already."""
    system, detectors = dc_motor
    ctrl = next(d for d in detectors.values() if d.replica is not None)
    assert ctrl.startup.excess == 0.0 and ctrl.startup.samples > 0
    cfg = _ids(system).cfg
    ref = reference_ids(cfg)
    st = ref.loops[[lp.name for lp in cfg.loops].index(ctrl.name)]
    assert st.saturated and st.coasted
