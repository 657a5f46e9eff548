"""`identify`: every loop of the system description, from logs, with a validation report.

Per loop the data are split into estimation (first 70 % of each log) and validation (the rest).
Plant and context loops: delay and orders are chosen on validation data by BIC over
instrumental-variable fits (fast, consistent), then the chosen structure is estimated by output
error. On closed-loop logs the plant input is correlated with the noise through the controller:
if any open-loop log is given it is used alone; otherwise the setpoint serves as the
instrument (method "iv-setpoint") and the report says so. Controller loops come from
closed-loop logs by least squares on the unsaturated samples. Plant loops get an adaptive map
B(context) where the logs contain load episodes.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy.signal import lfilter

from .. import __version__
from ..artifacts import artifact_bytes, display_path
from ..context import context_loop, either_way
from ..context import indicator as context_indicator
from ..errors import InputError, NumericalError
from ..logs import SampledLog, read_log
from ..schema import sha256_of
from ..system import Loop, SystemDescription
from . import checks
from .adaptive import AdaptiveMap, fit_adaptive_map
from .controller import identify_controller
from .lti import StateSpaceModel, observable_canonical
from .mode import loop_mode, segments, split_by_mode
from .polynomial import PolyModel, Structure, arx, chunk_steps, iv, output_error
from .quirks import screened
from .regime import outside_pieces, regime_to_exclude
from .subspace import PREDICTION_HORIZON, moesp, pbsid, predict_ahead

__all__ = ["HOLDOUT", "INTEGRATOR_TOLERANCE", "METHODS", "SELECTION_SAMPLES", "IdentifyOptions", "Identification",
           "LoopResult", "complex_json", "identify", "identify_logs"]

HOLDOUT = 0.3
INTEGRATOR_TOLERANCE = 0.01  # an integrating plant's identified poles may lie this far outside |z| = 1
SELECTION_SAMPLES = 40_000  # order selection looks at most at this many estimation samples
PLOT_SAMPLES = 20_000  # held-out samples `identify --plot` shows (and takes the residual correlations of)
METHODS = ("auto", "oe", "iv", "arx", "subspace")


@dataclass
class LoopResult:
    """One loop's identified model, the method that chose it and its report (fits, residual
    tests, verdict); `series` is the held-out data the report plots.
    """

    loop: Loop
    model: StateSpaceModel
    method: str
    report: dict[str, Any]
    series: tuple[np.ndarray, ...] | None = None  # held-out (t, y, simulated, residual, u), for plots


@dataclass
class Identification:
    """What `idtool identify` found: one model per loop, the adaptive maps, the warnings and the
    logs they came from; `to_json_bytes` is model.json.
    """

    system: SystemDescription
    Ts: float
    loops: dict[str, LoopResult]
    adaptive: dict[str, AdaptiveMap]
    warnings: list[str]
    sources: list[dict[str, str]]
    trends: dict[str, dict[str, float]] = field(default_factory=dict)  # per log: signal -> slope per s
    modes: dict[str, str] = field(default_factory=dict)  # per log: its loop mode and why (ident.mode), for the report

    def to_json(self) -> dict[str, Any]:
        """model.json as a dict: each loop's model and report, the adaptive maps and the sources."""
        models = {}
        for name, res in self.loops.items():
            entry = res.model.to_json()
            entry.update({"kind": res.loop.kind, "method": res.method,
                          "fit_percent": res.report.get("fit_percent")})
            models[name] = entry
        return {
            "idtool_version": __version__,
            "system": self.system.name,
            "Ts": self.Ts,
            "models": models,
            "adaptive": {name: amap.to_json() for name, amap in self.adaptive.items()},
            "validation": {name: res.report for name, res in self.loops.items()},
            "warnings": list(self.warnings),
            "detrended": self.trends,
            "source": {"files": self.sources,
                       "system_sha256": hashlib.sha256(self.system.path.read_bytes()).hexdigest()},
        }

    def to_json_bytes(self) -> bytes:
        """model.json's bytes (stable formatting: byte-identical for the same inputs)."""
        return artifact_bytes(self.to_json(), allow_nan=True)


@dataclass
class _Split:
    sources: list[str] = field(default_factory=list)
    est: list[tuple[np.ndarray, np.ndarray]] = field(default_factory=list)
    val: list[tuple[np.ndarray, np.ndarray]] = field(default_factory=list)
    val_truth: list[np.ndarray | None] = field(default_factory=list)
    est_instrument: list[np.ndarray] = field(default_factory=list)
    est_times: list[np.ndarray] = field(default_factory=list)
    val_times: list[np.ndarray] = field(default_factory=list)
    est_lost: list[np.ndarray] = field(default_factory=list)  # where a signal of lost_names was missing
    val_lost: list[np.ndarray] = field(default_factory=list)

    @property
    def n_est(self) -> int:
        return sum(len(u) for u, _ in self.est)


def _split(logs: list[SampledLog], u_of, y_name: str, instrument: str | None = None,
           lost_names: tuple[str, ...] = ()) -> _Split:
    out = _Split()
    for log in logs:
        table = log.samples
        n = len(table)
        cut = int(round(n * (1 - HOLDOUT)))
        u, y = u_of(table), table[y_name].to_numpy(float)
        out.sources.append(str(log.source))
        out.est.append((u[:cut], y[:cut]))
        out.val.append((u[cut:], y[cut:]))
        truth = f"true_{y_name}"
        out.val_truth.append(table[truth].to_numpy(float)[cut:] if truth in table else None)
        out.est_times.append(table["t"].to_numpy(float)[:cut])
        out.val_times.append(table["t"].to_numpy(float)[cut:])
        if instrument is not None:
            out.est_instrument.append(table[instrument].to_numpy(float)[:cut])
        lost = log.lost(lost_names)
        lost = np.zeros(n, bool) if lost is None else lost
        out.est_lost.append(lost[:cut])
        out.val_lost.append(lost[cut:])
    return out



@dataclass(frozen=True)
class IdentifyOptions:
    """What identify is asked for beyond the system and its logs: keyword-built, as `idtool
    identify`'s options are."""

    method: str = "auto"  # one of METHODS, for every loop that does not choose its own
    detrend: bool = False  # remove each log's linear drift from every signal first
    channel: str | None = None  # the system's bus in CAN logs of several channels
    modes: dict[str, str] | None = None  # {path: "open" or "closed"}: the user's word on a log's loop mode


def identify(system: SystemDescription, paths: list[str | Path], options: IdentifyOptions = IdentifyOptions(),
             progress=None) -> Identification:
    """Read the logs and identify every loop (see identify_logs) by `options`; sources carry each
    file's SHA-256. `progress(done, total)` counts logs read and loops identified."""
    method, detrend, channel, modes = options.method, options.detrend, options.channel, options.modes
    if not paths:
        raise InputError(None, "no log given")
    total = len(paths) + len(system.loops)
    tick = progress or (lambda done, total: None)
    logs = []
    for p in paths:
        logs.append(read_log(p, system, require=[], channel=channel))
        logs[-1].mode = (modes or {}).get(str(p))
        tick(len(logs), total)
    result = identify_logs(system, logs, method, detrend,
                           progress=lambda done, _: tick(len(paths) + done, total))
    result.sources = [{"path": display_path(p), "sha256": sha256_of(p), "loop_mode": result.modes.get(str(log.source))}
                      for p, log in zip(paths, logs)]  # with each log, how identify judged its loop mode
    return result


def identify_logs(system: SystemDescription, logs: list[SampledLog], method: str = "auto",
                  detrend: bool = False, progress=None) -> Identification:
    """Identify every loop of the system from already-read logs.

    Offsets are estimated with each model (output_offset, restored in model.json). With
    `detrend`, each log's linear drift is removed from every signal first (the mean stays, for
    the offset); the slopes are reported, not put in the model: a drift in time has no place in
    a time-invariant model."""
    if method not in METHODS:
        raise InputError("--method", f"unknown method {method!r} (one of {', '.join(METHODS)})")
    warnings: list[str] = []
    trends: dict[str, dict[str, float]] = {}
    screened_logs = []
    for log in logs:  # values no plant gives (out of range, spikes) left out of every fit, and said so
        log, quirks = screened(system, log)
        screened_logs.append(log)
        warnings += [q.line(log) for q in quirks]
    logs = screened_logs
    if detrend:
        logs, trends = _detrended(system, logs)
    parts = {id(log): segments(system, log) for log in logs}  # each log's loop mode, decided once
    modes = {str(log.source): "; ".join(f"samples {p.start}-{p.stop - 1}: {p.why}" if len(parts[id(log)]) > 1
                                        else p.why for p in parts[id(log)]) for log in logs}
    sources = [{"path": str(log.source), "sha256": None} for log in logs]
    logs = [piece for log in logs for piece in split_by_mode(system, log, parts[id(log)])]  # a stretch of one mode each
    results: dict[str, LoopResult] = {}
    polys: dict[str, PolyModel] = {}

    def fit(loop: Loop, logs: list[SampledLog]) -> tuple[LoopResult, PolyModel | None]:
        if loop.kind == "controller" and loop.tracking_error and len(loop.outputs) == 1 and method != "subspace":
            return _controller_loop(system, loop, logs), None
        if len(loop.inputs) > 1 or len(loop.outputs) > 1 or "subspace" in (method, loop.method):
            return _subspace_loop(system, loop, logs), None
        return _plant_loop(system, loop, logs, method, warnings)

    for name, loop in system.loops.items():
        results[name], poly = fit(loop, logs)
        regime = regime_to_exclude(loop, results[name].model, _logs_with(logs, set(loop.inputs) | set(loop.outputs)))
        if regime is not None:  # fitted again without it (ident/regime.py)
            refit = _without_regime(loop, logs, regime, results[name], fit, warnings)
            if refit is not None:
                results[name], poly = refit
        if poly is not None:
            polys[name] = poly
        if progress is not None:
            progress(len(results), len(system.loops))
    adaptive = {}
    for name, loop in system.loops.items():
        if loop.kind != "plant" or not system.roles.context or name not in polys:
            continue
        context = system.roles.context[0]
        ctx_loop = context_loop(system)
        ctx_model = results[ctx_loop].model if ctx_loop in results else None
        segs = []
        for log in _logs_with(logs, {loop.inputs[0], loop.outputs[0], context}):
            t = log.samples
            driver = system.roles.setpoint if _is_closed_loop(system, log) else loop.inputs[0]
            u = t[loop.inputs[0]].to_numpy(float)
            segs.append((u, t[loop.outputs[0]].to_numpy(float),
                         context_indicator(ctx_model, u, t[context].to_numpy(float), either_way(system)),
                         t[driver].to_numpy(float)))
        amap = fit_adaptive_map(polys[name], segs, context) if segs else None
        if amap is None:
            warnings.append(f"{name}: no load episodes in the logs ({context} hardly varies): adaptive map not fitted")
        else:
            adaptive[name] = amap
            if amap.slope >= 0:
                warnings.append(f"{name}: adaptive map slope d = {amap.d:.4g} is not negative: more {context} "
                                "should mean less output per input (load); check the load logs")
    return Identification(system, system.sample_time, results, adaptive, warnings, sources, trends, modes)


def _without_regime(loop: Loop, logs: list[SampledLog], regime: dict, first: LoopResult, fit,
                    warnings: list[str]) -> tuple[LoopResult, PolyModel | None] | None:
    """The loop fitted again on the stretches outside `regime` (ident/regime.py), its report
    saying so; None (and a warning) where those stretches cannot be fitted."""
    usable = _logs_with(logs, set(loop.inputs) | set(loop.outputs))
    pieces = outside_pieces(usable, regime)
    where = f"{regime['signal']} in [{regime['low']}, {regime['high']}] and {regime['hold']} samples after"
    try:
        result, poly = fit(loop, pieces) if pieces else (None, None)
    except (InputError, NumericalError) as exc:
        warnings.append(f"{loop.name}: its error is confined where {where}, but the samples outside it cannot be "
                        f"fitted alone ({exc.problem}): fitted on every sample")
        return None
    if result is None:
        return None
    fits = {"fit_percent_all_samples": first.report.get("fit_percent"), "fit_percent_outside": result.report.get("fit_percent")}
    result.report["regime_excluded"] = regime | fits | {
        "why": (f"the model fitted on every sample erred {regime['mse_inside'] / regime['mse_outside']:.3g} times more "
                f"(mean square) where {where} ({regime['share']:.1%} of the samples, {regime['share_of_error']:.0%} of "
                f"the error): fitted again on the {len(pieces)} stretches outside it; calibrate gives it a threshold "
                "of its own")}
    warnings.append(f"{loop.name}: identified without the samples where {where} ({regime['share']:.1%}), where the "
                    f"relation does not hold as elsewhere (error {regime['mse_inside'] / regime['mse_outside']:.3g} times "
                    "the others')")
    return result, poly


def _detrended(system: SystemDescription, logs: list[SampledLog]):
    out, trends = [], {}
    for log in logs:
        table = log.samples.copy()
        t = table["t"].to_numpy(float)
        centred = t - t.mean()
        slopes = {}
        for name in system.signals:
            if name in table:
                x = table[name].to_numpy(float)
                slope = float(centred @ (x - x.mean()) / (centred @ centred))
                table[name] = x - slope * centred
                slopes[name] = slope
        trends[str(log.source)] = slopes
        out.append(SampledLog(log.source, log.system, table, log.frames, log.t0))
    return out, trends


def _logs_with(logs: list[SampledLog], signals: set[str]) -> list[SampledLog]:
    return [log for log in logs if signals <= set(log.samples.columns)]


def _missing(loop: Loop, signals: set[str], logs: list[SampledLog]) -> InputError:
    given = ", ".join(str(log.source) for log in logs)
    return InputError(None, f"loop {loop.name!r} needs signals {', '.join(sorted(signals))} in one log; "
                            f"no log given has them all (given: {given})")


def _is_closed_loop(system: SystemDescription, log: SampledLog) -> bool:
    """Decided from the data (ident.mode): the command follows the controller's law."""
    return loop_mode(system, log).closed


def _candidates(loop: Loop) -> list[Structure]:
    if loop.structure:
        return [Structure(*loop.structure)]
    return [Structure(nb, nf, nk) for nk in (0, 1, 2) for nf in (1, 2, 3) for nb in (1, 2) if nb <= nf + 1]


def _bounded(segments: list[tuple[np.ndarray, ...]], limit: int) -> list[tuple[np.ndarray, ...]]:
    out, left = [], limit
    for seg in segments:
        if left <= 0:
            break
        out.append(tuple(a[:left] for a in seg))
        left -= len(seg[0])
    return out


def _validation_mse(model: PolyModel, val) -> float:
    sq, n = 0.0, 0
    for u, y in val:
        yhat = model.simulate(u, y_init=y)
        sq += float(np.sum((y - yhat) ** 2))
        n += len(y)
    return sq / max(n, 1)


def _plant_loop(system: SystemDescription, loop: Loop, logs: list[SampledLog], method: str,
                warnings: list[str]) -> tuple[LoopResult, PolyModel]:
    u_name, y_name = loop.inputs[0], loop.outputs[0]
    usable = _logs_with(logs, {u_name, y_name})
    if not usable:
        raise _missing(loop, {u_name, y_name}, logs)
    open_loop = [log for log in usable if not _is_closed_loop(system, log)]
    closed = not open_loop
    chosen_logs = usable if closed else open_loop
    instrument = system.roles.setpoint if closed else None
    data = _split(chosen_logs, lambda t: t[u_name].to_numpy(float), y_name, instrument)
    where = ", ".join(data.sources)
    u_all = np.concatenate([u for u, _ in data.est])
    y_all = np.concatenate([y for _, y in data.est])

    candidates = _candidates(loop)
    checks.require_usable(where, u_name, u_all, y_name, y_all, n_params=max(c.nb + c.nf for c in candidates) + 2,
                          order=max(c.nf for c in candidates))
    sel_est = _bounded(data.est, SELECTION_SAMPLES)
    sel_val = _bounded(data.val, SELECTION_SAMPLES // 2)
    sel_instr = _bounded([(r,) for r in data.est_instrument], SELECTION_SAMPLES) if closed else None
    scored = []
    n_val = sum(len(u) for u, _ in sel_val)
    for s in candidates:
        try:
            m = iv(sel_est, s, [r for (r,) in sel_instr] if closed else None)
        except NumericalError:
            continue
        if not np.all(np.abs(m.poles()) < 1.0):
            continue
        mse = _validation_mse(m, sel_val)
        if not np.isfinite(mse) or mse <= 0:
            continue
        bic = n_val * np.log(mse) + (s.nb + s.nf) * np.log(n_val)
        scored.append((bic, s, mse, m))
    if not scored:
        raise NumericalError(where, f"loop {loop.name!r}: no stable model of any candidate structure fits "
                                    f"{y_name} from {u_name}")
    scored.sort(key=lambda r: (r[0], r[1].nb + r[1].nf))
    structure, selection_fit = scored[0][1], scored[0][3]

    use = method if method != "auto" else ("iv" if closed else "oe")
    if use == "oe":
        # started from the selection's IV fit, converged on the selection's samples first: from
        # there the whole estimation data need a step or two, each a pass over all of them
        start = selection_fit
        if sum(len(u) for u, _ in data.est) > SELECTION_SAMPLES:
            start = output_error(sel_est, structure, start=selection_fit)
        poly = output_error(data.est, structure, start=start, damping=1e-3 if start is selection_fit else 1e-8)
    elif use == "iv":
        poly = iv(data.est, structure, data.est_instrument if closed else None)
    else:
        poly = arx(data.est, structure)
        warnings.append(f"{loop.name}: least-squares ARX is biased under output noise; use it only to compare")
    unstable = np.abs(poly.poles()) >= 1.0
    if unstable.any():
        raise NumericalError(where, f"loop {loop.name!r}: identified model is unstable (poles "
                                    f"{np.round(poly.poles(), 4).tolist()}): the data do not support a stable model")
    model = observable_canonical(poly, system.sample_time, [u_name], [y_name])
    report, series = _validate_poly(poly, data, u_name, y_name, closed, scored)
    report["integrity"] = _integrity(poly, data, use, warnings, loop.name)
    if closed:
        report["closed_loop"] = (f"closed-loop data only: plant estimated by instrumental variables with the "
                                 f"setpoint {system.roles.setpoint!r} as instrument, so the feedback does not bias it")
    label = {"oe": "output-error (prediction error, H = 1), Gauss-Newton/LM",
             "iv": "instrumental variables" + (" (setpoint as instrument)" if closed else " (simulated-output instruments)"),
             "arx": "least-squares ARX (biased under output noise)"}[use]
    report["method"] = label
    return LoopResult(loop, model, poly.method if use != "iv" or not closed else "iv-setpoint", report, series), poly


def _validate_poly(poly: PolyModel, data: _Split, u_name: str, y_name: str, closed: bool, scored) -> dict:
    sims, preds, ys, us, truths = [], [], [], [], []
    for (u, y), truth in zip(data.val, data.val_truth):
        sims.append(poly.simulate(u, y_init=y))
        # 1-step equation-error predictor: yhat_k = -f.y_{k-1..} + b.u_{k-nk..} + offset terms
        pred = y - lfilter(poly.den, [1.0], y - poly.offset) + lfilter(poly.num, [1.0], u)
        preds.append(pred)
        ys.append(y)
        us.append(u)
        truths.append(truth)
    y = np.concatenate(ys)
    sim = np.concatenate(sims)
    pred = np.concatenate(preds)
    u = np.concatenate(us)
    residual = y - sim
    whole_y, whole_sim = [], []
    for (ue, ye), (uv, yv) in zip(data.est, data.val):
        u_log, y_log = np.concatenate([ue, uv]), np.concatenate([ye, yv])
        whole_y.append(y_log)
        whole_sim.append(poly.simulate(u_log, y_init=y_log))
    skip = 10
    report = {
        "structure": {"nb": poly.structure.nb, "nf": poly.structure.nf, "nk": poly.structure.nk},
        "fit_percent": checks.fit_percent(y, sim),
        "fit_is": "simulation on held-out data (initial state fitted)",
        "fit_percent_whole_logs": checks.fit_percent(np.concatenate(whole_y), np.concatenate(whole_sim)),
        "fit_whole_logs_is": "simulation over every sample of the logs, estimation part included",
        "prediction_fit_percent": checks.fit_percent(y[skip:], pred[skip:]),
        "prediction_fit_is": "1-step equation-error prediction on held-out data",
        "validation_samples": int(len(y)),
        "estimation_samples": int(data.n_est),
        "residual_std": float(np.std(residual)),
        "whiteness": checks.whiteness(residual),
        "independence": checks.independence(u, residual),
        "parameters": {"b": poly.b.tolist(), "f": poly.f.tolist(), "offset": poly.offset,
                       "b_std": poly.std()[: poly.structure.nb].tolist(),
                       "f_std": poly.std()[poly.structure.nb:].tolist()},
        "poles": [complex_json(p) for p in poly.poles()],
        "dc_gain": poly.dc_gain(),
        "selection": [{"structure": s.label(), "bic": float(b), "validation_mse": float(m)} for b, s, m, _ in scored[:6]],
    }
    if all(t is not None for t in truths):
        truth = np.concatenate(truths)
        report["noise_ceiling_percent"] = checks.fit_percent(y, truth)
        report["fit_to_truth_percent"] = checks.fit_percent(truth, sim)
    reasons = []
    if report["fit_percent"] < 50:
        reasons.append(f"simulation fit {report['fit_percent']:.1f} % < 50 %")
    if not report["whiteness"]["passed"]:
        why = ""
        rho1 = float(np.corrcoef(residual[:-1], residual[1:])[0, 1])
        if -0.6 < rho1 < -0.3:
            why = (f"; lag-1 correlation {rho1:.2f}, near -0.5: the signature of a quantized count difference "
                   "(an encoder), not of model error")
        reasons.append(f"residuals not white ({report['whiteness']['lags_outside']} of "
                       f"{report['whiteness']['lags']} lags outside the 99 % band{why})")
    if not report["independence"]["passed"] and not closed:
        reasons.append(f"residuals correlate with the input ({report['independence']['lags_outside']} lags)")
    report["passed"] = report["fit_percent"] >= 50
    report["verdict"] = ("pass" if not reasons else ("pass with warnings: " if report["passed"] else "fail: ")
                         + "; ".join(reasons))
    plotted = slice(0, PLOT_SAMPLES)  # kept for `identify --plot` while the other loops are identified
    return report, tuple(x[plotted].copy() for x in (np.concatenate(data.val_times), y, sim, residual, u))


def complex_json(p: complex) -> float | list[float]:
    """A pole for JSON: its real part when it is real, else [re, im]."""
    p = complex(p)
    return p.real if abs(p.imag) < 1e-12 else [p.real, p.imag]


def _integrity(poly: PolyModel, data: _Split, use: str, warnings: list[str], name: str) -> dict:
    """Secure model identification: identify each chunk of the training logs on its own and flag
    chunks whose DC gain or slowest pole stands out from the other chunks (more than 8 robust
    standard deviations and more than 2 %), and residual outliers."""
    flagged = []
    worst = 0.0
    fits = []
    n_chunks_total = 0
    for (u, y), t, source in zip(data.est, data.est_times, data.sources):
        n_chunks = int(min(8, max(1, len(u) // 400)))
        if n_chunks < 2:
            continue
        edges = np.linspace(0, len(u), n_chunks + 1).astype(int)
        n_chunks_total += n_chunks
        if use != "oe":
            continue
        # from the whole data's fit a chunk's optimum is a Gauss-Newton step away, and every
        # chunk's step comes from one pass over the segment (polynomial.chunk_steps)
        for (lo, hi), m in zip(zip(edges[:-1], edges[1:]), chunk_steps(poly, u, y, edges)):
            t0, t1 = float(t[lo]), float(t[hi - 1])
            if m is None:
                flagged.append({"file": source, "t": [t0, t1], "reason": "unstable on its own"})
                continue
            fits.append((source, t0, t1, m.dc_gain(), float(np.max(np.abs(m.poles())))))
    if len(fits) >= 4:
        # Compare what is well determined whatever the structure (DC gain, slowest pole), chunk
        # against chunk: the median is the reference, so a poisoned stretch cannot drag it, and
        # the spread is the chunks' own (median absolute deviation), not an asymptotic formula.
        features = np.array([[f[3], f[4]] for f in fits])
        median = np.median(features, axis=0)
        spread = 1.4826 * np.median(np.abs(features - median), axis=0)
        spread = np.maximum(spread, 0.002 * np.abs(median) + 1e-12)
        for (source, t0, t1, gain, pole), row in zip(fits, features):
            z = np.abs(row - median) / spread
            rel = np.abs(row - median) / np.maximum(np.abs(median), 1e-12)
            worst = max(worst, float(np.max(z)))
            bad = (z > 8.0) & (rel > 0.02)
            if bad.any():
                what = ["DC gain", "slowest pole"][int(np.argmax(np.where(bad, z, -1)))]
                flagged.append({"file": source, "t": [t0, t1], "feature": what, "robust_z": float(np.max(z)),
                                "relative_deviation": float(np.max(rel))})
    residual_outliers = []
    for (u, y), t, source in zip(data.est, data.est_times, data.sources):
        r = y - poly.simulate(u, y_init=y)
        idx = checks.robust_outliers(r[10:]) + 10
        if len(idx):
            residual_outliers.append({"file": source, "count": int(len(idx)), "first_t": float(t[idx[0]])})
    for f in flagged:
        why = f.get("reason") or "{} {:.1%} off the other chunks' median, {:.0f} robust sigma".format(
            f["feature"], f["relative_deviation"], f["robust_z"])
        warnings.append(f"{name}: training data {f['file']} t = {f['t'][0]:.2f}..{f['t'][1]:.2f} s disagree with "
                        f"the rest ({why}): an attack or a fault in the training log would corrupt the model")
    for o in residual_outliers:
        if o["count"] > 0.001 * data.n_est:
            warnings.append(f"{name}: {o['count']} residual outliers (> 6 robust sigma) in {o['file']}, "
                            f"first at t = {o['first_t']:.2f} s")
    return {"chunks": n_chunks_total, "max_robust_z": worst, "flagged_chunks": flagged,
            "residual_outliers": residual_outliers}


def _controller_loop(system: SystemDescription, loop: Loop, logs: list[SampledLog]) -> LoopResult:
    r_name, y_name = loop.inputs
    u_name = loop.outputs[0]
    usable = _logs_with(logs, {r_name, y_name, u_name})
    if not usable:
        raise _missing(loop, {r_name, y_name, u_name}, logs)
    closed = [log for log in usable if _is_closed_loop(system, log)]  # where a controller ran
    if not closed:
        raise NumericalError(", ".join(str(log.source) for log in usable),
                             f"loop {loop.name!r}: no closed-loop log: the controller's law is fitted only where "
                             "it ran (" + "; ".join(loop_mode(system, log).why for log in usable) + ")")
    usable = closed
    data = _split(usable, lambda t: (t[r_name] - t[y_name]).to_numpy(float), u_name,
                  lost_names=(r_name, y_name, u_name))
    where = ", ".join(data.sources)
    limits = _find_command_limits(system, u_name, np.concatenate([u for _, u in data.est]))
    e_all = np.concatenate([e for e, _ in data.est])
    u_all = np.concatenate([u for _, u in data.est])
    checks.require_usable(where, f"{r_name} - {y_name}", e_all, u_name, u_all, n_params=5, order=2)
    structure = Structure(*loop.structure) if loop.structure else None
    fit = identify_controller(data.est, data.val, limits, system.sample_time, where, structure,
                              lost=(data.est_lost, data.val_lost))
    poly = fit.model
    model = observable_canonical(poly, system.sample_time, [r_name, y_name], [u_name], input_transform="error")
    report = {
        "method": "least squares on unsaturated samples (the controller is deterministic software)",
        "structure": {"nb": poly.structure.nb, "nf": poly.structure.nf, "nk": 0},
        "parameters": {"b": poly.b.tolist(), "f": poly.f.tolist(), "b_std": poly.std()[: poly.structure.nb].tolist(),
                       "f_std": poly.std()[poly.structure.nb:].tolist()},
        "D": float(model.D[0, 0]),
        "poles": [complex_json(p) for p in poly.poles()],
        "pid": fit.pid,
        "rows_used": fit.rows_used,
        "rows_saturated_excluded": fit.rows_saturated,
        "command_limits": list(limits) if limits else None,
        "validation_residual_rms": fit.validation_rms,
        "rounding_floor_rms": fit.rounding_floor,
        "candidates": [{"structure": s, "validation_rms": r} for s, r in fit.candidates],
    }
    ok = fit.validation_rms <= 3 * fit.rounding_floor + 1e-9
    report["fit_percent"] = None
    report["passed"] = bool(model.D[0, 0] != 0)
    report["verdict"] = ("pass" if ok and report["passed"] else
                         f"pass with warnings: validation residual {fit.validation_rms:.3g} exceeds 3x the rounding "
                         f"floor {fit.rounding_floor:.3g} (the law is not exactly linear)" if report["passed"] else
                         "fail: D = 0, the command does not depend on the current error")
    return LoopResult(loop, model, poly.method, report)


def _find_command_limits(system: SystemDescription, name: str, u: np.ndarray) -> tuple[float, float] | None:
    """Saturation limits of a command: the DBC range where there is one, else the observed
    extremes when the command dwells there."""
    sig = system.signals[name]
    if system.dbc_path is not None and sig.can_id is not None:
        dbc_sig = system.load_dbc().get_message_by_frame_id(sig.can_id).get_signal_by_name(sig.dbc_signal)
        if dbc_sig.minimum is not None and dbc_sig.maximum is not None:
            return float(dbc_sig.minimum), float(dbc_sig.maximum)
    lo, hi = float(np.min(u)), float(np.max(u))
    dwell = np.mean((u == lo) | (u == hi))
    return (lo, hi) if dwell > 0.01 else None


def _subspace_loop(system: SystemDescription, loop: Loop, logs: list[SampledLog]) -> LoopResult:
    """MIMO loops (and --method subspace): PO-MOESP, order from the singular values unless the
    loop fixes it (structure = [_, n, _])."""
    error_input = loop.tracking_error
    inputs = [f"{loop.inputs[0]} - {loop.inputs[1]}"] if error_input else list(loop.inputs)
    signals = set(loop.inputs) | set(loop.outputs)
    usable = _logs_with(logs, signals)
    if not usable:
        raise _missing(loop, signals, logs)
    closed = False
    if loop.kind != "controller" and not loop.exogenous_inputs:
        open_loop = [log for log in usable if not _is_closed_loop(system, log)]
        closed = not open_loop
        usable = open_loop or usable

    def u_of(table):
        if error_input:
            return (table[loop.inputs[0]] - table[loop.inputs[1]]).to_numpy(float)[:, None]
        return table[list(loop.inputs)].to_numpy(float)

    est, val = [], []
    for log in usable:
        n = len(log.samples)
        cut = int(round(n * (1 - HOLDOUT)))
        u, y = u_of(log.samples), log.samples[list(loop.outputs)].to_numpy(float)
        est.append((u[:cut], y[:cut]))
        val.append((u[cut:], y[cut:]))
    where = ", ".join(str(log.source) for log in usable)
    u_all = np.vstack([u for u, _ in est])
    for i, name in enumerate(inputs):
        checks.require_usable(where, name, u_all[:, i], loop.outputs[0], np.vstack([y for _, y in est])[:, 0],
                              n_params=10, order=4)
    order = loop.structure[1] if loop.structure else None
    if closed:
        # under feedback PO-MOESP is biased (the inputs correlate with the noise): predictor-based
        sub = pbsid(est, val, order=order, centre=not loop.integrating)
    else:
        sub = moesp(est, order=order)
    radius = float(np.max(np.abs(sub.poles())))
    limit = 1.0 + INTEGRATOR_TOLERANCE if loop.integrating else 1.0
    if loop.kind != "controller" and radius >= limit:
        raise NumericalError(where, f"loop {loop.name!r}: identified model is unstable (poles "
                                    f"{np.round(sub.poles(), 4).tolist()})"
                                    + ("; the loop is declared integrating, which allows |z| < "
                                       f"{limit:g}" if loop.integrating else ""))
    model = StateSpaceModel(sub.A, sub.B, sub.C, sub.D, system.sample_time,
                            list(loop.inputs), list(loop.outputs), sub.offset,
                            "error" if error_input else "identity")
    fits = {}
    skip = 50
    if closed:
        fit_is = (f"{PREDICTION_HORIZON}-step-ahead prediction on held-out data (the innovation filter's state, "
                  "then the inputs alone): an open-loop simulation of a plant run under feedback"
                  + (" that integrates drifts from any initial error" if loop.integrating else " is not its test"))
        predicted = [predict_ahead(sub, u, y) for u, y in val]
    else:
        fit_is = f"simulation on held-out data from a zero state, first {skip} samples skipped"
        predicted = [sub.simulate(u) for u, _ in val]
    for j, name in enumerate(loop.outputs):
        ys = np.concatenate([y[skip:, j] for _, y in val])
        sims = np.concatenate([yhat[skip:, j] for yhat in predicted])
        fits[name] = checks.fit_percent(ys, sims)
    report = {
        "method": ("closed-loop subspace (PBSID-opt: VARX predictor, states from its Markov parameters; "
                   "order by held-out prediction error + BIC)" if closed else
                   "subspace (PO-MOESP, chunked QR: memory linear in N)"),
        "closed_loop_data": closed,
        "structure": {"states": int(sub.A.shape[0])},
        "singular_values": sub.singular_values[:10].tolist(),
        "fit_percent_per_output": fits,
        "fit_percent": float(min(fits.values())),
        "fit_is": fit_is,
        "poles": [complex_json(p) for p in sub.poles()],
        "dc_gain": sub.dc_gain().tolist() if loop.kind != "controller" and not loop.integrating else None,
    }
    report["passed"] = report["fit_percent"] >= 50
    report["verdict"] = "pass" if report["passed"] else f"fail: fit {report['fit_percent']:.1f} % < 50 %"
    if loop.kind == "controller":
        # the paper's point: a controller acts on this sample's error (D != 0); an estimate of a
        # controller without feed-through would be a delayed law, not the one on the ECU
        report["D"] = sub.D.tolist()
        if not np.any(np.abs(sub.D) > 1e-9):
            report["passed"] = False
            report["verdict"] = "fail: D = 0, the command does not depend on the current inputs"
    return LoopResult(loop, model, "pbsid" if closed else "moesp", report)
