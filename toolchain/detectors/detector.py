"""A detector: what the IDS runs for one loop, in batch over whole logs (calibrate and localize
judge options and campaigns with it); toolchain/codegen/reference.py is its per-sample form, the
ECU's, and templates/loops/ its C.

Its kind follows from its parameters: a controller loop with a Replica is the saturating
replica (replica.py); a plant loop with a load filter is scheduled (its rules: params.Schedule);
otherwise the steady filter (kalman.py), with its input model (fixed B, B(c), c as an input, or a
disturbance state).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from ..errors import InputError
from ..ident.lti import StateSpaceModel
from ..system import SystemDescription, measured_signals
from . import scheduled
from .base import Threshold, gaussian_threshold
from .kalman import (
    SteadyStateFilter,
    as_columns,
    booted_residuals_batch,
    scheduled_residuals_batch,
    start_covariance,
    steady_state,
)
from .regime import Regime
from .replica import Replica, resync_schedule, saturating_residuals_batch
from .scheduled import Schedule

__all__ = ["Detector", "LoopData", "baseline_detector", "coasted", "decision_latency", "detector_json",
           "generating_loops", "longest_warmup", "output_aligned"]


@dataclass
class LoopData:
    """A loop's signals over several logs, one array per log: inputs u, outputs y, the context
    indicator c (None without one) and the samples where a value was missing.
    """

    u: list[np.ndarray]
    y: list[np.ndarray]
    c: list[np.ndarray | None]
    # per log, True where a signal the loop reads was missing (a lost frame, its value filled):
    # the ECU's loop coasts there, so the batch residual is 0 (None: nothing missing)
    lost: list[np.ndarray | None] = field(default_factory=list)

    def runs(self):
        """(u, y, c, lost) of each log."""
        return zip(self.u, self.y, self.c, self.lost or [None] * len(self.u))


@dataclass
class Detector:
    """What the IDS runs for one loop; `residual_power` is the Python reference of the C."""

    name: str
    model: StateSpaceModel
    filt: SteadyStateFilter
    # "fixed", "adaptive" (the paper's B(c)), "additive" (c as an extra input), "disturbance"
    # (a random-walk output disturbance state), "scheduled" / "adaptive-scheduled" (fixed B or
    # B(c), with the gain of a larger Q where the context says load: load_filt, schedule)
    estimation: str
    adaptive_map: dict | None
    threshold: Threshold  # g, or adaptive g = a * max(c, c0) + g (never below the nominal threshold)
    context: str | None = None
    # controller loops: the replica that knows its command saturates, with the residual magnitude
    # the command's rounding explains (one LSB: the sample's own rounding and the one the replica's
    # state absorbed while the command stood still, half an LSB each); None: a plant loop
    replica: Replica | None = None
    load_filt: SteadyStateFilter | None = None  # scheduled estimation: the filter in load context
    schedule: Schedule = field(default_factory=Schedule)  # ... and the rules for where it runs (all 0: not scheduled)
    # the statistic is the sum of the last `window` residual powers (chi-square with window x dof
    # degrees of freedom): a bias that builds over a few samples crosses sooner
    window: int = 1
    # a matched window (one output): the statistic is (w . r[k-window+1..k])^2 / Sigma with these
    # unit-norm weights, oldest first (kalman.step_signature: the shape of a step on the loop's first
    # input), chi-square with 1 degree of freedom; empty: the sum of powers above
    window_weights: tuple[float, ...] = ()
    # the context-blind tuning (fixed B, nominal logs) where this detector's own Q came from
    # nominal and load logs together: what the paper's baseline runs (localize)
    nominal_tuning: tuple[np.ndarray, np.ndarray] | None = None
    # the state covariance its filter starts from (kalman.start_covariance; None: the default
    # unknown state, as a controller replica's resynchronization starts)
    start_covariance: np.ndarray | None = None
    # where the relation does not hold as elsewhere (a dead zone, an input at its limit): there
    # the threshold is at least the regime's, elsewhere `threshold` (regime.py); None: no regime
    regime: Regime | None = None

    def regime_values(self, u: np.ndarray, y: np.ndarray) -> np.ndarray:
        """The regime's signal in one run, from the loop's own inputs and outputs."""
        name = self.regime.signal
        if name in self.model.outputs:
            return as_columns(y)[:, self.model.outputs.index(name)]
        return as_columns(u)[:, self.model.inputs.index(name)]

    def regime_mask(self, u: np.ndarray, y: np.ndarray, lost: np.ndarray | None = None) -> np.ndarray | None:
        """Where one run's samples are judged against the regime's threshold (None: no regime)."""
        if self.regime is None:
            return None
        return self.regime.mask(self.regime_values(u, y), lost)

    def load_context(self, c: np.ndarray, r_nominal: np.ndarray | None = None, lead: int | None = None) -> np.ndarray:
        """Where a scheduled detector runs its load gain (load_context_parts)."""
        return self.load_context_parts(c, r_nominal, lead)[1]

    def load_context_parts(self, c: np.ndarray, r_nominal: np.ndarray | None = None,
                           lead: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(context, load context) of a scheduled detector (scheduled.load_context_parts)."""
        return scheduled.load_context_parts(self, c, r_nominal, lead)

    def fixed_b_residuals(self, u: np.ndarray, y: np.ndarray) -> np.ndarray:
        """The nominal filter's residuals with the model's own B (no adaptation): how far the
        output is from what the commands alone explain, whose sign tells a load (always below)
        from what pushes the output the other way."""
        return booted_residuals_batch(self.filt, [u], [y], self.model.output_offset, self.start())[0]

    @property
    def signal_model(self) -> str:
        """The estimation without its gain schedule: what the matrices and the input are."""
        return {"scheduled": "fixed", "adaptive-scheduled": "adaptive"}.get(self.estimation, self.estimation)

    def input_signal(self, u: np.ndarray, c: np.ndarray | None) -> np.ndarray:
        """u as the filter's model takes it: scaled by B(c) in adaptive estimation, else u."""
        if self.signal_model == "adaptive" and c is not None:
            return u * (self.adaptive_map["slope"] * c + self.adaptive_map["intercept"])
        return u

    def matrices(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(A, B, C, D) the filter runs: the additive form adds the context indicator as an
        input; the disturbance form adds a random-walk output disturbance state (it tracks what
        the model misses, a load among it, and lets a sudden change through)."""
        A, B, C, D = self.model.A, self.model.B, self.model.C, self.model.D
        if self.estimation == "additive":
            gain = np.zeros((A.shape[0], 1))
            gain[0, 0] = self.adaptive_map["additive"]
            return A, np.hstack([B, gain]), C, np.hstack([D, np.zeros((D.shape[0], 1))])
        if self.estimation == "disturbance":
            n, p = A.shape[0], C.shape[0]
            A2 = np.block([[A, np.zeros((n, p))], [np.zeros((p, n)), np.eye(p)]])
            return A2, np.vstack([B, np.zeros((p, B.shape[1]))]), np.hstack([C, np.eye(p)]), D
        return A, B, C, D

    def filter_input(self, u: np.ndarray, c: np.ndarray | None, loaded: np.ndarray | None = None) -> np.ndarray:
        """The input the filter is driven by: u, u scaled by B(c), or [u, c]. The scheduled form
        of adaptive estimation takes B(c) only where the context is load (`loaded`; nowhere
        when not given) and B(0) elsewhere: in nominal context c is sensor noise, which B(c)
        would feed into the prediction."""
        if self.estimation == "additive":
            return np.column_stack([u, c])
        if self.estimation == "adaptive-scheduled" and c is not None:
            c = np.where(loaded, c, 0.0) if loaded is not None else np.zeros_like(c)
        return self.input_signal(u, c)

    def residuals(self, u: np.ndarray, y: np.ndarray, c: np.ndarray | None, lost: np.ndarray | None = None
                  ) -> np.ndarray:
        """One log's residuals (residuals_batch of one run)."""
        return self.residuals_batch([u], [y], [c], [lost])[0]

    def residuals_batch(self, us: list[np.ndarray], ys: list[np.ndarray], cs: list[np.ndarray | None],
                        losts: list[np.ndarray | None] | None = None) -> list[np.ndarray]:
        """Residuals of several runs (u, y, c per run; of any lengths): the time-varying filters'
        per-sample recursions run once for all of them (a Monte Carlo campaign's cost). `losts`:
        per run, where a signal the loop reads was missing; the residual is 0 there, as the ECU's
        coasting loop gives (a controller replica resynchronizes after it, as after a saturation)."""
        if self.replica is not None:
            return self._saturating_batch(us, ys, 0.0, losts)
        if self.load_filt is not None and cs[0] is not None:
            return self.scheduled_batch(us, ys, cs, self.schedule.lead, losts)[0]
        return coasted(booted_residuals_batch(self.filt, [self.filter_input(u, c) for u, c in zip(us, cs)], ys,
                                              self.model.output_offset, self.start()), losts)

    def scheduled_batch(self, us, ys, cs, lead: int, losts=None
                         ) -> tuple[list[np.ndarray], list[tuple[np.ndarray, np.ndarray]]]:
        """A scheduled detector's residuals and load_context_parts, its load context decided
        `lead` samples late."""
        parts = [self.load_context_parts(c, self.fixed_b_residuals(u, y) if self.schedule.load_sign else None, lead)
                 for u, y, c in zip(us, ys, cs)]
        loaded = [m for _, m in parts]
        inputs = _padded([as_columns(self.filter_input(u, c, m)) for u, c, m in zip(us, cs, loaded)])
        r = scheduled_residuals_batch(self.filt, self.load_filt, inputs, _padded([as_columns(y) for y in ys]),
                                      self.model.output_offset, _padded(loaded), self.start())
        return coasted([r_i[:len(y)] for r_i, y in zip(r, ys)], losts), parts

    def residual_power(self, u, y, c, lost=None) -> np.ndarray:
        """The statistic the threshold judges (statistic)."""
        return self.statistic(self.judged_residuals_batch([u], [y], [c], [lost])[0])

    def judged_residuals_batch(self, us, ys, cs, losts=None) -> list[np.ndarray]:
        """The residuals the statistic judges: residuals_batch, a controller's beyond its rounding
        deadband (the raw residual less the deadband toward 0, then scaled as saturating_residuals
        scales it)."""
        if self.replica is not None and self.replica.rounding_deadband:
            return self._saturating_batch(us, ys, self.replica.rounding_deadband, losts)
        return self.residuals_batch(us, ys, cs, losts)

    def _saturating_batch(self, us, ys, deadband: float, losts=None) -> list[np.ndarray]:
        errors = _padded([as_columns(u) for u in us])
        lost = None if not losts or all(x is None for x in losts) else _padded(
            [np.zeros(len(u), bool) if x is None else x for u, x in zip(us, losts)])
        r = saturating_residuals_batch(self.filt, errors, _padded([np.ravel(y) for y in ys]),
                                       self.replica.command_limits, deadband, lost)
        return [r_i[:len(u)] for r_i, u in zip(r, us)]

    def statistic(self, r: np.ndarray) -> np.ndarray:
        """r' Sigma^-1 r summed over the window, or the matched window's power."""
        if self.window_weights:
            return self.filt.power(self.matched(r))
        return self.windowed(self.filt.power(r))

    def matched(self, r: np.ndarray) -> np.ndarray:
        """w_0 r[k - W + 1] + ... + w_{W-1} r[k] (before the first sample: 0), oldest first as the ECU adds."""
        r = np.asarray(r, float).reshape(len(r), -1)[:, 0]
        w = self.window_weights
        W = len(w)
        out = np.zeros_like(r)
        for j in range(W):
            lag = W - 1 - j
            out[lag:] += w[j] * r[:len(r) - lag]
        return out[:, None]

    def windowed(self, z: np.ndarray) -> np.ndarray:
        """z[k] + ... + z[k - window + 1] (the first samples sum what there is), oldest first."""
        if self.window == 1:
            return z
        out = np.zeros_like(z)
        for lag in range(self.window - 1, -1, -1):  # oldest first, as the ECU adds them
            out[lag:] += z[:len(z) - lag]
        return out

    @property
    def statistic_dof(self) -> int:
        """Degrees of freedom of the chi-square the statistic follows under nominal operation."""
        return 1 if self.window_weights else self.filt.dof * self.window

    def thresholds(self, c: np.ndarray | None, n: int, in_regime: np.ndarray | None = None) -> np.ndarray:
        """The threshold at each of n samples of context c (Threshold.values), at least the
        regime's where `in_regime` (regime_mask) says so."""
        g = self.threshold.values(c, n)
        if in_regime is not None:
            g = np.where(in_regime[:n], np.maximum(g, self.regime.g), g)
        return g

    def alarms(self, u, y, c, lost=None) -> np.ndarray:
        """One log's alarms, indexed by the sample judged (alarms_batch of one run)."""
        return self.alarms_batch([u], [y], [c], [lost])[0]

    def alarms_batch(self, us, ys, cs, losts=None) -> list[np.ndarray]:
        """alarms of several runs (residuals_batch), as the IDS reports them: at
        index k, what it reports when it judges sample k at the schedule's lead. With confirm_lead,
        an alarm pointing the load's way is reported confirm_lead - lead samples later
        (at the index of the sample judged then), from the filter copy that decided its load
        context that late."""
        if self.load_filt is None or cs[0] is None or not (self.schedule.confirm_lead or self.schedule.saturation_guard):
            out = []
            for r, u, y, c, lost in zip(self.judged_residuals_batch(us, ys, cs, losts), us, ys, cs,
                                        losts or [None] * len(us)):
                z = self.statistic(r)
                out.append(z > self.thresholds(c, len(z), self.regime_mask(u, y, lost)))
            return out
        fast = self._judged_batch(us, ys, cs, self.schedule.lead, losts)
        if not self.schedule.confirm_lead:
            return [z > self.thresholds(c, len(z)) for (z, _), c in zip(fast, cs)]
        late = self.schedule.confirm_lead - self.schedule.lead
        out = []
        confirmed = self._judged_batch(us, ys, cs, self.schedule.confirm_lead, losts)
        for (z, deferred), (z_c, deferred_c), c in zip(fast, confirmed, cs):
            g = self.thresholds(c, len(z))  # each copy's decision against its own sample's threshold
            alarm = (z > g) & ~deferred
            alarm[late:] |= ((z_c > g) & deferred_c)[:len(z) - late]
            out.append(alarm)
        return out

    @property
    def warmup_samples(self) -> int:
        """The samples its filter runs time-varying after the IDS starts (kalman.time_varying_start;
        a controller replica's start is its resynchronization): judged all the same, on the chi-square scale."""
        if self.replica is not None:
            f = self.filt
            return len(resync_schedule(f.A, f.C[0], f.Q, float(f.R[0, 0]), float(f.Sigma[0, 0]), self.name)[0])
        return len(self.start()[0])

    def start(self) -> tuple[np.ndarray, np.ndarray]:
        """(gains K_j, normalizers N_j) of its filter's start (kalman.time_varying_start). A
        scheduled detector starts with its load filter's Q, its residuals on the nominal scale: a
        load the IDS boots into is then no alarm, and a nominal start only gives smaller residuals."""
        if self.load_filt is not None:
            return self.load_filt.start(self.start_covariance, self.filt.Sigma)
        return self.filt.start(self.start_covariance)

    def set_start(self, data: list[LoopData]) -> None:
        """Its start covariance from the states its filter takes on `data` (the calibration logs;
        kalman.start_covariance). A controller replica keeps its resynchronization's."""
        if self.replica is None:
            runs = [(self.filter_input(u, c), y) for d in data for u, y, c, _ in d.runs()]
            self.start_covariance = start_covariance(self.filt, runs, self.model.output_offset)

    @property
    def decision_lead(self) -> int:
        """Samples after sample k at which the IDS decides it: a scheduled detector's lead (its
        load context needs the context that far ahead), else 0."""
        return self.schedule.lead if self.load_filt is not None else 0

    def confirming(self) -> "Detector":
        """The copy of this detector that decides, confirm_lead samples late, the alarms that
        point the load's way: its residual_power is that copy's."""
        return replace(self, schedule=self.schedule.confirming())

    def _judged_batch(self, us, ys, cs, lead: int, losts=None) -> list[tuple[np.ndarray, np.ndarray]]:
        return scheduled.judged_batch(self, us, ys, cs, lead, losts)


def decision_latency(detectors: dict[str, Detector]) -> int:
    """The IDS's output latency: it reports at step n on sample n - this (the longest lead)."""
    return max(d.decision_lead for d in detectors.values())


def output_aligned(detectors: dict[str, Detector], alarms: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Each loop's alarms (indexed by the sample it judged) indexed as the IDS's output: a loop
    deciding at once reports sample j at step j, whose output index is j - decision_latency."""
    latency = decision_latency(detectors)
    out = {}
    for name, flags in alarms.items():
        shift = latency - detectors[name].decision_lead
        out[name] = np.concatenate([flags[shift:], np.zeros(shift, bool)]) if shift else flags
    return out


def coasted(rs: list[np.ndarray], losts: list[np.ndarray | None] | None) -> list[np.ndarray]:
    """Residuals with 0 where the run's loop coasts (a signal it reads missing), as the ECU gives."""
    if not losts:
        return rs
    return [r if lost is None else np.where(np.asarray(lost, bool).reshape(len(r), *([1] * (r.ndim - 1))), 0.0, r)
            for r, lost in zip(rs, losts)]


def _padded(runs: list[np.ndarray]) -> np.ndarray:
    """Runs of any length as one array, each zero-padded (False-padded) at its end: a causal
    recursion's outputs at a run's own samples never see the padding, so runs of several
    lengths (a drifting clock makes some a sample shorter) share one batch."""
    runs = [np.asarray(r) for r in runs]
    out = np.zeros((len(runs), max(len(r) for r in runs), *runs[0].shape[1:]), runs[0].dtype)
    for i, r in enumerate(runs):
        out[i, :len(r)] = r
    return out


def _estimation_json(d: "Detector") -> dict:
    """How the detector's model adapts: the filter matrices above already include it."""
    out = _signal_model_json(d)
    out["kind"] = d.estimation
    if d.load_filt is not None:
        f = d.load_filt
        out["schedule"] = {
            "context": d.context, **d.schedule.to_json(),
            "Q": f.Q, "K": f.K, "L": f.L, "P": f.P, "Sigma": f.Sigma,
            "form": "where c > c0 (load), from `lead` samples before (the residual at k is final at k + lead) "
                    "to `hold` samples after, the filter runs with gain K of this Q "
                    "(same A, B, C, D, R), the state carried over, and the residual is rescaled by "
                    "chol(Sigma_nominal) chol(Sigma)^-1; not, to the episode's end, from a sample where the nominal "
                    "filter's residual with the model's own B, r0, has load_sign * r0 < -sqrt(g Sigma_nominal) "
                    "(a deviation no load makes). With confirm_lead > 0 an alarm whose residual has load_sign * r >= 0 "
                    "in a load episode those rules have not cancelled is decided by a second copy of this filter "
                    "whose context runs from confirm_lead samples before, "
                    "and reported confirm_lead - lead samples later; with saturation_guard > 0 a copy raises no alarm "
                    "from a sample where its context is load and the input is at input_limits, or moved by more than "
                    "guard_step since the sample before (0 before the first), to saturation_guard samples after"}
    return out


def _signal_model_json(d: "Detector") -> dict:
    if d.signal_model == "fixed":
        return {"kind": "fixed"}
    if d.signal_model == "disturbance":
        return {"kind": "disturbance", "form": "model augmented with a random-walk output disturbance "
                                                "(the last state); C has a 1 for it"}
    amap = d.adaptive_map
    if d.signal_model == "additive":
        return {"kind": "additive", "context": d.context, "gain": amap["additive"],
                "form": "the context indicator is a second input, B[:, 1] = [gain, 0, ...]"}
    return {"kind": "adaptive", "context": d.context, "slope": amap["slope"], "intercept": amap["intercept"],
            "d": amap["d"], "e": amap["e"], "form": "u is scaled by (slope * c + intercept): B(c) = B0 (slope c + intercept)"}


def longest_warmup(detectors: dict[str, "Detector"]) -> int:
    """The longest of the detectors' starts (warmup_samples): where a run's start may still be
    judged by a time-varying filter (the ECU's IDS_STATUS_WARMUP)."""
    return max((d.warmup_samples for d in detectors.values()), default=0)


def detector_json(d: Detector) -> dict[str, Any]:
    """What calibration.json holds of a detector (artifact.load_detectors reads it back): its
    model's signals, its filter, threshold, estimation (with a schedule's rules and load filter),
    replica and statistic. calibrate adds its evidence beside it."""
    return {
        "inputs": d.model.inputs, "outputs": d.model.outputs, "input_transform": d.model.input_transform,
        "A": d.filt.A, "B": d.filt.B, "C": d.filt.C, "D": d.filt.D, "output_offset": d.model.output_offset,
        "Q": d.filt.Q, "R": d.filt.R, "K": d.filt.K, "L": d.filt.L, "P": d.filt.P,
        "Sigma": d.filt.Sigma, "Sigma_inv": d.filt.Sigma_inv, "dof": d.filt.dof,
        "threshold": d.threshold.to_json(d.context),
        "estimation": _estimation_json(d),
        **Replica.json_fields(d.replica),
        **({"regime": d.regime.to_json()} if d.regime is not None else {}),
        "window": d.window,
        "warmup_samples": d.warmup_samples,
        **({"start_covariance": d.start_covariance} if d.start_covariance is not None else {}),
        "warmup_form": "the filter starts from x = 0 with state covariance start_covariance (4 times the second "
                       "moment of the states it takes on the calibration logs, plus P; without it 1e6 mean(diag R) I): "
                       "for its first warmup_samples samples it runs time-varying, gain P C' Sigma_j^-1, its "
                       "residual scaled by chol(Sigma) chol(Sigma_j)^-1, so that the statistic is chi-square from "
                       "the first sample; then the steady filter",
        **({"window_weights": list(d.window_weights),
            "window_form": "statistic (w . [r(k-window+1) .. r(k)])^2 * Sigma_inv, chi-square with 1 "
                           "degree of freedom; w: the unit-norm innovations of a step on the first input"}
           if d.window_weights else {}),
        **({"baseline_tuning": {"Q": d.nominal_tuning[0], "R": d.nominal_tuning[1],
                                "why": "this detector's Q is tuned on nominal and load logs; the "
                                       "context-blind baseline keeps the nominal logs' (fixed/fixed option)"}}
           if d.nominal_tuning is not None else {}),
    }


def generating_loops(system: SystemDescription, detectors: dict[str, Detector]) -> dict[str, Detector]:
    """Each measured signal's generating loop: a plant or context loop that outputs it, the one
    that also reads measured signals generated before it where there is one, else one that reads
    commands only. The richest relation first: the DC motor's armature (pwm and speed -> current)
    carries a load's effect from one sensor to the other as the physics does (the speed's dip
    raises the current). What the model-based testbed simulates and `idtool assess` analyses.

    Raises
    ------
    InputError
        For a measured signal no plant or context loop outputs."""
    measured = measured_signals(system)
    out = {}
    for i, signal in enumerate(measured):
        candidates = [d for d in detectors.values()
                      if system.loops[d.name].kind in ("plant", "context") and signal in d.model.outputs]
        earlier = set(measured[:i])
        coupled = [d for d in candidates if set(d.model.inputs) & set(measured) and
                   set(d.model.inputs) & set(measured) <= earlier]
        plain = [d for d in candidates if not set(d.model.inputs) & set(measured)]
        chosen = (coupled or plain or candidates or [None])[0]
        if chosen is None:
            raise InputError(system.path, f"no plant or context loop outputs {signal!r}: the model-based testbed "
                                          "cannot generate it")
        out[signal] = chosen
    return out


def baseline_detector(plant: Detector, pfa: float) -> Detector:
    """What the paper calls the state of the art: the plant residual alone, with the model's
    fixed B and a fixed chi-square threshold; the controller is trusted (not monitored)."""
    A, B, C, D = plant.model.A, plant.model.B, plant.model.C, plant.model.D
    n = A.shape[0]
    Q, R = plant.nominal_tuning or (plant.filt.Q[:n, :n], plant.filt.R)  # the nominal logs' tuning
    filt = steady_state(A, B, C, D, Q, R)
    return Detector(plant.name, plant.model, filt, "fixed", None, Threshold("fixed", gaussian_threshold(pfa, filt.dof)),
                    context=plant.context)
