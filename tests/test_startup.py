"""No window an attacker can open at the IDS's start or across a gap: each filter starts
time-varying from an unknown state (kalman.time_varying_start), judged from the first sample,
instead of a muted warm-up; and gaps are coasted instead of restarting the IDS."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from toolchain.codegen import reference_ids
from toolchain.detectors.artifact import load_detectors, load_model
from toolchain.detectors.kalman import booted_residuals_batch, steady_state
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


def test_every_detector_records_its_warmup_and_the_ecu_tables_are_the_filters_start(dc_motor):
    """calibration.json holds each detector's warmup_samples: its filter's start, which the ECU
    runs from the same table (codegen) and calibration.json's reader checks."""
    system, detectors = dc_motor
    cal = json.loads((GENERATED / "calibration.json").read_text())
    cfg = _ids(system).cfg
    for lp in cfg.loops:
        det = detectors[lp.name]
        assert cal["detectors"][lp.name]["warmup_samples"] == det.warmup_samples
        table = lp.sched_K if lp.kind == "saturating" else lp.boot_K
        assert len(table) == det.warmup_samples
        assert 0 < det.warmup_samples < round(5.0 / system.sample_time)  # the old blind 5 s: far shorter
    assert cfg.warmup == max(d.warmup_samples for d in detectors.values())


def test_the_start_is_the_time_varying_filter_and_its_residuals_are_white():
    """booted_residuals_batch is the per-sample time-varying filter, then the steady one (its
    lfilter part corrected for the state at the table's end); the started residuals of a model
    that holds are on the steady scale from the first sample, whatever the initial state."""
    rng = np.random.default_rng(1)
    A, B = np.array([[0.95, 0.1], [0.0, 0.9]]), np.array([[0.3], [1.0]])
    C, D = np.array([[1.0, 0.2]]), np.zeros((1, 1))
    Q, R = np.eye(2) * 0.01, np.eye(1) * 0.04
    f = steady_state(A, B, C, D, Q, R)
    gains, norms = f.start()
    runs, n = 400, 60
    u = rng.normal(size=(runs, n, 1))
    y = np.zeros((runs, n, 1))
    for i in range(runs):  # each run from its own state, far from 0
        x = rng.normal(scale=50.0, size=2)
        for k in range(n):
            y[i, k] = C @ x + rng.normal(scale=0.2)
            x = A @ x + B @ u[i, k] + rng.multivariate_normal(np.zeros(2), Q)
    got = booted_residuals_batch(f, list(u), list(y))
    x = np.zeros(2)
    want = []
    for k in range(n):  # run 0, one sample at a time
        if k:
            x = A @ x + B @ u[0, k - 1]
        r = y[0, k] - C @ x
        x = x + (gains[k] if k < len(gains) else f.K) @ r
        want.append(norms[k] @ r if k < len(gains) else r)
    np.testing.assert_allclose(got[0], np.array(want), rtol=1e-9, atol=1e-9)
    z = np.array([f.power(r) for r in got])  # (runs, n): chi-square with 1 dof once the state is known
    states = A.shape[0]  # the first samples determine the state: their residuals are small, never large
    assert np.all(np.abs(z[:, states:].mean(axis=0) - 1.0) < 0.35), z.mean(axis=0)
    assert np.all(z[:, :states].mean(axis=0) < 1.35)
    assert np.quantile(z, 0.999) < 16.0  # no start-up tail: chi-square(1) puts 0.1 % beyond 10.8


@pytest.mark.parametrize("offset", [0, 150, 400, 900, 1700])
def test_the_ids_restarted_mid_run_raises_no_false_alarm(dc_motor, offset):
    """After a gap the IDS starts again while the motor runs (the C's ids_restart): its filters
    start from an unknown state and its context model at its equilibrium for the first PWM, and
    nothing alarms (nominal and load logs)."""
    system, _ = dc_motor
    for log_name in ("nominal.csv", "load.csv"):
        table = read_log(REPO / "datasets" / "dc_motor" / log_name, system).samples
        ids = _ids(system)
        rows = table[ids.signals].iloc[offset:].itertuples(index=False, name=None)
        for i, (t, row) in enumerate(zip(table["t"].tolist()[offset:], rows)):
            ids.feed(list(row), t, restart=i == 0 and offset > 0)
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
    """A controller replica's start is its resynchronization: the same time-varying filter from
    an unknown state, its first residuals on the chi-square scale already."""
    system, detectors = dc_motor
    ctrl = next(d for d in detectors.values() if d.replica is not None)
    cfg = _ids(system).cfg
    ref = reference_ids(cfg)
    i = [lp.name for lp in cfg.loops].index(ctrl.name)
    st = ref.loops[i]
    assert st.saturated and st.coasted
    assert len(cfg.loops[i].sched_K) == ctrl.warmup_samples
    assert all(s.boot == 0 for s, lp in zip(ref.loops, cfg.loops) if lp.kind != "saturating")
