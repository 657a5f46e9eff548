"""Reading what a detector is made from: model.json, calibration.json (its detectors, the
inverse of Detector's JSON) and a log's signals as a loop reads them (u, y, the context
indicator, the samples lost)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..context import context_loop, either_way
from ..context import indicator as context_indicator
from ..errors import InputError
from ..ident.lti import StateSpaceModel
from ..logs import SampledLog
from ..schema import Fields, check_calibration, check_model, loop_signals_of, sha256_of
from ..system import SystemDescription
from .base import Threshold
from .detector import Detector, LoopData, output_aligned
from .kalman import SteadyStateFilter
from .regime import Regime
from .replica import Replica
from .scheduled import Schedule

__all__ = ["calibration_logs", "context_of", "ids_alarms", "largest_context", "load_detectors", "load_model", "loop_data",
           "loop_data_of", "loop_signals", "lost_samples", "read_artifact"]


def read_artifact(path: str | Path, system: SystemDescription, what: str, how: str) -> dict:
    """A JSON artifact of this system, or the one-line error saying which stage to run."""
    path = Path(path)
    if not path.is_file():
        raise InputError(path, f"no {what}: {how}")
    try:
        data = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise InputError(path, f"not a {what}.json: {exc}") from None
    if not isinstance(data, dict):
        raise InputError(path, f"not a {what}.json: expected an object")
    if data.get("system") != system.name:
        raise InputError(path, f"{what} is of system {data.get('system')!r}, not {system.name!r}: run the stage "
                               "again for this system, or pass --system")
    return data


def load_model(path: str | Path, system: SystemDescription) -> dict:
    """model.json of this system, checked (shapes, stability, sample time).

    Returns
    -------
    dict
        The parsed artifact.

    Raises
    ------
    InputError
        Naming the file and key of what is wrong, or the stage to run first.
    """
    data = read_artifact(path, system, "model", "run `idtool identify LOG ...` first (it writes generated/model.json)")
    path = Path(path)
    check_model(path, data, system)
    if abs(float(data["Ts"]) - system.sample_time) > 1e-12:
        raise InputError(path, f"model sample time {data.get('Ts')} s differs from the system's {system.sample_time} s",
                         "Ts")
    return data


def calibration_logs(calibration: str | Path, cal: dict, why: str) -> dict[str, list[tuple[Path, str | None]]]:
    """The logs calibrate read (calibration.json's source), by role ("nominal", "load"), each
    (path, channel) and each still the file it read: a later stage that reads them again (`why`)
    would otherwise work from other data under the same hashes."""
    source = Fields(calibration, cal).obj("source")
    out: dict[str, list[tuple[Path, str | None]]] = {}
    for role in ("nominal", "load"):
        entries = source.raw(role, [])
        out[role] = []
        for i, entry in enumerate(entries if isinstance(entries, list) else [entries]):
            e = Fields(calibration, entry, source.where(f"{role}[{i}]"))
            path = Path(e.text("path"))
            if not path.is_file():
                raise e.fail("path", f"its source log {path} is not readable from here ({why}): run where "
                                     "calibrate ran")
            if e.has("sha256") and e.text("sha256") != sha256_of(path):
                raise e.fail("sha256", f"the source log {path} changed since calibrate: run `idtool calibrate` again")
            out[role].append((path, e.text("channel") if e.has("channel") else None))
    return out


def load_detectors(path: str | Path, system: SystemDescription, model_data: dict) -> dict[str, Detector]:
    """The detectors of a calibration.json, as the IDS runs them (the inverse of to_json)."""
    data = read_artifact(path, system, "calibration", "run `idtool calibrate --pfa P` first (it writes "
                                                      "generated/calibration.json)")
    check_calibration(path, data, system, model_data)
    detectors = {}
    for name in system.loops:
        spec = data.get("detectors", {}).get(name)
        if spec is None:
            raise InputError(path, f"no detector for loop {name!r}: calibrate again with this system")
        m = {k: np.atleast_2d(np.asarray(spec[k], float)) for k in ("A", "B", "C", "D", "Q", "R", "P", "K", "Sigma")}
        filt = SteadyStateFilter(m["A"], m["B"], m["C"], m["D"], m["Q"], m["R"], m["P"], m["K"], m["Sigma"])
        est = spec["estimation"]
        fields = Fields(path, spec, f"detectors.{name}")  # the records read as check_calibration checked them
        amap = None
        if est["kind"] in ("adaptive", "adaptive-scheduled"):
            amap = {"slope": est["slope"], "intercept": est["intercept"], "d": est["d"], "e": est["e"]}
        elif est["kind"] == "additive":
            amap = {"additive": est["gain"]}
        det = Detector(name, StateSpaceModel.from_json(model_data["models"][name]), filt, est["kind"], amap,
                       Threshold.from_fields(fields.obj("threshold")),
                       context=system.roles.context[0] if system.roles.context else None,
                       replica=Replica.from_fields(fields))
        det.window = int(spec.get("window", 1))
        if "regime" in spec:
            det.regime = Regime.from_fields(fields.obj("regime"), loop_signals_of(fields))
        if "start_covariance" in spec:
            det.start_covariance = np.atleast_2d(np.asarray(spec["start_covariance"], float))
        det.window_weights = tuple(float(w) for w in spec.get("window_weights", ()))
        if det.window_weights and (len(det.window_weights) != det.window or filt.dof != 1):
            raise InputError(path, f"detector {name!r}: window_weights needs one output and `window` weights")
        if "baseline_tuning" in spec:
            det.nominal_tuning = tuple(np.atleast_2d(np.asarray(spec["baseline_tuning"][k], float)) for k in ("Q", "R"))
        if "schedule" in est:
            sch = {k: np.atleast_2d(np.asarray(est["schedule"][k], float)) for k in ("Q", "K", "P", "Sigma")}
            det.load_filt = SteadyStateFilter(filt.A, filt.B, filt.C, filt.D, sch["Q"], filt.R, sch["P"], sch["K"],
                                              sch["Sigma"])
            det.schedule = Schedule.from_fields(fields.obj("estimation").obj("schedule"))
        detectors[name] = det
    return detectors


def context_of(system: SystemDescription, model_data: dict, log: SampledLog) -> np.ndarray | None:
    """The context indicator of a log (toolchain.context), or None without a context signal."""
    if not system.roles.context or system.roles.context[0] not in log.samples:
        return None
    ctx_loop = context_loop(system)
    if ctx_loop is None:
        return log.values(system.roles.context[0]).copy()
    ctx_model = StateSpaceModel.from_json(model_data["models"][ctx_loop])
    return context_indicator(ctx_model, log.values(ctx_model.inputs[0]), log.values(system.roles.context[0]),
                             either_way(system), start="equilibrium")  # as the IDS starts (codegen.config's X0)


def largest_context(system: SystemDescription, model_data: dict, logs: list[SampledLog]) -> float | None:
    """The largest context indicator these logs show (None without a context, or logs): where an
    adaptive threshold is at its most tolerant (calibrate's stealthy bounds, assess's worst context)."""
    tops = [float(np.nanmax(c)) for log in logs
            if (c := context_of(system, model_data, log)) is not None and np.isfinite(c).any()]
    return max(tops) if tops else None


def loop_data_of(system, model: StateSpaceModel, logs: list[SampledLog], model_data: dict) -> LoopData:
    """Several logs' (u, y, c, lost) for a loop's model: what its detector reads, log by log.

    Returns
    -------
    LoopData
    """
    out = LoopData([], [], [], [])
    for log in logs:
        u, y = loop_signals(system, model, log)
        out.u.append(u)
        out.y.append(y)
        out.c.append(context_of(system, model_data, log))
        out.lost.append(lost_samples(system, model, log))
    return out


def lost_samples(system, model: StateSpaceModel, log: SampledLog) -> np.ndarray | None:
    """Where a signal the loop's model reads (its inputs and outputs, and the context sensor's,
    which a plant loop's context indicator reads) was missing in the log: None where nothing was."""
    return log.lost((*model.inputs, *model.outputs, *system.roles.context))


def loop_signals(system, model: StateSpaceModel, log: SampledLog) -> tuple[np.ndarray, np.ndarray]:
    """A log's (u, y) for a loop's model: what its detector reads from the bus."""
    t = log.samples
    needed = set(model.inputs) | set(model.outputs)
    missing = needed - set(t.columns)
    if system.roles.context and system.roles.context[0] not in t.columns:
        missing.add(system.roles.context[0])
    if missing:
        raise InputError(log.source, f"log lacks signal {sorted(missing)[0]!r} that the model of "
                                     f"{', '.join(model.outputs)} needs (a log of another system?)")
    if model.input_transform == "error":
        u = log.values(model.inputs[0]) - log.values(model.inputs[1])
    else:
        u = _columns(log, model.inputs)
    return u, _columns(log, model.outputs)


def _columns(log: SampledLog, names) -> np.ndarray:
    """One signal as a vector, several as the columns of a matrix (a fresh array)."""
    if len(names) == 1:
        return log.values(names[0]).copy()
    return np.column_stack([log.values(n) for n in names])


def loop_data(system: SystemDescription, detector: Detector, log: SampledLog, model_data: dict) -> LoopData:
    """One log's (u, y, c) for a detector: what it reads from the bus."""
    return loop_data_of(system, detector.model, [log], model_data)


def ids_alarms(system: SystemDescription, detectors: dict[str, Detector], model_data: dict,
               logs: list[SampledLog]) -> tuple[list[np.ndarray | None], list[dict[str, np.ndarray]]]:
    """What the IDS reports on each of several logs (of any lengths), its detectors run over all
    at once: (each log's context indicator, each log's alarms per loop indexed as the IDS's
    output; from the first sample: the filters start time-varying, never muted)."""
    contexts = [context_of(system, model_data, log) for log in logs]
    signals = {name: [loop_signals(system, det.model, log) for log in logs] for name, det in detectors.items()}
    flags = {name: det.alarms_batch([u for u, _ in signals[name]], [y for _, y in signals[name]], contexts,
                                    [lost_samples(system, det.model, log) for log in logs])
             for name, det in detectors.items()}
    return contexts, [output_aligned(detectors, {name: f[i] for name, f in flags.items()}) for i in range(len(logs))]
