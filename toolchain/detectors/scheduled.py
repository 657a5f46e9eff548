"""The scheduled detector (kind "scheduled"), defined here whole: its parameters (Schedule), its
batch rules and its per-sample reference (ScheduledStep); its C is templates/loops/scheduled.c.j2.

The scheduled filter: where the context says load, the filter runs the
gain of a larger Q; the direction rules end a load episode where the output moves a way no
load moves it; a confirming copy decides late the alarms that point the load's way; the
saturation guard drops alarms near a saturated input under load. `det` is the Detector
(detector.py) the batch functions are methods of.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any, Callable

import numpy as np

from .base import MAX_HOLD, MAX_LEAD, MAX_WINDOW, LoopState, deferred
from .kalman import as_columns

__all__ = ["FRAGMENT", "Schedule", "ScheduledStep", "judged_batch", "load_context_parts"]

FRAGMENT = "scheduled.c.j2"  # its C in templates/loops/: state fields, constants and functions


@dataclass(frozen=True)
class Schedule:
    """A scheduled detector's rules for its load gain (calibration.json's estimation.schedule,
    without the load filter's matrices). All zero: not scheduled.

    Where c > c0 (load), from `lead` samples before to `hold` after, the filter runs its load
    gain. With load_sign (+1 / -1, the way a load moves the output) a deviation the other way
    cancels the episode, and with change_window W so does a change against it over W samples
    while the context rises. With confirm_lead (> lead) an alarm pointing the load's way is
    decided by a copy whose context runs from confirm_lead samples before. With
    saturation_guard a copy raises no alarm from a sample in load context where the input is
    at input_limits, or moves by more than guard_step in one sample, to saturation_guard samples
    after."""

    c0: float = 0.0
    lead: int = 0
    hold: int = 0
    load_sign: int = 0
    change_window: int = 0
    confirm_lead: int = 0
    saturation_guard: int = 0
    guard_step: float = 0.0
    input_limits: tuple[float, float] | None = None

    def to_json(self) -> dict[str, Any]:
        """calibration.json's estimation.schedule, without the load filter's matrices."""
        return {"c0": self.c0, "lead": self.lead, "hold": self.hold, "load_sign": self.load_sign,
                "change_window": self.change_window, "confirm_lead": self.confirm_lead,
                "saturation_guard": self.saturation_guard, "guard_step": self.guard_step,
                "input_limits": list(self.input_limits) if self.input_limits else None}

    @classmethod
    def from_fields(cls, sch: Any) -> "Schedule":
        """The rules of calibration.json's estimation.schedule, checked against what the ECU's
        types hold (`sch`: a schema.Fields of it).

        Raises
        ------
        InputError
            Naming the artifact and the key."""
        c0 = sch.number("c0")
        hold = sch.integer("hold", 0, MAX_HOLD, why=" (the ECU's load age is 16 bits)")
        lead = sch.integer("lead", 0, MAX_LEAD, why=" (the ECU keeps 8 samples of context bits)")
        load_sign = sch.integer("load_sign", -1, 1)
        change_window = sch.integer("change_window", 0, MAX_WINDOW, why=" (the ECU's history index is 8 bits)")
        confirm = sch.integer("confirm_lead", 0, MAX_LEAD, default=0, why=" (the ECU keeps 8 samples of context bits)")
        if confirm and confirm <= lead:
            raise sch.fail("confirm_lead", f"must exceed lead ({lead}) or be 0, got {confirm}")
        guard = sch.integer("saturation_guard", 0, MAX_HOLD, default=0, why=" (the ECU's guard age is 16 bits)")
        step = sch.number("guard_step", lo=0.0, default=0.0)
        limits = None
        if sch.has("input_limits"):
            lim = sch.array("input_limits", (2,))
            if not lim[0] < lim[1]:
                raise sch.fail("input_limits", f"must be [low, high] with low < high, got {lim.tolist()}")
            limits = (float(lim[0]), float(lim[1]))
        elif guard:
            raise sch.fail("input_limits", "missing: saturation_guard judges the input against them")
        return cls(float(c0), lead, hold, load_sign, change_window, confirm, guard, float(step), limits)

    def mapped(self, context: Callable[[float], float], input_value: Callable[[float], float]) -> "Schedule":
        """The same rules with c0 through `context` and guard_step and input_limits through
        `input_value` (float32, or the context's and the loop's first input's counts)."""
        limits = self.input_limits
        return replace(self, c0=context(self.c0), guard_step=input_value(self.guard_step),
                       input_limits=(input_value(limits[0]), input_value(limits[1])) if limits else None)

    def confirming(self) -> "Schedule":
        """The confirming copy's rules: its context decided confirm_lead samples late."""
        return replace(self, lead=self.confirm_lead, confirm_lead=0)


def load_context_parts(det, c: np.ndarray, r_nominal: np.ndarray | None = None,
                       lead: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(context, load context): the samples the context alone calls load, and of them those the
    direction rules leave; where they differ, evidence no load makes cancelled the episode.

    Where a scheduled detector runs its load gain: c > c0, from `lead` samples
    before to `hold` after (the load's effect outlasts the context crossing back by
    the plant's settling) -- but not from the first sample of an episode at which the fixed-B
    residual (r_nominal, from fixed_b_residuals) deviates against the load's direction by more
    than the alarm level, until it moves back the load's way by as much or `hold`
    samples pass without such evidence: a load cannot do that (an actuator bias also draws more current but
    drives the output the other way; so does a sensor bias under load). `lead`: instead of
    the schedule's (the confirming copy of the filter, confirm_lead). With
    change_window W, also where, over W samples, that residual moves against the load's
    way by more than the alarm level while the context rises: a load that grows moves it
    with the load's way, one that shrinks lowers the context; an actuator bias appearing
    under load does neither."""
    loaded = c > det.schedule.c0
    k = np.arange(len(c))
    last = np.maximum.accumulate(np.where(loaded, k, -(10 ** 9)))
    following = np.minimum.accumulate(np.where(loaded, k, 10 ** 9)[::-1])[::-1]
    lead = det.schedule.lead if lead is None else lead
    context = (k - last <= det.schedule.hold) | (following - k <= lead)
    by_context = context.copy()
    if det.schedule.load_sign and r_nominal is not None:
        level = np.sqrt(det.threshold.g * float(det.filt.Sigma[0, 0]))
        r = det.schedule.load_sign * r_nominal[:, 0]
        opposing = r < -level
        restoring = np.zeros(len(r), bool)
        w = det.schedule.change_window
        if w:
            change = np.zeros(len(r))
            change[w:] = r[w:] - r[:-w]
            rising = np.zeros(len(r), bool)
            rising[w:] = c[w:] - c[:-w] > det.schedule.c0  # beyond the nominal band: not noise
            opposing |= (change < -level) & rising
            restoring = change > level  # back the load's way: what pushed against it is gone
        edges = np.flatnonzero(np.diff(np.concatenate([[0], context.astype(int), [0]])))
        for start, stop in zip(edges[::2], edges[1::2]):
            if not opposing[start:stop].any():
                continue
            cancelled, since = False, 0
            for k in range(start, stop):
                if opposing[k]:
                    cancelled, since = True, k
                elif cancelled and ((restoring[k] and r[k] >= -level) or k - since > det.schedule.hold):
                    cancelled = False
                context[k] = not cancelled
    return by_context, context


def judged_batch(det, us, ys, cs, lead: int, losts=None) -> list[tuple[np.ndarray, np.ndarray]]:
    """Per run: the residual powers of the filter copy deciding its load context `lead`
    samples late (0 where saturation_guard drops its decision), and where its decisions are
    the confirming copy's: the residual points the load's way and the context's load episode
    stands (where the direction rules cancelled it, the alarm follows from evidence no load
    makes)."""
    out = []
    rs, parts = det.scheduled_batch(us, ys, cs, lead, losts)
    for u, r, c, (by_context, loaded) in zip(us, rs, cs, parts):
        z = det.statistic(r)
        if det.schedule.saturation_guard:
            lo, hi = det.schedule.input_limits
            u0 = as_columns(u)[:, 0]
            k = np.arange(len(u0))
            kick = np.abs(np.diff(u0, prepend=0.0)) > det.schedule.guard_step if det.schedule.guard_step else False
            saturated = ((u0 <= lo) | (u0 >= hi) | kick) & loaded
            last = np.maximum.accumulate(np.where(saturated, k, -(10 ** 9)))
            z = np.where(k - last > det.schedule.saturation_guard, z, 0.0)
        out.append((z, (det.schedule.load_sign * r[:, 0] >= 0) & ~(by_context & ~loaded)))
    return out


class ScheduledStep:
    """The reference's scheduled filter: its load context (the step itself is SteadyStep's,
    with the scheduled branches), the saturation guard and the confirming copy's say in the
    alarm (templates/loops/scheduled.c.j2, parts 'judge' and the functions)."""

    def _kicked(self, lp, st: LoopState, u: list) -> bool:
        """Whether a guarded loop's input moved by more than guard_step since the sample before
        (a setpoint step's kick starts the guard too)."""
        a, sch = self.a, lp.schedule
        return bool(sch.saturation_guard and sch.guard_step) and a.abs(a.sub(u[0], st.u0_prev[0])) > a.value(sch.guard_step)

    def _age_guard(self, lp, st: LoopState, u: list, loaded: bool, kick: bool) -> None:
        """since_saturated: 0 at a sample in load context whose input is at input_limits (or
        kicked), else one sample older."""
        guarded = False
        if lp.schedule.saturation_guard and loaded:
            lo, hi = (self.a.value(v) for v in lp.schedule.input_limits)
            guarded = u[0] <= lo or u[0] >= hi or kick
        st.since_saturated = 0 if guarded else min(st.since_saturated + 1, 0xFFFF)

    def _guarded(self, lp, st: LoopState) -> bool:
        """Whether this copy's alarm is dropped: its input was at a limit (or kicked) in load
        context within saturation_guard samples."""
        return bool(lp.schedule.saturation_guard) and st.since_saturated <= lp.schedule.saturation_guard

    def _scheduled_alarm(self, i: int, lp, st: LoopState, n: int, alarm: bool) -> bool:
        """Loop i's alarm at step n: an alarm pointing the load's way is the confirming copy's to
        decide, confirm_lead samples late (judged on sample n - confirm_lead)."""
        if not lp.schedule.confirm_lead:
            return alarm
        alarm = alarm and not deferred(st)
        if n >= lp.schedule.confirm_lead:
            confirm = self.confirms[i]
            alarm_late = self._judge(i, lp, confirm, lp.schedule.confirm_lead, n - lp.schedule.confirm_lead)[1]
            alarm = alarm or (alarm_late and deferred(confirm))
        return alarm

    def _load_context(self, lp, st: LoopState, u: list, y, c, k: int, raw_ahead: list, learn: bool,
                      lead: int) -> bool:
        """Detector.load_context, decided causally at sample k with c known up to k + lead."""
        a = self.a
        st.x0 = self._matvec(lp.A, st.x0, lp.nominal_B, st.u0_prev)
        r0 = self._residual(lp, st.x0, u, y, lp.nominal_D)
        if learn:  # the start's gain while it lasts: the two filters start together (_filter moves it on)
            st.x0 = self._update(st.x0, lp.K if st.boot is None else lp.boot_K[st.boot], r0)
        r0 = self._started(lp, st.boot, r0)
        st.u0_prev = u
        if raw_ahead[0]:
            st.last_loaded = k
        context = (st.last_loaded is not None and k - st.last_loaded <= lp.schedule.hold) or any(raw_ahead[: lead + 1])
        rr = a.neg(r0[0]) if lp.schedule.load_sign < 0 else r0[0]  # the direction rules: one output only
        level = a.value(lp.level)
        w = lp.schedule.change_window
        opposing, restoring = bool(rr < a.neg(level)), False
        if w and len(st.rr_hist) >= w:
            change = a.sub(rr, st.rr_hist[-w])
            rising = bool(a.sub(c, st.c_hist[-w]) > a.value(lp.schedule.c0))
            opposing = opposing or (bool(change < a.neg(level)) and rising)
            restoring = bool(change > level)
        st.rr_hist.append(rr)
        st.c_hist.append(c)
        if len(st.rr_hist) > w:
            st.rr_hist.pop(0)
            st.c_hist.pop(0)
        if not lp.schedule.load_sign:
            st.in_context = context
            return context
        if context and not st.in_context:
            st.cancelled = False
        st.in_context = context
        if not context:
            return False
        if opposing:
            st.cancelled, st.since = True, k
        elif st.cancelled and ((restoring and rr >= a.neg(level)) or k - st.since > lp.schedule.hold):
            st.cancelled = False
        return not st.cancelled
