"""What the IDS ECU runs, gathered from calibration.json, model.json and localization.json.

Every number the C uses is here, already rounded to float32, so that the generated header, the
float32 reference and the tests read one source. A detector becomes one of three loop kinds:
- "steady": a steady-state Kalman filter (fixed, adaptive B(c), additive or disturbance model);
- "scheduled": the same filter with a second gain in load context, the context decided with a
  lead of `lead` samples and the direction rules of Detector.load_context; with confirm_lead, a
  second copy of it decides `confirm_lead` samples late the alarms whose residual points the
  load's way, and with guard, no alarm while the input saturates under load and `guard` samples after;
- "saturating": the controller replica that knows the command saturates; after an episode it runs
  the time-varying filter, whose gains do not depend on the data: a table (detectors.replica.resync_schedule).

This is the float32 description; scaling.py derives the fixed-point one from it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .. import __version__
from ..artifacts import display_path
from ..can_codec import SignalCodec, frame_key
from ..context import context_loop, either_way, equilibrium
from ..detectors import Replica, Schedule, Threshold
from ..detectors.artifact import load_detectors, load_model, read_artifact
from ..detectors.detector import Detector
from ..detectors.regime import Regime
from ..detectors.replica import resync_schedule
from ..frameclock import interpolated, sampled_before, unsure_after_anchor
from ..ident.lti import StateSpaceModel
from ..localize.table import PATTERN_WINDOW
from ..schema import check_localization, check_made_from, sha256_of
from ..system import SystemDescription
from ..timing import MessageTiming, max_bus_errors_of, messages_of, sender_roles

__all__ = ["F32", "JUMP_MARGIN", "ContextModel", "IdsConfig", "IdsRanges", "Loop", "SignalLayout", "assemble_config",
           "build_config", "f32", "on_context_model"]

F32 = np.float32
JUMP_MARGIN = 4.0  # a sensor value moving more than this many times the largest step seen in the logs is implausible


def f32(x) -> np.ndarray:
    """An array as float32 (through float64): the values the generated C holds."""
    return np.asarray(x, dtype=np.float64).astype(F32)


@dataclass(frozen=True)
class IdsRanges:
    """What the calibration's logs showed that the IDS's fixed limits are sized on, measured once
    by calibrate (codegen.ranges) and stored in calibration.json's `ids_ranges`: the IDS is built
    from the artifacts alone, on a gateway that does not carry the training logs.

    `signals`: each signal's largest magnitude in the logs that hold every signal (0: never
    seen there) and its largest step between samples (None: not judged, a command or setpoint,
    or never logged); the jump limit is JUMP_MARGIN times the step. `context_states`,
    `loop_states`, `loop_inputs`: the largest magnitudes of the context model's and each loop's
    states and (scaled) input in a float32 run of the reference IDS over those logs, which
    `--numeric fixed` sizes its units on; None where no log holds every signal.
    """

    signals: dict[str, tuple[float, float | None]]
    context_states: tuple[float, ...] | None = None
    loop_states: dict[str, tuple[float, ...]] | None = None
    loop_inputs: dict[str, float] | None = None

    FORM = ("the largest magnitude and step of each signal in the calibration's logs, and of each filter state in a "
            "float32 run of the reference IDS over them: the IDS's jump limits and fixed-point units")

    @property
    def has_states(self) -> bool:
        """Whether the state magnitudes were measured (a log held every signal)."""
        return self.loop_states is not None

    def to_json(self) -> dict:
        """calibration.json's `ids_ranges`."""
        out: dict = {"form": self.FORM,
                     "signals": {n: {"max_abs": a, "max_step": s} for n, (a, s) in self.signals.items()}, "states": None}
        if self.has_states:
            out["states"] = {"context": list(self.context_states),
                             "loops": {n: {"states": list(x), "input": self.loop_inputs[n]}
                                       for n, x in self.loop_states.items()}}
        return out

    @classmethod
    def from_json(cls, data: dict) -> "IdsRanges":
        """The inverse of to_json, on a calibration.json the schema checked."""
        signals = {n: (float(v["max_abs"]), None if v["max_step"] is None else float(v["max_step"]))
                   for n, v in data["signals"].items()}
        states = data.get("states")
        if states is None:
            return cls(signals)
        loops = states["loops"]
        return cls(signals, tuple(float(v) for v in states["context"]),
                   {n: tuple(float(v) for v in e["states"]) for n, e in loops.items()},
                   {n: float(e["input"]) for n, e in loops.items()})


@dataclass
class SignalLayout:
    """One system signal and where its frame carries it (the DBC, via cantools)."""

    name: str
    can_id: int
    dlc: int
    start: int
    length: int
    big_endian: bool
    signed: bool
    scale: float
    offset: float
    minimum: float
    maximum: float
    jump_limit: float  # inf: not checked (commands may jump)
    extended: bool = False  # a 29-bit id
    fd: bool = False  # a CAN FD message
    exp: int = 0  # fixed point: a count of this signal is 2^exp of its unit
    raw_lo: int | None = None  # fixed point: the DBC range in raw values (outside it the decoder's value is missing)
    raw_hi: int | None = None

    @property
    def key(self) -> int:
        """The id as ids_on_frame takes it (bit 31 set for a 29-bit id)."""
        return frame_key(self.can_id, self.extended)


@dataclass
class Loop:
    """One loop of the generated IDS, as the templates and the reference run it: its filter in
    float32 (or, after scaling.fixed_config, in fixed-point counts), its kind's parameter
    records (detectors.Threshold, Schedule, Replica) and the signal indices it reads.
    """

    name: str
    kind: str  # steady | scheduled | saturating
    inputs: list[int]  # signal indices of the model inputs
    error_input: bool  # u = s[inputs[0]] - s[inputs[1]] (a controller's tracking error)
    outputs: list[int]  # signal indices of the measured outputs
    input_form: str  # plain | scaled (u (slope c + intercept)) | additive ([u, c])
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    K: np.ndarray
    offset: np.ndarray
    sigma_inv: np.ndarray  # p x p
    # p > 1: W with W' W = Sigma^-1 (upper triangular), so the power r' Sigma^-1 r is |W r|^2:
    # each component is a residual in units of its own sigma
    whiten: np.ndarray | None = None
    slope: float = 0.0
    intercept: float = 1.0
    threshold: Threshold = field(default_factory=Threshold)  # calibrate's (float32; fixed point: a, c0 in counts)
    # scheduled
    K_load: np.ndarray | None = None
    to_nominal: np.ndarray | None = None
    schedule: Schedule = field(default_factory=Schedule)  # its rules (calibrate's, float32 or counts); all 0: none
    level: float = 0.0  # the direction rules' alarm level, sqrt(g Sigma_nominal)
    window: int = 1  # the statistic: the sum of the last `window` powers, oldest first
    # ... or, with these weights (one output), the power of w . [r(k - window + 1) .. r(k)], oldest first
    window_weights: list[float] = field(default_factory=list)
    replica: Replica | None = None  # saturating: its command limits and rounding deadband (float32 or counts)
    # steady, scheduled: the start, sample j's gain boot_K[j] (n x p) and residual scale boot_N[j]
    # (p x p, onto the steady covariance): kalman.time_varying_start; past the table the steady filter
    boot_K: np.ndarray | None = None
    boot_N: np.ndarray | None = None
    # saturating: after an episode, sample j of the resynchronization uses
    # gain sched_K[j] and the power weight sched_sinv[j] = 1 / Sigma_j (fixed point: sched_W[j],
    # the whitening 1 / sqrt(Sigma_j)); past the table the steady filter again
    sched_K: np.ndarray | None = None
    sched_sinv: np.ndarray | None = None
    sched_W: np.ndarray | None = None
    state_exp: list[int] = field(default_factory=list)  # fixed point: the filter states' count exponents
    state_width: int = 16  # fixed point: bits of the state (32 for a controller replica's integrator)
    # fixed point, scaled input: v = u scale has a unit of its own (scale may exceed 1), so the
    # nominal filter (input u) has its own B and D; and v = (u scale_q14) >> scale_shift
    B0: np.ndarray | None = None
    D0: np.ndarray | None = None
    scale_shift: int = 14
    # the context signal's own loop, whose model is the context model: its filter runs as the
    # correction d = x - xc of the context model's open-loop simulation, d+ = A d, r = c - C d
    # (on_context_model), the same filter without B's products or a residual of its own
    on_context: bool = False
    # where the relation does not hold as elsewhere (detectors/regime.py): while signal
    # regime_signal is within the regime's bounds, and `hold` samples after, the threshold is at
    # least the regime's g (float32; fixed point: the bounds in the signal's counts)
    regime: Regime | None = None
    regime_signal: int = -1

    @property
    def nominal_B(self) -> np.ndarray:
        """B of the scheduled loop's nominal filter, whose input is u itself."""
        return self.B if self.B0 is None else self.B0

    @property
    def nominal_D(self) -> np.ndarray:
        """D of the scheduled loop's nominal filter, whose input is u itself."""
        return self.D if self.D0 is None else self.D0

    @property
    def output(self) -> int:
        """The signal index of the loop's (first) output."""
        return self.outputs[0]

    @property
    def n(self) -> int:
        """States of the loop's filter."""
        return self.A.shape[0]

    @property
    def m(self) -> int:
        """Inputs of the loop's filter (the context among them in the additive form)."""
        return self.B.shape[1]

    @property
    def p(self) -> int:
        """Outputs of the loop: the residual's components."""
        return self.C.shape[0]


@dataclass
class ContextModel:
    """c = context signal - (C x + D u + offset), x+ = A x + B u: the load's share of the current."""

    signal: int
    input: int
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    offset: float
    magnitude: bool = False  # the indicator is |deviation| (a disturbance from either side)
    # xc at the first sample: X0 u, the model's equilibrium at that input (the IDS may start while
    # the plant runs; context.equilibrium;
    # None: the model has a pole at 1, and xc starts at 0)
    X0: np.ndarray | None = None


@dataclass
class IdsConfig:
    """Everything the generated C is made from: the signals and their CAN layouts, the loops, the
    context model, the decision latency and the localization table (build_config makes it from
    the artifacts; render and the reference read it).
    """

    system: str
    sample_time_us: int
    ids_sample_last: bool
    anchor: int
    signals: list[SignalLayout]
    loops: list[Loop]
    context: ContextModel | None
    warmup: int  # the longest start (time-varying filters): IDS_STATUS_WARMUP until then
    lead: int
    pattern_window: int
    context_band: float
    rows: list[dict]  # localization.json's rows: pattern (bits in its "signals" order), attack, target, class
    flag_names: list[str]
    localized: bool = True  # False: built without a localization table (alarms reported with their residuals only)
    can: bool = True  # False: a system without CAN (no DBC): samples only, no ids_on_frame
    inputs_sha256: dict[str, str] = field(default_factory=dict)
    version: str = __version__
    numeric: str = "float"  # "fixed": every value in counts (scaling.fixed_config)
    width: int = 16  # fixed point: bits of a count (int16, or int32 where int16 cannot resolve a residual)
    context_exp: list[int] = field(default_factory=list)  # fixed point: the context model's state exponents
    ranges: IdsRanges | None = field(default=None, repr=False, compare=False)  # what fixed point is sized on
    sampled_before: list[tuple[int, int]] = field(default_factory=list)  # (signal, reference): frameclock.sampled_before
    unsure_after_anchor: list[int] = field(default_factory=list)  # frameclock.unsure_after_anchor
    resampled: list[int] = field(default_factory=list)  # signals interpolated at each sample's instant (frameclock.interpolated)
    timing: list[MessageTiming] = field(default_factory=list)  # the timing residuals' messages (toolchain.timing)
    max_bus_errors: int | None = None  # error frames a sample's window may hold (None: not judged)
    timing_targets: list[str] = field(default_factory=list)  # per timing message, its alarm's target (timing.sender_roles)

    def pair_messages(self) -> list[list[int]]:
        """Per row, per (target, class) pair: the monitored messages (bit j: timing message j)
        whose timing alarm narrows the row to that pair (timing.narrowed_pair): those sent by its
        target, for an external pair of a row that several pairs share; 0 otherwise."""
        return [[sum(1 << j for j, t in enumerate(self.timing_targets) if t == target)
                 if klass == "external" and len(r["pairs"]) > 1 else 0 for target, klass in r["pairs"]]
                for r in self.rows]

    @property
    def patterns(self) -> list[list[int]]:
        """The localization table's patterns, row by row, in table order."""
        return [list(r["pattern"]) for r in self.rows]

    def signals_read(self, lp: Loop) -> int:
        """Bit i set: loop `lp`'s filter reads signal i (its inputs and outputs, and the context
        indicator's signals when its filter takes the context). A sample where one of these is
        missing or out of range is coasted through by this loop; the other loops judge it."""
        read = set(lp.inputs) | set(lp.outputs)
        takes_context = lp.kind == "scheduled" or lp.input_form != "plain" or lp.on_context
        if takes_context and self.context is not None:
            read |= {self.context.signal, self.context.input}
        return sum(1 << i for i in read)

    def signals_measured(self, lp: Loop) -> int:
        """Bit i set: signal i is one of the loop's outputs (what its residual compares). A loop
        whose output is missing coasts; one whose input is missing but predicted steps on the
        prediction and learns nothing."""
        return sum(1 << i for i in set(lp.outputs))

    def predicts(self, lp: Loop) -> bool:
        """Whether the loop stands in for its output when that is missing: the controller
        replica, whose command is the plant loops' input (a lost command frame)."""
        return lp.kind == "saturating"

    @property
    def depth(self) -> int:
        """Samples the delay line holds before the newest: the longest decision latency."""
        return max([self.lead] + [lp.schedule.confirm_lead for lp in self.loops])

    @property
    def max_change_window(self) -> int:
        """The longest change window of a scheduled loop (1 without one): the C's history size."""
        return max([lp.schedule.change_window for lp in self.loops] + [1])


def _layouts(system: SystemDescription, ranges: IdsRanges) -> list[SignalLayout]:
    """Each signal's frame layout (the DBC's), its valid range and jump limit. A system without
    CAN has no layout: its signals' ranges are their declared `range`, unbounded without one."""
    codec = SignalCodec(system) if system.dbc_path is not None else None
    out = []
    for name, sig in system.signals.items():
        step = ranges.signals[name][1]
        jump = JUMP_MARGIN * step if step is not None else float("inf")
        if codec is None:
            lo, hi = sig.valid_range if sig.valid_range is not None else (-np.inf, np.inf)
            out.append(SignalLayout(name, 0, 0, 0, 0, False, True, 1.0, 0.0, float(lo), float(hi), jump))
            continue
        msg = codec.messages[codec.signal_key(name)]
        s = msg.get_signal_by_name(sig.dbc_signal)
        lo = s.minimum if s.minimum is not None else -np.inf
        hi = s.maximum if s.maximum is not None else np.inf
        out.append(SignalLayout(name, sig.can_id, msg.length, s.start, s.length, s.byte_order == "big_endian",
                                s.is_signed, float(s.scale), float(s.offset), float(lo), float(hi), jump,
                                bool(msg.is_extended_frame), bool(msg.is_fd)))
    return out


def _f32(value: float) -> float:
    """A parameter as the float32 the ECU holds."""
    return float(F32(value))


def _loop(det: Detector, entry: dict, index: dict[str, int]) -> Loop:
    model = det.model
    f = det.filt
    common = dict(name=det.name, inputs=[index[s] for s in model.inputs], error_input=model.input_transform == "error",
                  outputs=[index[o] for o in model.outputs], A=f32(f.A), B=f32(f.B), C=f32(f.C), D=f32(f.D), K=f32(f.K),
                  offset=f32(model.output_offset), sigma_inv=f32(f.Sigma_inv),
                  whiten=f32(np.linalg.cholesky(f.Sigma_inv).T) if f.dof > 1 else None)
    form = {"adaptive": "scaled", "additive": "additive"}.get(det.signal_model, "plain")
    amap = det.adaptive_map or {}
    loop = Loop(kind="steady", input_form=form, **common,
                slope=float(F32(amap.get("slope", 0.0))), intercept=float(F32(amap.get("intercept", 1.0))))
    loop.threshold = det.threshold.mapped(_f32)
    loop.window = det.window
    loop.window_weights = [float(F32(w)) for w in det.window_weights]
    if det.regime is not None:
        loop.regime = det.regime.mapped(_f32, _f32, _f32)
        loop.regime_signal = index[det.regime.signal]
    if det.replica is not None:
        if f.dof != 1:
            raise ValueError(f"loop {det.name!r}: the saturation-aware controller replica handles one command")
        loop.kind = "saturating"
        loop.replica = det.replica.mapped(_f32)
        K, sigmas = resync_schedule(f.A, f.C[0], f.Q, float(f.R[0, 0]), float(f.Sigma[0, 0]), det.name)
        loop.sched_K, loop.sched_sinv = f32(K), f32(1.0 / sigmas)
    else:  # the filter starts from an unknown state (a replica's start is its resynchronization)
        gains, norms = det.start()
        loop.boot_K, loop.boot_N = f32(gains), f32(norms)
    if det.replica is None and det.load_filt is not None:
        loop.kind = "scheduled"
        loop.K_load = f32(det.load_filt.K)
        loop.to_nominal = f32(np.linalg.cholesky(f.Sigma) @ np.linalg.inv(np.linalg.cholesky(det.load_filt.Sigma)))
        loop.level = float(F32(np.sqrt(det.threshold.g * float(f.Sigma[0, 0]))))
        loop.schedule = det.schedule.mapped(_f32, _f32)
    return loop


def on_context_model(lp: Loop, ctx: ContextModel | None) -> bool:
    """Whether a loop is the context model with a gain: same input, output, A, B, C, D and offset,
    a plain input and a signed indicator (c is then its open-loop residual)."""
    if ctx is None or ctx.magnitude or lp.kind != "steady" or lp.input_form != "plain" or lp.error_input:
        return False
    if lp.inputs != [ctx.input] or lp.outputs != [ctx.signal] or F32(lp.offset[0]) != F32(ctx.offset):
        return False
    return all(np.array_equal(np.asarray(a, F32), np.asarray(b, F32))
               for a, b in ((lp.A, ctx.A), (lp.B, ctx.B), (lp.C, ctx.C), (lp.D, ctx.D)))


def build_config(system: SystemDescription, calibration: str | Path, model: str | Path,
                 localization: str | Path | None) -> IdsConfig:
    """The ECU's configuration from the artifacts alone (no training log is read); every input is
    checked to be of this system. Without a localization (None) the IDS detects only: its alarms
    carry their residuals, not localized."""
    model_data = load_model(model, system)
    detectors = load_detectors(calibration, system, model_data)
    cal = read_artifact(calibration, system, "calibration", "run `idtool calibrate` first")
    check_made_from(calibration, cal, "model_sha256", model, "model.json", "calibrate")
    loc = None
    if localization is not None:
        loc = read_artifact(localization, system, "localization", "run `idtool localize` first")
        check_made_from(localization, loc, "calibration_sha256", calibration, "calibration.json", "localize")
    hashes = {display_path(p): sha256_of(p) for p in (calibration, model, localization, system.path) if p is not None}
    return assemble_config(system, model_data, detectors, cal, loc, IdsRanges.from_json(cal["ids_ranges"]), hashes,
                           localization)


def assemble_config(system: SystemDescription, model_data: dict, detectors: dict[str, Detector], cal: dict,
                    loc: dict | None, ranges: IdsRanges, inputs_sha256: dict[str, str] | None = None,
                    localization: str | Path | None = None) -> IdsConfig:
    """The configuration of read (or, in calibrate, just made) artifacts: `cal` is calibration.json
    as a dict, `loc` localization.json's (None: detection only)."""
    names = list(system.signals)
    index = {n: i for i, n in enumerate(names)}
    loops = [_loop(det, cal["detectors"][name], index) for name, det in detectors.items()]
    ctx_name = context_loop(system)
    context = None
    if system.roles.context:
        if ctx_name is None:
            raise ValueError("codegen needs a context model loop for the context indicator")
        m = StateSpaceModel.from_json(model_data["models"][ctx_name])
        context = ContextModel(index[system.roles.context[0]], index[m.inputs[0]], f32(m.A), f32(m.B), f32(m.C),
                               f32(m.D), float(F32(m.output_offset[0])), either_way(system),
                               None if (x0 := equilibrium(m.A, m.B)) is None else f32(x0))
    for lp in loops:
        lp.on_context = on_context_model(lp, context)
    expected = [f"r_{lp.name}" for lp in loops] + ([f"{system.roles.context[0]}_context"] if context else [])
    localized = loc is not None
    if loc is not None:
        check_localization(localization, loc, expected)
    else:
        loc = {"pattern_window_samples": PATTERN_WINDOW, "rows": []}
    band = loc.get("context_band")
    messages = messages_of(cal)
    return IdsConfig(
        system=system.name, sample_time_us=int(round(system.sample_time * 1e6)),
        ids_sample_last=system.platform.ids_sample == "last", anchor=index[system.roles.sample_anchor],
        signals=_layouts(system, ranges), loops=loops, context=context,
        warmup=max(len(lp.sched_K if lp.kind == 'saturating' else lp.boot_K) for lp in loops),
        lead=max([lp.schedule.lead for lp in loops] + [0]), pattern_window=int(loc["pattern_window_samples"]),
        context_band=float(F32(band if band is not None else np.inf)),
        rows=loc["rows"] + loc.get("fallback_rows", []),  # the lookup's: observed rows, then the fallback ones
        flag_names=expected, localized=localized, can=system.dbc_path is not None,
        inputs_sha256=dict(inputs_sha256 or {}), ranges=ranges,
        sampled_before=[(index[n], index[r]) for n, r in sampled_before(system).items()],
        unsure_after_anchor=[index[n] for n in unsure_after_anchor(system)],
        resampled=[index[n] for n in interpolated(system)],
        timing=messages, max_bus_errors=max_bus_errors_of(cal), timing_targets=sender_roles(system, messages))
