"""The artifacts' schemas, checked on read.

model.json, calibration.json, localization.json and assessment.json are files a user can edit, copy between
machines, or mix from different runs. Each is checked before it is used: shapes, finiteness,
signs, stability and ranges, and its consistency with the artifacts it was made from (their
SHA-256). A refusal names the artifact, the key and the problem, as every input error does.

The ranges that come from the generated C (counters, windows, table rows) are stated here once;
codegen sizes its types from the data within them.
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Any

import numpy as np

from .can_codec import frame_key
from .context import context_loop
from .detectors.base import MAX_WINDOW, Threshold, gaussian_threshold
from .detectors.kalman import BOOT_TOLERANCE, MAX_BOOT, time_varying_start
from .detectors.regime import Regime
from .detectors.replica import RESYNC_TOLERANCE, Replica
from .detectors.scheduled import Schedule
from .errors import InputError, NumericalError
from .timing import MAX_MESSAGES

__all__ = ["MAX_ROWS", "MAX_THRESHOLD_FACTOR", "RELATIVE_TOLERANCE", "Fields",
           "check_assessment", "check_calibration", "check_localization", "check_made_from", "check_model",
           "sha256_of", "spectral_radius"]

_MISSING = object()

# what the generated C can hold (ids.h's counter and index types)
MAX_ROWS = 32767  # localization rows: ids_row_t is int8_t up to 127, int16_t beyond
# a threshold this many times the Gaussian one at the calibration's P never alarms on any residual
# a calibration can produce: a hand edit (a Gaussian tail fit gives 1x, measured tails a few x)
MAX_THRESHOLD_FACTOR = 1e3
RELATIVE_TOLERANCE = 1e-6  # the artifacts hold 12 significant digits


def sha256_of(path: str | Path) -> str:
    """The SHA-256 of a file's bytes: how each artifact names what it was made from."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _type_name(value: Any) -> str:
    return {dict: "an object", list: "a list", str: "a string", bool: "a boolean", type(None): "null"}.get(
        type(value), "a number" if isinstance(value, (int, float)) else type(value).__name__)


class Fields:
    """One JSON object of an artifact, read with checks: each accessor returns the value or raises
    the one-line error naming the artifact and the key's path (``detectors.speed.K``)."""

    def __init__(self, source: str | Path, data: Any, place: str = ""):
        self.source, self.place = str(source), place
        if not isinstance(data, dict):
            raise InputError(source, f"expected an object, got {_type_name(data)}", place or None)
        self.data = data

    def where(self, key: str) -> str:
        """The dotted place of `key` in the artifact, for error messages."""
        return f"{self.place}.{key}" if self.place else key

    def fail(self, key: str, problem: str) -> InputError:
        """The InputError naming the file and `key`'s place."""
        return InputError(self.source, problem, self.where(key))

    def has(self, key: str) -> bool:
        """Whether `key` is present and not null."""
        return key in self.data and self.data[key] is not None

    def raw(self, key: str, default: Any = _MISSING) -> Any:
        """`key`'s value as it is, or `default`; missing without a default fails."""
        if key not in self.data:
            if default is _MISSING:
                raise self.fail(key, "missing")
            return default
        return self.data[key]

    def obj(self, key: str) -> "Fields":
        """`key`'s object, as Fields."""
        return Fields(self.source, self.raw(key), self.where(key))

    def text(self, key: str, choices: tuple[str, ...] | None = None, default: Any = _MISSING) -> str:
        """`key`'s string, one of `choices` where given."""
        value = self.raw(key, default)
        if not isinstance(value, str):
            raise self.fail(key, f"expected a string, got {_type_name(value)}")
        if choices is not None and value not in choices:
            raise self.fail(key, f"must be one of {', '.join(choices)}, got {value!r}")
        return value

    def number(self, key: str, lo: float = -np.inf, hi: float = np.inf, default: Any = _MISSING,
               above: bool = False) -> float:
        """A finite number in [lo, hi] (above: lo excluded)."""
        value = self.raw(key, default)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.fail(key, f"expected a number, got {_type_name(value)}")
        value = float(value)
        if not np.isfinite(value):
            raise self.fail(key, f"must be finite, got {value}")
        if value < lo or value > hi or (above and value == lo):
            low = f"> {lo:g}" if above else f">= {lo:g}"
            bound = low if hi == np.inf else f"<= {hi:g}" if lo == -np.inf else f"{low} and <= {hi:g}"
            raise self.fail(key, f"must be {bound}, got {value:g}")
        return value

    def integer(self, key: str, lo: int, hi: int, default: Any = _MISSING, why: str = "") -> int:
        """`key`'s integer within [lo, hi] (`why` says where the bound comes from)."""
        value = self.raw(key, default)
        if isinstance(value, bool) or not isinstance(value, (int, float)) or value != int(value):
            raise self.fail(key, f"expected an integer, got {value!r}")
        if not lo <= value <= hi:
            raise self.fail(key, f"must be {lo} to {hi}{why}, got {int(value)}")
        return int(value)

    def array(self, key: str, shape: tuple[int | None, ...], default: Any = _MISSING) -> np.ndarray:
        """A finite numeric array of this shape (None: any length); a matrix may be written as
        its one row or column (the artifacts' JSON keeps 1 x 1 and vectors flat)."""
        value = self.raw(key, default)
        try:
            a = np.asarray(value, dtype=float)
        except (TypeError, ValueError):
            raise self.fail(key, "expected an array of numbers") from None
        if a.dtype == object:
            raise self.fail(key, "expected an array of numbers")
        if len(shape) == 2:
            a = np.atleast_2d(a)
            if a.ndim == 2 and shape[0] not in (None, 1) and a.shape[0] == 1 and shape[1] == 1:
                a = a.T  # a column written flat
        elif len(shape) == 1:
            a = np.atleast_1d(a)
        if a.ndim != len(shape) or any(want is not None and got != want for got, want in zip(a.shape, shape)):
            want = " x ".join("n" if s is None else str(s) for s in shape)
            raise self.fail(key, f"expected shape {want}, got {' x '.join(map(str, a.shape)) or 'a scalar'}")
        if not np.isfinite(a).all():
            raise self.fail(key, "contains a value that is not finite")
        return a


def spectral_radius(A: np.ndarray) -> float:
    """The largest pole magnitude of A (0 for an empty model): what the stability checks read."""
    return float(np.max(np.abs(np.linalg.eigvals(A)))) if A.size else 0.0


def _close(a: np.ndarray, b: np.ndarray) -> bool:
    return bool(np.allclose(a, b, rtol=RELATIVE_TOLERANCE, atol=RELATIVE_TOLERANCE * max(np.abs(b).max(initial=0), 1e-300)))


def _symmetric_psd(f: Fields, key: str, M: np.ndarray, definite: bool) -> None:
    scale = max(np.abs(M).max(initial=0.0), 1e-300)
    if not _close(M, M.T):
        raise f.fail(key, "must be symmetric")
    lowest = float(np.linalg.eigvalsh((M + M.T) / 2).min())
    # semidefinite: rounding noise allowed, relative to the matrix (and a floor for one that is 0:
    # the covariance of a deterministic state, as a controller's is)
    if (lowest <= 0 if definite else lowest < -(1e-9 * scale + 1e-15)):
        raise f.fail(key, f"must be positive {'definite' if definite else 'semidefinite'} (eigenvalue {lowest:.3g})")


# -- model.json --------------------------------------------------------------------------------
def check_model(path: str | Path, data: dict, system) -> None:
    """Each loop's model: A n x n, B n x m, C p x n, D p x m, output_offset p, all finite. The
    context model's A must be stable: the ECU simulates it open loop for as long as it runs."""
    top = Fields(path, data)
    top.number("Ts", above=True, lo=0.0)
    models = top.obj("models")
    radius = {}
    for name in system.loops:
        if not models.has(name):
            raise InputError(path, f"model has no loop {name!r}: identify again with this system")
        m = models.obj(name)
        A = m.array("A", (None, None))
        n = A.shape[0]
        if A.shape != (n, n) or n == 0:
            raise m.fail("A", f"must be square, got {A.shape[0]} x {A.shape[1]}")
        B = m.array("B", (n, None))
        C = m.array("C", (None, n))
        p = C.shape[0]
        m.array("D", (p, B.shape[1]))  # checked: shape and finite
        m.array("output_offset", (p,))
        for key in ("inputs", "outputs"):
            names = m.raw(key)
            if not isinstance(names, list) or not all(isinstance(x, str) for x in names):
                raise m.fail(key, "expected a list of signal names")
            unknown = [x for x in names if x not in system.signals]
            if unknown:
                raise m.fail(key, f"unknown signal {unknown[0]!r}: a model of another system?")
        radius[name] = spectral_radius(A)
    ctx = context_loop(system) if system.roles.context else None
    if ctx is not None and radius[ctx] >= 1.0:
        raise models.obj(ctx).fail("A", f"the context model must be stable (spectral radius {radius[ctx]:.6g}): "
                                        "the ECU simulates it open loop")


# -- calibration.json --------------------------------------------------------------------------
def check_calibration(path: str | Path, data: dict, system, model_data: dict) -> None:
    """Each detector: its filter's matrices consistent with each other (Sigma = C P C' + R,
    K = P C' Sigma^-1) and with the model it was built on, its filter stable, its threshold
    positive and not beyond any a calibration makes, and its counters within the ECU's types."""
    top = Fields(path, data)
    pfa = top.number("pfa", lo=0.0, hi=1.0, above=True)
    if pfa >= 1.0:
        raise top.fail("pfa", f"must be below 1, got {pfa:g}")
    detectors = top.obj("detectors")
    for name in system.loops:
        if not detectors.has(name):
            raise InputError(path, f"no detector for loop {name!r}: calibrate again with this system")
        _check_detector(detectors.obj(name), np.atleast_2d(np.asarray(model_data["models"][name]["A"], float)), pfa)
    if top.has("timing"):
        _check_timing(top.obj("timing"), system)
    if "ids_ranges" not in data:
        raise top.fail("ids_ranges", "missing (what the IDS's jump limits and fixed-point units are sized on): made "
                                     "by an older idtool, run `idtool calibrate` again")
    _check_ranges(top.obj("ids_ranges"), system, detectors)


def _check_ranges(ranges: "Fields", system, detectors: "Fields") -> None:
    """calibration.json's ids_ranges (codegen.config.IdsRanges): a magnitude and a step for
    each signal of the system, and one magnitude per filter state of each loop."""
    signals = ranges.obj("signals")
    for name in system.signals:
        if not signals.has(name):
            raise signals.fail(name, "missing: every signal of the system has its range")
        sig = signals.obj(name)
        sig.number("max_abs", lo=0.0)
        if sig.has("max_step"):
            sig.number("max_step", lo=0.0)
        else:
            sig.raw("max_step")  # null (not judged) must still be written
    if not ranges.has("states"):
        ranges.raw("states")
        return
    states = ranges.obj("states")
    states.array("context", (None,))
    loops = states.obj("loops")
    for name in system.loops:
        if not loops.has(name):
            raise loops.fail(name, "missing: every loop has its state magnitudes")
        entry = loops.obj(name)
        n = np.atleast_2d(np.asarray(detectors.obj(name).raw("A"), float)).shape[0]
        x = entry.array("states", (None,))
        if x.shape[0] != n or (x < 0).any():
            raise entry.fail("states", f"expected {n} magnitudes (the filter's states), each >= 0")
        entry.number("input", lo=0.0)


def _check_timing(timing: "Fields", system) -> None:
    """calibration.json's timing residuals (toolchain.timing): each message one of the system's,
    once, with thresholds that fit the ECU's uint32 microseconds and order against the period."""
    keys = {frame_key(sig.can_id, sig.extended) for sig in system.signals.values()}
    messages = timing.raw("messages")
    if not isinstance(messages, list) or len(messages) > MAX_MESSAGES:
        raise timing.fail("messages", f"expected a list of at most {MAX_MESSAGES} messages")
    seen = set()
    for i, entry in enumerate(messages):
        m = Fields(timing.source, entry, timing.where(f"messages[{i}]"))
        key = m.integer("key", 0, 0xFFFFFFFF)
        if key not in keys or key in seen:
            raise m.fail("key", f"{key:#x} is {'listed twice' if key in seen else 'no message of this system'}")
        seen.add(key)
        signals = m.raw("signals")
        if not isinstance(signals, list) or not signals or any(n not in system.signals for n in signals):
            raise m.fail("signals", "expected the system's signals the message carries")
        period = m.integer("period_us", 1, 0x7FFFFFFF)
        m.integer("min_gap_us", 0, period, why=" (at most the period)")
        m.integer("max_gap_us", period, 0x7FFFFFFF, why=" (at least the period)")
        m.integer("max_dev_us", 0, period // 2, why=" (at most half the period)")
        m.integer("max_rate_step", 0, 0x7FFFFFFF, default=0)
    if timing.has("bus_errors"):
        timing.obj("bus_errors").integer("max_per_sample", 0, 254, why=" (the ECU counts error frames in a uint8)")


def _check_filter(f: Fields, A: np.ndarray, C: np.ndarray, R: np.ndarray, what: str = "filter") -> None:
    """A steady Kalman filter's Q, P, K, Sigma in f: they belong together (Sigma = C P C' + R,
    K = P C' Sigma^-1, as the filter is built) and the filter is stable."""
    n, p = A.shape[0], C.shape[0]
    Q, P = f.array("Q", (n, n)), f.array("P", (n, n))
    K, Sigma = f.array("K", (n, p)), f.array("Sigma", (p, p))
    _symmetric_psd(f, "Q", Q, definite=False)
    _symmetric_psd(f, "P", P, definite=False)
    _symmetric_psd(f, "Sigma", Sigma, definite=True)
    if not _close(Sigma, C @ P @ C.T + R):
        raise f.fail("Sigma", f"is not C P C' + R: the {what}'s matrices do not belong together")
    if not _close(K, P @ C.T @ np.linalg.inv(Sigma)):
        raise f.fail("K", f"is not P C' Sigma^-1: the {what}'s matrices do not belong together")
    rho = spectral_radius(A - A @ K @ C)
    if rho >= 1.0:
        raise f.fail("K", f"gives an unstable {what} (spectral radius of A - A K C {rho:.6g})")


def _check_start(d: Fields, A: np.ndarray, C: np.ndarray, R: np.ndarray, started: Fields, tolerance: float) -> None:
    """warmup_samples is the length of the filter's time-varying start, which its matrices give
    (kalman.time_varying_start; `started`: the filter that starts, a scheduled detector's load
    filter): a calibration made before it, or edited, is refused."""
    if not d.has("warmup_samples"):
        raise d.fail("warmup_samples", "missing: this calibration predates the filters' time-varying start; run "
                                       "`idtool calibrate` again")
    n = A.shape[0]
    P0 = None
    if d.has("start_covariance"):
        P0 = d.array("start_covariance", (n, n))
        _symmetric_psd(d, "start_covariance", P0, definite=True)
    try:
        gains, _ = time_varying_start(A, C, started.array("Q", (n, n)), R, started.array("Sigma", (C.shape[0],) * 2), P0,
                                      tolerance=tolerance)
    except NumericalError as exc:
        raise d.fail("start_covariance" if P0 is not None else "Q", exc.problem) from None
    if d.integer("warmup_samples", 0, MAX_BOOT) != len(gains):
        raise d.fail("warmup_samples", f"is not the length of its filter's start ({len(gains)} samples): calibrate again")


def loop_signals_of(d: Fields) -> tuple[str, ...]:
    """The signals a calibration.json detector reads: its inputs and outputs."""
    names = [*d.raw("inputs", []), *d.raw("outputs", [])]
    if not all(isinstance(n, str) for n in names):
        raise d.fail("inputs", "expected the names of the loop's signals")
    return tuple(names)


def _check_detector(d: Fields, model_A: np.ndarray, pfa: float) -> None:
    A = d.array("A", (None, None))
    n = A.shape[0]
    if A.shape != (n, n):
        raise d.fail("A", f"must be square, got {A.shape[0]} x {A.shape[1]}")
    k = model_A.shape[0]
    if n < k or not _close(A[:k, :k], model_A):
        raise d.fail("A", "is not the model's A: model.json changed since calibrate (calibrate again)")
    B = d.array("B", (n, None))
    C = d.array("C", (None, n))
    p = C.shape[0]
    d.array("D", (p, B.shape[1]))
    d.integer("dof", p, p, default=p, why=" (the residual's degrees of freedom are the detector's outputs)")
    R = d.array("R", (p, p))
    _symmetric_psd(d, "R", R, definite=True)
    _check_filter(d, A, C, R)
    if d.has("Sigma_inv"):
        Sigma = d.array("Sigma", (p, p))
        if not _close(d.array("Sigma_inv", (p, p)), np.linalg.inv(Sigma)):
            raise d.fail("Sigma_inv", "is not the inverse of Sigma")
    window = d.integer("window", 1, MAX_WINDOW, default=1, why=" (the ECU's window index is 8 bits)")
    if d.has("window_weights"):
        d.array("window_weights", (window,))
        if p != 1:
            raise d.fail("window_weights", "needs a loop with one output")
    Replica.from_fields(d)
    g_max = MAX_THRESHOLD_FACTOR * gaussian_threshold(pfa, p * window)
    Threshold.from_fields(d.obj("threshold"), g_max)
    est = d.obj("estimation")
    kind = est.text("kind", ("fixed", "adaptive", "additive", "disturbance", "scheduled", "adaptive-scheduled"))
    if d.has("regime"):
        Regime.from_fields(d.obj("regime"), loop_signals_of(d), g_max)
        if kind.endswith("scheduled") or Replica.from_fields(d) is not None:
            raise d.fail("regime", "only a steady plant loop has a regime (a scheduled loop's load context and a "
                                   "controller replica's saturation play that part)")
    if kind in ("adaptive", "adaptive-scheduled"):
        for key in ("slope", "intercept", "d", "e"):
            est.number(key)
    if kind == "additive":
        est.number("gain")
    if kind.endswith("scheduled"):
        sch = est.obj("schedule")
        _check_filter(sch, A, C, R, "load filter")  # the same A, C and R, its own Q
        Schedule.from_fields(sch)
    _check_start(d, A, C, R, est.obj("schedule") if kind.endswith("scheduled") else d,
                 RESYNC_TOLERANCE if Replica.from_fields(d) is not None else BOOT_TOLERANCE)


def check_made_from(path: str | Path, data: dict, key: str, other: str | Path, what: str, stage: str) -> None:
    """An artifact records the SHA-256 of the one it was made from: it must be that file."""
    source = Fields(path, data).obj("source")
    recorded = source.text(key)
    if recorded != sha256_of(other):
        raise source.fail(key, f"{Path(path).name} was made from another {what} than {other} "
                               f"(SHA-256 {recorded[:12]}...): run `idtool {stage}` again")


# -- localization.json -------------------------------------------------------------------------
def check_localization(path: str | Path, data: dict, signals: list[str]) -> None:
    """Rows with a pattern of 0/1 per signal, at most MAX_ROWS of them; the window within the ECU's."""
    top = Fields(path, data)
    got = top.raw("signals")
    if got != signals:
        raise top.fail("signals", f"{got} do not match the calibration's loops {signals}: localize again")
    top.integer("pattern_window_samples", 1, MAX_WINDOW, why=" (the ECU's window count is 8 bits)")
    if top.raw("context_band", None) is not None:
        top.number("context_band")
    total = 0
    for key in ("rows", "fallback_rows"):
        rows = top.raw(key, [] if key == "fallback_rows" else _MISSING)
        if not isinstance(rows, list):
            raise top.fail(key, f"expected a list of rows, got {_type_name(rows)}")
        for i, row in enumerate(rows):
            r = Fields(path, row, top.where(f"{key}[{i}]"))
            pattern = r.raw("pattern")
            if not isinstance(pattern, list) or len(pattern) != len(signals) or any(b not in (0, 1) or isinstance(b, bool)
                                                                                  for b in pattern):
                raise r.fail("pattern", f"must be {len(signals)} bits (0 or 1), one per signal, got {pattern!r}")
            r.text("attack")
        total += len(rows)
    if total > MAX_ROWS:
        raise top.fail("rows", f"{total} rows: the ECU's row index holds at most {MAX_ROWS}")


# -- assessment.json ---------------------------------------------------------------------------
def check_assessment(path: str | Path, data: dict, system) -> None:
    """Entries of (point, signal, output) with a bound >= 0 (null: unbounded, and then said so),
    its curve over horizons, its margin in [0, 1) (the artifact's: a number, or auto), the worst
    attack and the file beside the artifact it was written to."""
    top = Fields(path, data)
    if top.raw("margin") != "auto":
        top.number("margin", 0.0, 1.0)
    entries = top.raw("entries")
    if not isinstance(entries, list):
        raise top.fail("entries", f"expected a list, got {_type_name(entries)}")
    for i, entry in enumerate(entries):
        e = Fields(path, entry, top.where(f"entries[{i}]"))
        e.text("point")
        if e.text("signal") not in system.signals:
            raise e.fail("signal", f"unknown signal {e.raw('signal')!r} of system {system.name}")
        if e.text("output") not in system.roles.plant_outputs:
            raise e.fail("output", f"must be a plant output ({', '.join(system.roles.plant_outputs)})")
        unbounded = e.raw("unbounded")
        if not isinstance(unbounded, bool) or unbounded != (e.raw("bound") is None):
            raise e.fail("unbounded", "must be true exactly where the bound is null")
        if not unbounded:
            e.number("bound", 0.0)
        e.number("margin", 0.0, 1.0)
        curve = e.obj("curve")
        t = curve.array("t_s", (None,))
        deviation = curve.raw("deviation")
        if not isinstance(deviation, list) or len(deviation) != len(t) or any(
                v is not None and (isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v))
                for v in deviation):
            raise curve.fail("deviation", f"expected {len(t)} numbers or nulls, one per horizon")
        e.array("attack", (None,))
        name = e.text("attack_file")
        if Path(name).is_absolute() or ".." in Path(name).parts:
            raise e.fail("attack_file", f"must be a path beside the artifact, got {name!r}")
