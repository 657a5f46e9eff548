"""`calibrate`: one detector per monitored loop, tuned from data to a false-alarm target.

Per loop: the steady-state Kalman filter of the identified model, with Q and R from the data
(ALS, cross-checked by innovation maximum likelihood; physical priors where exact: the
controller's command is an integer, so R_ctrl = LSB^2 / 12); the threshold on r' Sigma^-1 r for
the per-sample false-alarm probability P (thresholds.py); and context awareness, both of the
paper's methods: adaptive estimation (the plant's B from the identified map B(c)) and adaptive
thresholding (g = a c + b). Each option is scored on the load logs (false alarms) and on a
simulated S2 attack (detection); the default per loop is the one with fewer false alarms under
load at equal detection, and the report says so.

Nominal logs give Q, R and the base threshold; load logs, the context-aware parts.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from scipy import stats
from scipy.optimize import minimize

from .. import __version__
from ..artifacts import artifact_bytes, display_path
from ..codegen.config import IdsRanges
from ..codegen.ranges import measure_ranges
from ..context import context_loop
from ..detectors import Replica, Threshold
from ..detectors.artifact import largest_context, load_model, loop_data_of
from ..detectors.base import gaussian_threshold
from ..detectors.detector import Detector, LoopData, detector_json
from ..detectors.kalman import steady_state, step_signature
from ..detectors.regime import REGIME_MAX_SHARE, Regime, regime_places
from ..detectors.replica import saturating_residuals
from ..errors import InputError, NumericalError
from ..ident.lti import StateSpaceModel
from ..logs import SampledLog, read_log
from ..paper import PAPER_HAND_SET
from ..schema import MAX_THRESHOLD_FACTOR, check_calibration, sha256_of
from ..system import SystemDescription
from ..timing import TimingCalibration
from . import cusum, impact
from . import trials as simulated
from .noise import als, innovation_mle, q_basis, quantization_step
from .thresholds import adaptive_threshold, clopper_pearson_upper, fixed_threshold
from .timing import calibrate_timing, frame_logs, monitored_messages

__all__ = ["ALS_ITERATIONS", "CHOOSE_BY", "CONFIRM_LEAD", "DETECTION_WINDOW", "ESTIMATIONS", "GUARD_STEP_SHARE",
           "SATURATION_GUARD", "SCHEDULE_CHANGE_WINDOW", "SCHEDULE_LEAD", "SCHEDULE_MIN_SPAN", "SCHEDULE_QUANTILE",
           "THRESHOLDS", "TRANSIENT", "WINDOW", "Calibration", "CalibrateOptions", "calibrate",
           "command_lsb"]

SCHEDULE_MIN_SPAN = 400  # load samples beyond c0 a load log must have for the load gain to be tuned
SCHEDULE_LEAD = 2  # samples the load gain starts before the context crosses c0: the decision latency
SCHEDULE_CHANGE_WINDOW = 5  # samples: the span a load change is judged over (about half the plant's time constant)
# an alarm pointing the load's way waits this long for the context: the current sensor's lag
# (RC 0.13 s) and a load ramp's first samples inside the nominal band (S1's false alarms at load
# onsets were decided 2-4 samples too early)
CONFIRM_LEAD = 6
WINDOW = 2  # samples a context-free plant loop may judge at once (calibrate tries it: _try_window)
SATURATION_GUARD = 8  # samples after a saturated command under load whose alarms are dropped (the plant's settling)
# ... and a command step of this share of its range in one sample (a setpoint step's kick) starts
# the guard too: B(c) scales the command, so a large one under load is where it is least true
GUARD_STEP_SHARE = 0.25
SCHEDULE_QUANTILE = 0.999  # the load gain runs where the context exceeds this quantile of the nominal context
# samples skipped at the start of each log while the filter converges: the built-in systems'
# steady filters bring their initial error to 1e-3 within 81 samples (the slowest eigenvalue of
# A - L C, 0.918 for the DC motor's current loop); a random-walk disturbance state never settles
# that way and is judged from here too
TRANSIENT = 100


DETECTION_WINDOW = 10  # an attack counts as detected when an alarm comes within this many samples


# a regime (detectors/regime.py): a place a signal sits in at least MIN_SHARE and at most
# MAX_SHARE of the nominal samples, adopted where its samples would alarm at the other samples'
# threshold and that threshold is at most 1/GAIN of the regime's own
REGIME_GAIN = 2.0
REGIME_MARGIN = 2.0  # a regime's threshold is at least this many times the largest power its samples show
REGIME_SETTLE = 0.01  # a regime holds until the filter's error on leaving it has decayed to this share
REGIME_MAX_HOLD = 50

ALS_ITERATIONS = 3  # multi-output loops: ALS restarted from its own estimate this many times


@dataclass
class Calibration:
    """What `idtool calibrate` found: one detector per loop with the report of how it was chosen,
    at false-alarm target `pfa`; `to_json_bytes` is calibration.json.
    """

    system: SystemDescription
    pfa: float
    detectors: dict[str, Detector]
    reports: dict[str, dict]
    sources: dict[str, Any] = field(default_factory=dict)
    impact: dict | None = None  # calibrate.impact.comparison, where the bounds were computed
    timing: TimingCalibration | None = None  # the timing residuals (calibrate.timing), where frames were had
    ranges: IdsRanges | None = None  # what the IDS's limits are sized on (codegen.ranges)

    def to_json(self) -> dict[str, Any]:
        """calibration.json as a dict: each detector (detector_json) with its evidence, the context indicator and the sources."""
        out = {"idtool_version": __version__, "system": self.system.name, "pfa": self.pfa, "detectors": {}}
        for name, d in self.detectors.items():
            rep = self.reports[name]
            out["detectors"][name] = {
                **detector_json(d),
                "achieved_pfa": rep["threshold"]["achieved_pfa"],
                "pfa_upper_95": rep["threshold"]["pfa_upper_95"],
                "samples_used": rep["threshold"]["samples_used"],
                "report": rep,
            }
        ctx = context_loop(self.system)
        if self.system.roles.context:
            out["context_indicator"] = {
                "signal": self.system.roles.context[0], "model_loop": ctx,
                "form": (f"c = {self.system.roles.context[0]} - the open-loop simulation of detector {ctx!r}'s "
                         "model (A, B, C, D, output_offset, without its disturbance state) from its input")
                if ctx else "c = the context signal itself"}
        if self.impact is not None:
            out["impact"] = self.impact
        if self.timing is not None:
            out["timing"] = self.timing.to_json()
        if self.ranges is not None:
            out["ids_ranges"] = self.ranges.to_json()
        out["source"] = self.sources
        return out

    def to_json_bytes(self) -> bytes:
        """calibration.json's bytes (stable formatting: byte-identical for the same inputs)."""
        return artifact_bytes(self.to_json())


def _powers(det: Detector, data: LoopData) -> tuple[np.ndarray, np.ndarray | None]:
    zs, cs = [], []
    for u, y, c, lost in data.runs():
        zs.append(det.residual_power(u, y, c, lost)[TRANSIENT:])
        cs.append(None if c is None else c[TRANSIENT:])
    return np.concatenate(zs), (None if any(c is None for c in cs) else np.concatenate(cs))


def _consistency(det: Detector, data: LoopData) -> dict:
    """Mean NIS inside its chi-square interval, and Ljung-Box whiteness of the innovations."""
    rs = []
    for u, y, c, lost in data.runs():
        r = det.residuals(u, y, c, lost)[TRANSIENT:]
        rs.append(r if lost is None else r[~lost[TRANSIENT:]])  # a coasting loop's samples are no innovations
    r = np.vstack(rs)
    if det.replica is not None:  # saturated commands carry no innovation (their residual is exactly 0)
        r = r[r[:, 0] != 0.0]
    z = det.filt.power(r)
    n, dof = len(z), det.filt.dof
    lo, hi = stats.chi2.ppf([0.005, 0.995], n * dof) / n
    # whiteness per channel of the whitened innovations (Sigma^-1/2 r); with several outputs the
    # worst channel's p-value, Bonferroni-corrected
    white = r if dof == 1 else r @ np.linalg.inv(np.linalg.cholesky(det.filt.Sigma)).T
    h = 20
    best = None
    for j in range(white.shape[1]):
        x = white[:, j] - white[:, j].mean()
        rho = np.array([x[k:] @ x[:-k] for k in range(1, h + 1)]) / (x @ x)
        q = n * (n + 2) * float(np.sum(rho ** 2 / (n - np.arange(1, h + 1))))
        if best is None or q > best[0]:
            best = (q, rho)
    q_lb, rho = best
    p_lb = min(1.0, float(stats.chi2.sf(q_lb, h)) * white.shape[1])
    return {"mean_nis": float(z.mean()), "nis_interval_99": [float(lo), float(hi)],
            "nis_consistent": bool(lo <= z.mean() <= hi), "ljung_box_q": q_lb, "ljung_box_p": p_lb,
            "white": p_lb > 0.01, "lag1_correlation": float(rho[0]),
            "accepted": bool(lo <= z.mean() <= hi and p_lb > 0.01),
            "verdict": ("consistent: mean NIS inside its 99 % chi-square interval and white innovations"
                        if lo <= z.mean() <= hi and p_lb > 0.01 else
                        "not consistent: " + "; ".join(
                            ([f"mean NIS {z.mean():.3f} outside [{lo:.3f}, {hi:.3f}]"] if not lo <= z.mean() <= hi else [])
                            + ([f"innovations not white (Ljung-Box p = {p_lb:.2g}, lag-1 correlation {rho[0]:.2f}"
                                + (": a quantized count difference (encoder) looks like this" if -0.7 < rho[0] < -0.35 else "")
                                + ")"] if p_lb <= 0.01 else [])))}


CHOOSE_BY = ("alarms", "impact")  # how a loop's option is chosen: _choose's order, or the stealthy bound first
ESTIMATIONS = ("fixed", "adaptive", "additive", "disturbance", "scheduled", "adaptive-scheduled")
THRESHOLDS = ("fixed", "adaptive")


@dataclass(frozen=True)
class CalibrateOptions:
    """What calibrate is asked for beyond the system, its model and its logs: keyword-built, as
    `idtool calibrate`'s options are (its impact horizon defaults to IMPACT_HORIZON; here none)."""

    pfa: float  # the per-sample false-alarm probability every threshold is set for
    seed: int = 0
    attack_check: bool = True  # score each option on simulated attacks (a system with a testbed)
    choices: dict[str, tuple[str, str]] | None = None  # loop: the (estimation, threshold) forced on it
    channel: str | None = None  # the system's bus in CAN logs of several channels (recorded with each log)
    # s: each option's stealthy bound over it, and the comparison of the paper's detectors with the
    # chosen ones (calibrate.impact); None or 0: not computed
    impact_horizon: float | None = None
    choose_by: str = "alarms"  # "impact": the bound decides among the options that meet the target
    require_consistent: bool = False  # refuse a loop whose tuning is not accepted (before the bounds)


def calibrate(system: SystemDescription, model_path: str | Path, nominal_paths: list[str | Path],
              load_paths: list[str | Path], options: CalibrateOptions, progress=None) -> Calibration:
    """One detector per loop, each option scored and the default chosen (module doc), by
    `options`; `progress(done, total)` counts the simulated attack checks and the loops calibrated.

    Raises
    ------
    NumericalError
        With `require_consistent`, when a loop's tuning is not accepted; or when the calibration
        fails its own check."""
    pfa, seed, choices, channel = options.pfa, options.seed, options.choices, options.channel
    impact_horizon, choose_by = options.impact_horizon, options.choose_by
    attack_check, require_consistent = options.attack_check, options.require_consistent
    if choose_by not in CHOOSE_BY:
        raise InputError("--choose-by", f"must be one of {', '.join(CHOOSE_BY)}, got {choose_by!r}")
    if choose_by == "impact" and not impact_horizon:
        raise InputError("--choose-by", "impact needs the stealthy bounds: give an impact horizon above 0")
    if not 0.0 < pfa < 1.0:
        raise InputError("--pfa", f"must lie strictly between 0 and 1, got {pfa:g}")
    model_data = load_model(model_path, system)
    if not nominal_paths:
        raise InputError(None, "no nominal log given")
    nominal = [read_log(p, system, require=[], channel=channel) for p in nominal_paths]
    loaded = [read_log(p, system, require=[], channel=channel) for p in load_paths]
    rng = np.random.default_rng(seed)
    context = system.roles.context[0] if system.roles.context else None
    tick = progress or (lambda done, total: None)
    total = len(system.loops) + 1
    attack_logs = simulated.attack_logs(system, seed) if attack_check and system.simulator else {}
    tick(1, total)
    trials: dict[str, list[SampledLog]] = {}

    def window_trial() -> dict[str, list[SampledLog]]:  # simulated once, where a loop tries a window
        if not trials:
            trials.update(simulated.window_trial_logs(system, seed))
        return trials

    detectors, reports, scored = {}, {}, {}  # per loop: the detector, its report, its options and scores

    def calibrate_loop(name: str, forced: tuple[str, str] | None) -> None:
        loop = system.loops[name]
        model = StateSpaceModel.from_json(model_data["models"][name])
        amap = model_data.get("adaptive", {}).get(name)
        limits = _identified_command_limits(model_data, name) if loop.kind == "controller" else None
        detectors[name], reports[name], scored[name] = _calibrate_loop(
            system, name, loop.kind, model, amap, limits, context, nominal, loaded, attack_logs, pfa, rng, model_data,
            forced, _input_limits(model_data, model) if loop.kind == "plant" else None, window_trial)

    for name in system.loops:
        calibrate_loop(name, (choices or {}).get(name))
        tick(1 + len(detectors), total)
    rejected = [name for name, rep in reports.items() if not rep["consistency"]["accepted"]]
    if require_consistent and rejected:
        verdict = reports[rejected[0]]["consistency"]["verdict"]
        raise NumericalError(nominal_paths[0], f"loop {rejected[0]!r}: no tuning accepted ({verdict})"
                                               + (f"; also {', '.join(rejected[1:])}" if rejected[1:] else ""))
    comparison = None
    if impact_horizon:
        samples = max(1, int(round(impact_horizon / system.sample_time)))
        worst = largest_context(system, model_data, loaded)
        impact.option_bounds(system, detectors, scored, samples, worst)
        if choose_by == "impact":
            for name in [n for n in system.loops if n not in (choices or {}) and len(scored[n]) > 1]:
                best = impact.impact_choice(scored[name], pfa, detectors[name])
                if best is None or best[0] is detectors[name]:
                    continue
                bounds = {(o["estimation"], o["threshold"]): o["stealthy_bound"] for _, o in scored[name]}
                calibrate_loop(name, (best[1]["estimation"], best[1]["threshold"]))
                for _, score in scored[name]:  # the same options again: their bounds stand
                    score["stealthy_bound"] = bounds[score["estimation"], score["threshold"]]
                reports[name]["chosen"]["why"] = (
                    f"{best[1]['estimation']} estimation + {best[1]['threshold']} threshold has the smallest stealthy "
                    "bound among the options that detect S2 and S3 with no more false alarms under load than P "
                    f"(--choose-by impact)")
        comparison = impact.comparison(system, detectors, scored, pfa, samples, worst)
    on_channel = {"channel": channel} if channel is not None else {}
    sources = {"model_sha256": sha256_of(model_path),
               "nominal": [{"path": display_path(p), "sha256": sha256_of(p)} | on_channel for p in nominal_paths],
               "load": [{"path": display_path(p), "sha256": sha256_of(p)} | on_channel for p in load_paths],
               "seed": seed}
    timing = None
    if system.dbc_path is not None:
        timing = calibrate_timing(monitored_messages(system),
                                  frame_logs(list(nominal_paths) + list(load_paths), system, channel, seed), pfa,
                                  system.platform.bus_bitrate, int(round(system.sample_time * 1e6)))
    result = Calibration(system, pfa, detectors, reports, sources, comparison, timing)
    result.ranges = measure_ranges(system, model_data, detectors, result.to_json(), nominal + loaded)
    try:  # what the next stages will check on read: a calibration they would refuse is a failure here
        check_calibration("calibration", json.loads(result.to_json_bytes()), system, model_data)
    except InputError as exc:
        raise NumericalError(nominal_paths[0], f"the calibration made from these logs fails its own check "
                                               f"({exc.place or ''}: {exc.problem}): the residuals' tail is "
                                               "heavier than any detector can be set for") from None
    return result


def _identified_command_limits(model_data: dict, loop: str) -> tuple[float, float] | None:
    """A controller loop's command limits, as identify found them."""
    limits = model_data["validation"][loop].get("command_limits")
    return tuple(limits) if limits else None


def _input_limits(model_data: dict, model: StateSpaceModel) -> tuple[float, float] | None:
    """The limits of a plant's input: those of the controller loop whose command it is."""
    for loop, spec in model_data["models"].items():
        if spec.get("outputs") == model.inputs[:1] and loop in model_data.get("validation", {}):
            return _identified_command_limits(model_data, loop)
    return None


def command_lsb(system: SystemDescription, model: StateSpaceModel) -> float:
    """The step a controller's command is rounded to: its CAN signal's scale (1 without a DBC)."""
    sig = system.signals[model.outputs[0]]
    if system.dbc_path is not None and sig.can_id is not None:
        return float(system.load_dbc().get_message_by_frame_id(sig.can_id).get_signal_by_name(sig.dbc_signal).scale)
    return 1.0


def _rounding_deadband(det: Detector, system: SystemDescription, data_nom: LoopData,
                       data_load: LoopData | None) -> dict:
    """Sets a controller replica's rounding deadband (one LSB of its command) and reports what it
    removes on the logs: the command is rounded, so the residual's error is bounded, not Gaussian
    (a step after a long steady command meets the absorbed rounding and its own at once)."""
    lsb = command_lsb(system, det.model)

    def largest() -> dict[str, float]:
        logs = {"nominal": data_nom, "load": data_load}
        return {label: float(max(det.residual_power(u, y, c, lost)[TRANSIENT:].max() for u, y, c, lost in d.runs()))
                for label, d in logs.items() if d is not None}

    before = largest()
    det.replica = replace(det.replica, rounding_deadband=lsb)
    after = largest()
    return {"deadband": lsb, "largest_power_without": before, "largest_power_with": after,
            "why": "the command is rounded to its LSB: the replica's residual carries the sample's rounding and the "
                   "one its state absorbed while the command stood still (half an LSB each), a bounded error the "
                   "chi-square test would take for Gaussian; the power judged is that of what lies beyond one LSB, "
                   "so the threshold's P is an upper bound"}


def _noise(name: str, kind: str, model: StateSpaceModel, data: LoopData, system: SystemDescription,
           probe: "Detector") -> tuple[np.ndarray, np.ndarray, dict]:
    """Q, R by ALS (cross-checked by innovation MLE), physical priors where they are exact."""
    A, B, C, D = probe.matrices()
    u = [probe.filter_input(u, c) for u, c in zip(data.u, data.c)]
    y = list(data.y)
    fixed_R = None
    prior = None
    if kind == "controller":
        lsb = command_lsb(system, model)
        fixed_R = np.atleast_2d(lsb ** 2 / 12.0)
        prior = f"R = LSB^2 / 12 = {fixed_R[0, 0]:.4g}: the command is rounded to an integer; the controller is " \
                "software, so Q is whatever the data show (expected near zero)"
    # a multi-output plant's disturbances (side wind: a force and a moment) need not enter where
    # its input does, and its identified coordinates are arbitrary: any symmetric Q >= 0
    shape = "diagonal" if kind == "controller" else ("input" if len(model.outputs) == 1 else "full")
    basis = None
    if probe.estimation == "disturbance":
        n = model.A.shape[0]
        first = np.zeros_like(A)
        first[:n, :n] = q_basis(model.A, model.B, "input")[0]
        walk = np.zeros_like(A)
        walk[n:, n:] = np.eye(A.shape[0] - n)
        basis = [first, walk]
    R_floor = None
    if kind != "controller":
        stacked = np.concatenate(y)
        stacked = stacked[:, None] if stacked.ndim == 1 else stacked
        steps = [quantization_step(stacked[:, j]) for j in range(stacked.shape[1])]
        if any(step is not None for step in steps):
            R_floor = np.diag([(step or 0.0) ** 2 / 12.0 for step in steps])
            prior = "; ".join(f"{out} lies on a grid of {step:g} (a counting sensor): R >= step^2 / 12 = "
                              f"{step ** 2 / 12.0:.4g}" for out, step in zip(model.outputs, steps) if step is not None)
    est = als(A, B, C, D, u, y, model.output_offset, shape=shape, fixed_R=fixed_R, basis=basis, R_floor=R_floor)
    if len(model.outputs) > 1:
        # ALS is exact for any stabilizing initial gain, but its variance is not: from the unit
        # start (R = I whatever the units) the estimate is poor. Iterate from the last estimate.
        for _ in range(ALS_ITERATIONS):
            est = als(A, B, C, D, u, y, model.output_offset, shape=shape, fixed_R=fixed_R, basis=basis,
                      R_floor=R_floor, start=(est.Q + 1e-12 * np.eye(A.shape[0]), est.R))
        est.notes.append(f"ALS iterated {ALS_ITERATIONS} times from its own estimate (several outputs)")
    Q, R = est.Q, est.R
    if kind == "controller":
        # Software: no process noise but what the linear law cannot express. ALS sees the
        # saturation episodes as noise, so its value is reported, not used; Q is instead the
        # innovation-ML value for the saturation-aware residual generator the IDS runs (it
        # absorbs the small errors of the identified gains, which an integrator accumulates).
        limits = probe.replica.command_limits if probe.replica else None
        q_ml, r_ml = _controller_noise(A, B, C, D, fixed_R, u, y, limits, data.lost)
        est.notes.append(f"ALS gives Q = {float(Q[0, 0]):.3g}, inflated by saturation episodes; the "
                         f"saturation-aware innovation ML gives Q = {q_ml:.3g}, R = {r_ml:.4g} (rounding prior "
                         f"{fixed_R[0, 0]:.4g}), used")
        Q, R = q_ml * np.eye(A.shape[0]), np.atleast_2d(r_ml)
        fixed_R = R
    q_shape = Q / max(float(np.trace(Q)), 1e-300) if float(np.trace(Q)) > 0 else (
        q_basis(A, B, shape)[0] if shape == "input" else np.eye(A.shape[0]))
    q_scalar = float(np.trace(Q) / max(np.trace(q_shape), 1e-300))
    r_shape = np.diag(np.diag(R)) / float(np.trace(R)) * R.shape[0] if float(np.trace(R)) > 0 else None
    mle = innovation_mle(A, B, C, D, np.concatenate(u), np.concatenate(y), model.output_offset, q_shape,
                         (q_scalar, float(np.trace(R)) / R.shape[0]), fixed_R, R_shape=r_shape)
    report = {"method": "autocovariance least squares (cvxpy, Q and R >= 0), cross-checked by innovation ML",
              "Q_shape": shape, "Q": Q, "R": R, "identifiable": est.identifiable, "notes": est.notes,
              "mle": {"Q": mle.Q, "R": mle.R}, "paper_hand_set": PAPER_HAND_SET.get(system.name, {}).get(name), "prior": prior}
    return Q, R, report


def _controller_noise(A, B, C, D, R_prior, e_segments, u_segments, limits, lost_segments=None) -> tuple[float, float]:
    """Innovation ML of scalar (Q, R) for the saturation-aware controller residuals.

    R starts at the rounding prior LSB^2 / 12, which is exact only when the unrounded command's
    fraction is uniform; a controller fed quantized measurements rounds a lattice of values, so
    the data decide. Samples where the replica coasts (lost_segments) are left out, as the ECU leaves them."""
    lost_segments = lost_segments or [None] * len(e_segments)

    def cost(log_qr):
        f = steady_state(A, B, C, D, np.exp(log_qr[0]) * np.eye(A.shape[0]), [[np.exp(log_qr[1])]])
        total = 0.0
        for e, u, lost in zip(e_segments, u_segments, lost_segments):
            res = saturating_residuals(f, e, u, limits or (-np.inf, np.inf), lost)[TRANSIENT:, 0]
            res = res[res != 0.0]
            total += float(np.sum(res ** 2)) / float(f.Sigma[0, 0]) + len(res) * np.log(float(f.Sigma[0, 0]))
        return 0.5 * total

    r0 = float(np.atleast_2d(R_prior)[0, 0])
    best = minimize(cost, [np.log(1e-3 * r0), np.log(r0)], method="Nelder-Mead",
                    options={"xatol": 1e-3, "fatol": 1e-3, "maxiter": 200})
    return float(np.exp(best.x[0])), float(np.exp(best.x[1]))


def _calibrate_loop(system, name, kind, model, amap, limits, context, nominal, loaded, attack_logs, pfa, rng,
                    model_data, forced: tuple[str, str] | None = None, input_limits=None, window_trial=None):
    """Evaluate every detector option of this loop and keep the default (see module doc).

    Every threshold is calibrated on the nominal logs, so that P holds there. Q and R come from
    the nominal logs for the options whose model is the nominal one (fixed B: the paper's
    context-blind baseline, adaptive thresholding, whose slope the load logs give, and the
    scheduled gains, whose load gain they give); the options that change the model itself
    (adaptive, additive, disturbance) take Q and R from nominal and load logs together: both are
    normal operation, and the load logs are where the context matters."""
    data_nom = loop_data_of(system, model, nominal, model_data)
    data_load = loop_data_of(system, model, loaded, model_data) if loaded else None
    options = [("fixed", "fixed")]
    if kind != "controller" and data_load is not None:
        if kind == "plant" and amap is not None and context:
            options += [("adaptive", "fixed"), ("additive", "fixed")]
        options.append(("disturbance", "fixed"))
        if context:
            options += [("fixed", "adaptive"), ("disturbance", "adaptive")]
            if kind == "plant":  # (a context loop's context indicator is its own residual: no schedule)
                options.append(("scheduled", "fixed"))
                if amap is not None:
                    options.append(("adaptive-scheduled", "fixed"))
    if forced is not None and forced not in options:
        available = ", ".join(f"{e}/{t}" for e, t in options)
        raise InputError("--choose", f"loop {name!r} cannot use {forced[0]}/{forced[1]} with these models and "
                                     f"logs (available: {available})")
    attack_data = {scen: (loop_data_of(system, model, [log], model_data), log.samples["true_attack"].to_numpy() == 1)
                   for scen, log in attack_logs.items() if scen != "S2_small"}
    evaluated, unavailable = [], []
    for estimation, threshold_kind in options:
        scheduled = estimation.endswith("scheduled")
        aware = estimation not in ("fixed", "scheduled", "adaptive-scheduled")
        tuning = _merge(data_nom, data_load) if aware else data_nom
        probe = Detector(name, model, None, estimation, amap, Threshold(), context=context,
                         replica=Replica(limits) if limits else None)
        Q, R, noise_report = _noise(name, kind, model, tuning, system, probe)
        det, consistency = _accepted_tuning(name, model, probe, Q, R, noise_report, data_nom, estimation, amap,
                                            context, limits)
        det.set_start([data_nom] + ([data_load] if data_load is not None else []))  # before its thresholds
        filt = det.filt
        z_nom, c_nom = _powers(det, data_nom)
        base = fixed_threshold(z_nom, filt.dof, pfa, rng)  # P holds on nominal data
        det.threshold, threshold_report = Threshold("fixed", base.threshold), base.report
        if scheduled:  # the threshold again, on the nominal logs as the scheduled detector runs them
            det.schedule = replace(det.schedule, input_limits=input_limits)
            try:
                noise_report["schedule"] = _schedule(det, data_nom, data_load, pfa)
            except NumericalError as exc:  # an option the logs cannot tune: the others are scored
                unavailable.append({"estimation": estimation, "threshold": threshold_kind, "unavailable": exc.problem})
                continue
            z_nom, c_nom = _powers(det, data_nom)
            base = fixed_threshold(z_nom, filt.dof, pfa, rng)
            det.threshold, threshold_report = Threshold("fixed", base.threshold), base.report
        if threshold_kind == "adaptive":
            z_load, c_load = _powers(det, data_load)
            a, b, lp = adaptive_threshold(z_load, c_load, c_nom, pfa, base.threshold, z_nominal=z_nom)
            det.threshold = Threshold("adaptive", b, a, lp["nominal_context_edge"])
            threshold_report = dict(base.report, adaptive={"a": a, "b": b, "context": context, **lp})
        score = {"estimation": estimation, "threshold": threshold_kind, "g": det.threshold.g, "g_slope": det.threshold.a,
                 "noise_tuned_on": "nominal and load logs" if aware else (
                     "nominal logs; the load gain on the load logs" if scheduled else "nominal logs")}
        score.update(_alarm_score(det, data_load, attack_data))
        score["consistent"] = consistency["accepted"]
        score["mean_nis"] = consistency["mean_nis"]
        evaluated.append((det, {"noise": noise_report, "threshold": threshold_report, "consistency": consistency},
                          score))
    chosen, why = _choose(evaluated)
    why += "".join(f"; {u['estimation']} estimation + {u['threshold']} threshold: unavailable ({u['unavailable']})"
                   for u in unavailable)
    if forced is not None:
        chosen = next(e for e in evaluated if (e[2]["estimation"], e[2]["threshold"]) == forced)
        why = f"{forced[0]} estimation + {forced[1]} threshold chosen by the user (--choose); the scored default: {why}"
    det, parts, _ = chosen
    if kind == "plant" and det.estimation in ("adaptive", "additive", "disturbance"):
        base = evaluated[0][0].filt  # options[0] is fixed B + fixed threshold, tuned on nominal logs
        det.nominal_tuning = (base.Q, base.R)
    deadband = _rounding_deadband(det, system, data_nom, data_load) if det.replica is not None else None
    window = None
    if (kind == "plant" and det.signal_model == "fixed" and det.threshold.kind == "fixed" and det.load_filt is None
            and attack_data and window_trial is not None):
        window = _try_window(det, parts, data_nom, data_load, window_trial(), system, model_data, pfa, rng)
    regime = None
    if kind == "plant" and det.load_filt is None and det.threshold.kind == "fixed":
        regime = _find_regime(det, parts, data_nom, system, pfa, rng)
    report = {**parts, "options": [s for _, _, s in evaluated] + unavailable,
              **({"regime": regime} if regime else {}),
              "chosen": {"estimation": det.estimation, "threshold": det.threshold.kind, "why": why},
              **({"window": window} if window else {}),
              **({"rounding_deadband": deadband} if deadband else {}),
              "cusum": _cusum_report(det, data_nom, data_load, pfa, rng, system, model_data, attack_logs)}
    return det, report, [(d, score) for d, _, score in evaluated]


def _regime_hold(det: Detector) -> int:
    """Samples the filter's error takes to decay to REGIME_SETTLE of itself (the spectral radius
    of its error dynamics A (I - K C)): how long a regime's transient outlives it."""
    f = det.filt
    rho = float(np.max(np.abs(np.linalg.eigvals(f.A @ (np.eye(f.A.shape[0]) - f.K @ f.C)))))
    if rho <= 0.0:
        return 1
    return int(min(REGIME_MAX_HOLD, max(1, np.ceil(np.log(REGIME_SETTLE) / np.log(min(rho, 0.999))))))


def _regime_candidates(det: Detector, data: LoopData) -> list[tuple[str, float | None, float | None]]:
    """(signal, low, high) of each place (regime.regime_places) a signal the loop reads as it is
    on the bus (its outputs, and its inputs unless it takes a tracking error) sits at, on the
    grid its values lie on (a DBC's scale, else the smallest step between them)."""
    names = list(det.model.outputs) + ([] if det.model.input_transform == "error" else list(det.model.inputs))
    out = []
    for name in names:
        probe = replace(det, regime=Regime(name, None, 0.0, 0, 1.0))
        v = np.concatenate([probe.regime_values(u, y) for u, y in zip(data.u, data.y)])
        v = v[np.isfinite(v)]
        if v.size:
            out += [(name, low, high) for low, high in regime_places(v, quantization_step(v))]
    return out


def _find_regime(det: Detector, parts: dict, data: LoopData, system: SystemDescription, pfa: float, rng) -> dict | None:
    """A regime where the loop's structured error is confined (detectors/regime.py), over every
    sample the IDS judges (its start included): among the candidates (_regime_candidates), the
    one whose other samples ask for the lowest threshold, adopted where its own samples reach
    above that threshold and it is at most 1/REGIME_GAIN of the regime's. The regime's threshold
    is what all samples ask for, and at least REGIME_MARGIN times its samples' largest power.
    Sets det.regime and det.threshold (the other samples'), and parts["threshold"]; returns the
    evidence, the candidates tried included (None: no candidate)."""
    candidates = _regime_candidates(det, data)
    if not candidates:
        return None
    hold = _regime_hold(det)
    dof = det.statistic_dof
    chi2 = gaussian_threshold(pfa, dof)
    # every sample the IDS judges, its start included (the filter's time-varying start makes its
    # statistic chi-square from the first sample): a motor leaving standstill at boot is a regime too
    z = np.concatenate([det.residual_power(u, y, c, lost) for u, y, c, lost in data.runs()])
    g_all = det.threshold.g
    try:
        g_all = max(g_all, fixed_threshold(z, dof, pfa, rng).threshold)
    except NumericalError:
        pass
    tried, best = [], None
    for name, low, high in candidates:
        probe = replace(det, regime=Regime(name, low, high, hold, g_all))
        inside = np.concatenate([probe.regime_mask(u, y, lost) for u, y, c, lost in data.runs()])
        entry = {"signal": name, "low": low, "high": high, "share": float(inside.mean()),
                 "samples": int(inside.sum()), "max_power_inside": float(z[inside].max()) if inside.any() else 0.0}
        if entry["share"] > REGIME_MAX_SHARE:
            entry["unavailable"] = f"with its hold it covers {entry['share']:.0%} of the samples: not a regime"
            tried.append(entry)
            continue
        try:
            fit = fixed_threshold(z[~inside], dof, pfa, rng)
        except NumericalError as exc:
            entry["unavailable"] = exc.problem
            tried.append(entry)
            continue
        # inside: what every sample asks for, and never less than REGIME_MARGIN times the largest
        # power the regime's samples show (too few of them, as a rule, for a tail fit of their own)
        g_inside = max(g_all, REGIME_MARGIN * entry["max_power_inside"])
        entry.update(g_outside=fit.threshold, g_inside=g_inside)
        tried.append(entry)
        if g_inside > MAX_THRESHOLD_FACTOR * chi2:  # no threshold the IDS may hold covers it
            entry["unavailable"] = (f"its samples need a threshold of {g_inside:.4g}, beyond {MAX_THRESHOLD_FACTOR:g} x "
                                    "the Gaussian one: no regime hides them")
            continue
        if entry["max_power_inside"] > fit.threshold and fit.threshold * REGIME_GAIN <= g_inside and (
                best is None or fit.threshold < best[1].threshold):
            best = (replace(probe.regime, g=g_inside), fit, entry)
    evidence = {"hold": hold, "hold_why": f"the filter's error decays to {REGIME_SETTLE:g} of itself in {hold} samples",
                "chi2_isf": chi2, "g_all_samples": g_all, "candidates": tried}
    if best is None:
        return evidence | {"adopted": False,
                           "why": "no signal at its floor, its ceiling or a value it sits at holds residuals the other "
                                  f"samples' threshold would alarm on, with that threshold {REGIME_GAIN:g} times lower"}
    regime, fit, entry = best
    g_in, g_out = regime.g, fit.threshold
    basis = ("the threshold every nominal sample asks for" if g_in == g_all else
             f"{REGIME_MARGIN:g} times the largest power of its {entry['samples']} samples (too few for a tail fit: "
             "its false-alarm rate there is not confirmed)")
    summary = {"share": entry["share"], "samples": entry["samples"], "g_outside": g_out, "g_inside_basis": basis,
               "ratio_inside": g_in / chi2, "ratio_outside": g_out / chi2}
    det.regime = replace(regime, evidence=summary)
    det.threshold = Threshold("fixed", g_out)
    parts["threshold"] = fit.report
    unit = system.signals[regime.signal].unit if regime.signal in system.signals else ""
    return evidence | {"adopted": True, **entry, **summary,
                       "rule": f"{regime.text(unit)}: threshold {g_in:.4g} ({g_in / chi2:.3g} x the Gaussian "
                               f"{chi2:.4g}); elsewhere {g_out:.4g} ({g_out / chi2:.3g} x)",
                       "why": (f"{entry['share']:.1%} of the nominal samples (largest power {entry['max_power_inside']:.4g}) "
                               f"would set the threshold of all; the others ask for {g_out:.4g}, {g_in / g_out:.3g} times "
                               f"lower. Inside, the threshold is {basis}. An attacker who can hold {regime.signal} "
                               f"there is judged against {g_in:.4g}")}


def _alarm_score(det: Detector, data_load: LoopData | None, attack_data: dict) -> dict:
    """False alarms on the load logs; detection rate, delay and false alarms on each simulated attack."""
    score = {}
    if data_load is not None:
        alarms = sum(int(det.alarms(u, y, c, lost)[TRANSIENT:].sum()) for u, y, c, lost in data_load.runs())
        n = sum(len(u) - TRANSIENT for u in data_load.u)
        score.update({"false_alarms_under_load": alarms, "load_samples": n,
                      "load_false_alarm_rate": alarms / n, "load_fa_upper_95": clopper_pearson_upper(alarms, n)})
    for scen, (d, attacked) in attack_data.items():
        flags = det.alarms(d.u[0], d.y[0], d.c[0])
        first = int(np.argmax(attacked))
        hits = np.flatnonzero(flags[first:])
        score[f"{scen}_detection_rate"] = float(flags[attacked].mean()) if attacked.any() else None
        score[f"{scen}_delay_samples"] = int(hits[0]) if hits.size else None
        score[f"{scen}_detected"] = bool(hits.size and hits[0] <= DETECTION_WINDOW)
        score[f"{scen}_false_alarms_outside_attack"] = int(flags[TRANSIENT:][~attacked[TRANSIENT:]].sum())
    return score


def _trial_delays(det: Detector, trial: dict[str, tuple[list, list, list, list[np.ndarray]]]) -> dict:
    """Per trial scenario: the delays (samples from the attack's first sample to the first alarm,
    DETECTION_WINDOW + 1 where none comes within DETECTION_WINDOW) and the alarms outside the attacks."""
    out = {}
    for scen, (us, ys, cs, attacked) in trial.items():
        delays, outside = [], 0
        for flags, att in zip(det.alarms_batch(us, ys, cs), attacked):
            first = int(np.argmax(att))
            hits = np.flatnonzero(flags[first:first + DETECTION_WINDOW + 1])
            delays.append(int(hits[0]) if hits.size else DETECTION_WINDOW + 1)
            outside += int(flags[TRANSIENT:first].sum())
        out[scen] = {"mean_delay": float(np.mean(delays)), "median_delay": float(np.median(delays)),
                     "false_alarms_before_attack": outside}
    return out


def _try_window(det: Detector, parts: dict, data_nom: LoopData, data_load: LoopData | None,
                trial_logs: dict[str, list[SampledLog]], system, model_data, pfa: float, rng) -> dict:
    """A context-free plant detector (fixed B, fixed threshold) judges WINDOW samples at once
    where that detects the trial attacks sooner on average at no more false alarms: the sum of
    WINDOW powers (chi-square, WINDOW x dof degrees of freedom) or, with one output, the matched
    window (the residuals weighted by the shape a step on the first input, the actuator's command,
    gives them: 1 degree of freedom, so evidence with that shape crosses a lower threshold). Each
    threshold comes again from the nominal logs. Sets det.window, det.window_weights and
    det.threshold, and parts["threshold"], for the candidate with the smallest mean delay, when
    that is smaller than one sample's."""
    trial = {}
    for scen, logs in trial_logs.items():
        d = loop_data_of(system, det.model, logs, model_data)
        trial[scen] = (d.u, d.y, d.c, [log.samples["true_attack"].to_numpy() == 1 for log in logs])
    candidates = {"window 1": det, f"sum of {WINDOW} powers": replace(det, window=WINDOW)}
    if det.filt.dof == 1:
        weights = tuple(float(w) for w in step_signature(det.filt, 0, WINDOW))
        candidates[f"matched window of {WINDOW}"] = replace(det, window=WINDOW, window_weights=weights)
    fitted, scores = {}, {}
    for label, cand in candidates.items():
        if cand is not det:
            fitted[label] = fixed_threshold(_powers(cand, data_nom)[0], cand.statistic_dof, pfa, rng)
            cand.threshold = replace(cand.threshold, g=fitted[label].threshold)
        per = _trial_delays(cand, trial)
        load = _alarm_score(cand, data_load, {}).get("false_alarms_under_load", 0)
        scores[label] = {"g": cand.threshold.g, "mean_delay": float(np.mean([v["mean_delay"] for v in per.values()])),
                         "false_alarms": load + sum(v["false_alarms_before_attack"] for v in per.values()),
                         "scenarios": per}
    one = scores["window 1"]
    qualified = [label for label in candidates if label != "window 1"
                 and scores[label]["mean_delay"] < one["mean_delay"] and scores[label]["false_alarms"] <= one["false_alarms"]]
    chosen = min(qualified, key=lambda label: scores[label]["mean_delay"]) if qualified else None
    if chosen:
        cand = candidates[chosen]
        det.window, det.window_weights, det.threshold = cand.window, cand.window_weights, cand.threshold
        parts["threshold"] = fitted[chosen].report
    runs = sum(len(v[3]) for v in trial.values())
    return {"window": WINDOW, "adopted": chosen is not None, "statistic": chosen or "window 1",
            **({"weights": list(det.window_weights)} if det.window_weights else {}),
            "trial": f"{runs} simulated runs of {', '.join(trial)} ({simulated.WINDOW_TRIAL_RUNS} each, magnitudes within "
                     "+-30 % of the default); false alarms: on the load logs and before each trial attack",
            "candidates": scores,
            "why": (f"the {chosen} has the smallest mean delay on the trial attacks "
                    f"({scores[chosen]['mean_delay']:.2f} samples against {one['mean_delay']:.2f} for one sample) "
                    "at no more false alarms" if chosen else
                    f"no statistic over {WINDOW} samples detects the trial attacks sooner at no more false alarms")}


def _load_rules(det: Detector, data_load: LoopData) -> float:
    """The direction and change rules of the load context at the detector's lead; returns the
    mean fixed-B residual over the load episodes. The way a load moves the output is their mean
    residual's sign, used only where every episode of the load logs obeys it."""
    level = np.sqrt(det.threshold.g * float(det.filt.Sigma[0, 0]))
    episodes = []
    for u, y, c in zip(data_load.u, data_load.y, data_load.c):
        r = det.fixed_b_residuals(u, y)[:, 0]
        context = det.load_context(c)
        edges = np.flatnonzero(np.diff(np.concatenate([[0], context.astype(int), [0]])))
        episodes += [r[a:b] for a, b in zip(edges[::2], edges[1::2]) if b - a >= det.schedule.hold]
    mean_load_residual = float(np.mean(np.concatenate(episodes))) if episodes else 0.0
    sign = int(np.sign(mean_load_residual)) if det.filt.dof == 1 else 0
    det.schedule = replace(det.schedule, load_sign=sign if sign and all(np.min(sign * r) >= -level for r in episodes) else 0)
    det.schedule = replace(det.schedule, change_window=0)
    if det.schedule.load_sign:  # the change rule too, only if it never ends a load episode of the load logs
        det.schedule = replace(det.schedule, change_window=SCHEDULE_CHANGE_WINDOW)
        for u, y, c in zip(data_load.u, data_load.y, data_load.c):
            if (det.load_context(c) & ~det.load_context(c, det.fixed_b_residuals(u, y)))[TRANSIENT:].any():
                det.schedule = replace(det.schedule, change_window=0)
    return mean_load_residual


def _schedule(det: Detector, data_nom: LoopData, data_load: LoopData, pfa: float) -> dict:
    """The load-context gain of a scheduled detector; sets det.load_filt and its schedule.

    Context: c0 is the nominal logs' 99.9 % context quantile; the load gain runs from
    SCHEDULE_LEAD samples before the context rises above c0 (a load shows in the speed a sample
    or two before the current sensor can tell it from noise: the detector decides that many
    samples late) to `hold` samples after it falls back (with both, about 6 % of the reference
    nominal log). Direction: where every load episode of the load logs moves the fixed-B
    residual one way, an episode is ended where it moves the other way (load_context).
    Gain: the nominal Q plus the smallest multiple of the identity (log-scale search) for which
    the load logs look nominal: where they resolve P, a rate at the threshold of at most P;
    otherwise their largest residual power within the 99 % bound of the largest of as many
    chi-square samples (a tail fit out to 1e-6 on a few load episodes is not to be trusted,
    and the bare threshold as the bound would fit the load logs exactly and nothing beyond)."""
    c_nom = np.concatenate([c[TRANSIENT:] for c in data_nom.c])
    c0 = float(np.quantile(c_nom, SCHEDULE_QUANTILE))
    if not any(np.count_nonzero(c > c0) >= SCHEDULE_MIN_SPAN for c in data_load.c):
        raise NumericalError(None, f"loop {det.name!r}: fewer than {SCHEDULE_MIN_SPAN} load samples beyond the nominal "
                                   f"context {c0:.4g} in a load log: the load gain cannot be tuned")
    A, B, C, D = det.matrices()
    det.schedule = replace(det.schedule, c0=c0)
    # hold the load gain until an error of the load-context state would have decayed to 1 %
    # under the model's own dynamics (its slowest pole)
    slowest = float(np.max(np.abs(np.linalg.eigvals(det.model.A))))
    if not 0 < slowest < 1:  # an integrating plant: the filter's error dynamics set the decay
        f = det.filt
        slowest = float(np.max(np.abs(np.linalg.eigvals(f.A - f.L @ f.C))))
    hold = int(np.ceil(np.log(0.01) / np.log(slowest))) if 0 < slowest < 1 else SCHEDULE_MIN_SPAN
    limits = det.schedule.input_limits
    det.schedule = replace(det.schedule, hold=hold, saturation_guard=SATURATION_GUARD if limits else 0,
                           guard_step=GUARD_STEP_SHARE * (limits[1] - limits[0]) if limits else 0.0)
    n_load = sum(len(u) - TRANSIENT for u in data_load.u)
    limit = gaussian_threshold(0.01 / n_load, det.filt.dof)
    shape = np.eye(A.shape[0]) / A.shape[0]
    resolved = n_load * pfa >= 10  # the load logs show P itself: their rate at the threshold is the test

    def too_loud(q: float) -> bool:
        """Sets the load filter for Q + q I / n; True when the load logs do not look nominal."""
        det.load_filt = steady_state(A, B, C, D, det.filt.Q + q * shape, det.filt.R)
        z = _powers(det, data_load)[0]
        return bool(np.mean(z > det.threshold.g) > pfa) if resolved else bool(np.max(z) > limit)

    scale = float(np.trace(np.atleast_2d(det.filt.R)))  # q searched over 1e-8 .. 1e4 times R
    lo, hi = np.log(1e-8 * scale), np.log(1e4 * scale)
    criterion = (f"a rate above {pfa:g} at the threshold" if resolved else
                 f"a residual power above {limit:.3g} (the largest of {n_load} chi-square samples, 99 %)")
    # the lead: SCHEDULE_LEAD, or as many more samples (short of CONFIRM_LEAD) as the load logs'
    # onsets need: a context sensor on another ECU's clock may tell a load a sample later
    for lead in range(SCHEDULE_LEAD, CONFIRM_LEAD):
        det.schedule = replace(det.schedule, lead=lead)
        mean_load_residual = _load_rules(det, data_load)
        confirming = det.schedule.load_sign and CONFIRM_LEAD > det.schedule.lead
        det.schedule = replace(det.schedule, confirm_lead=CONFIRM_LEAD if confirming else 0)
        if not too_loud(np.exp(hi)):
            break
    else:
        raise NumericalError(None, f"loop {det.name!r}: every load-context Q leaves the load logs with {criterion}, "
                                   f"with the load gain from {SCHEDULE_LEAD} to {CONFIRM_LEAD - 1} samples ahead of "
                                   "the context")
    for _ in range(20):
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if not too_loud(np.exp(mid)) else (mid, hi)
    too_loud(np.exp(hi))
    return {"c0": c0, "load_sign": det.schedule.load_sign, "change_window": det.schedule.change_window,
            "mean_nominal_residual_under_load": mean_load_residual,
            "lead_samples": det.schedule.lead, "hold_samples": det.schedule.hold,
            "confirm_lead_samples": det.schedule.confirm_lead, "saturation_guard_samples": det.schedule.saturation_guard,
            "guard_step": det.schedule.guard_step,
            "Q_load": det.load_filt.Q,
            "K_load": det.load_filt.K, "load_max_power": float(np.max(_powers(det, data_load)[0])),
            "criterion": f"the smallest q without {criterion} on the load logs",
            "form": "Q_load = Q + q I / n"}


def _cusum_report(det: Detector, data_nom: LoopData, data_load: LoopData | None, pfa: float, rng,
                  system=None, model_data=None, attack_logs=None) -> dict:
    """The optional CUSUM on this loop's normalized residual: tuning and what it does on the logs."""
    if det.filt.dof != 1:
        return {"note": "CUSUM is offered for single-output loops"}
    rep = cusum.tune(pfa, cusum.CUSUM_SHIFT, rng)
    sigma = float(np.sqrt(det.filt.Sigma[0, 0]))
    for label, data in (("nominal", data_nom), ("load", data_load)):
        if data is None:
            continue
        alarms = 0
        for u, y, c in zip(data.u, data.y, data.c):
            s = det.residuals(u, y, c)[TRANSIENT:, 0] / sigma
            alarms += int(cusum.run(s, rep["kappa"], rep["h"]).sum())
        rep[f"alarms_on_{label}_logs"] = alarms
    small = (attack_logs or {}).get("S2_small")
    if small is not None:
        d = loop_data_of(system, det.model, [small], model_data)
        attacked = small.samples["true_attack"].to_numpy() == 1
        first = int(np.argmax(attacked))
        s = det.residuals(d.u[0], d.y[0], d.c[0])[:, 0] / sigma
        hits_c = np.flatnonzero(cusum.run(s, rep["kappa"], rep["h"])[first:])
        hits_x = np.flatnonzero(det.alarms(d.u[0], d.y[0], d.c[0])[first:])
        rep["small_S2"] = {"bias": simulated.small_attack(system), "cusum_delay_samples": int(hits_c[0]) if hits_c.size else None,
                           "chi2_delay_samples": int(hits_x[0]) if hits_x.size else None}
    rep["note"] = ("stateful: alarms come in clusters; the MRL assumes white Gaussian innovations, so the counts "
                   "on the logs are what to trust where the innovations are not white")
    return rep


def _accepted_tuning(name, model, probe, Q, R, noise_report, nominal, estimation, amap, context,
                     limits) -> tuple[Detector, dict]:
    """Accept a tuning only when its innovations are consistent in nominal operation: ALS first,
    then the innovation-ML values; if neither is, keep the one whose mean NIS is nearest 1 and
    record that it was not accepted (the report and the command line say why)."""
    candidates = [("als", Q, R), ("innovation-ml", noise_report["mle"]["Q"], noise_report["mle"]["R"])]
    tried = []
    for label, q, r in candidates:
        try:
            filt = steady_state(*probe.matrices(), q, r)
        except Exception:  # an ML value can be degenerate for the augmented models
            continue
        det = Detector(name, model, filt, estimation, amap, Threshold(), context=context,
                       replica=Replica(limits) if limits else None)
        verdict = _consistency(det, nominal)
        tried.append((label, det, verdict))
        if verdict["accepted"]:
            break
    label, det, verdict = next(((name, d, v) for name, d, v in tried if v["accepted"]), None) or \
        min(tried, key=lambda t: abs(t[2]["mean_nis"] - 1.0))
    noise_report["used"] = label
    noise_report["accepted"] = verdict["accepted"]
    noise_report["tunings_tried"] = {name: v["verdict"] for name, _, v in tried}
    return det, verdict


def _merge(a: LoopData, b: LoopData | None) -> LoopData:
    return a if b is None else LoopData(a.u + b.u, a.y + b.y, a.c + b.c, a.lost + b.lost)


def _choose(evaluated):
    """Fewest false alarms under load among the options that detect S2 (and S3) within
    DETECTION_WINDOW samples; ties go to the higher per-sample detection rate, then to an
    accepted (consistent) tuning, then to the mean NIS nearest 1."""
    if len(evaluated) == 1:
        return evaluated[0], "the only option for this loop (no context dependence modelled)"

    def detects(s):
        return all(s.get(f"{k}_detected", True) for k in ("S2", "S3"))

    def label(s):
        return (f"{s['estimation']} estimation + {s['threshold']} threshold: {s.get('false_alarms_under_load', '-')} "
                f"false alarms under load, S2 {'detected' if s.get('S2_detected') else 'missed'}"
                f" (delay {s.get('S2_delay_samples')})")

    eligible = [e for e in evaluated if detects(e[2])] or evaluated
    chosen = min(eligible, key=lambda e: (e[2].get("load_false_alarm_rate", 0.0), -(e[2].get("S2_detection_rate") or 0.0),
                                          not e[2]["consistent"], abs(e[2]["mean_nis"] - 1.0)))
    s = chosen[2]
    clause = "among the options that detect S2 and S3" if any(detects(e[2]) for e in evaluated) else \
        "(no option detects S2 on this loop, which is expected where the attack does not reach it)"
    why = f"{s['estimation']} estimation + {s['threshold']} threshold has the fewest false alarms under load {clause}; " \
          + "; ".join(label(o) for _, _, o in evaluated)
    return chosen, why


