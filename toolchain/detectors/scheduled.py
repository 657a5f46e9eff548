"""The scheduled detector (kind "scheduled"): where the context says load, the filter runs the
gain of a larger Q; the direction rules end a load episode where the output moves a way no
load moves it; a confirming copy decides late the alarms that point the load's way; the
saturation guard drops alarms near a saturated input under load. Its parameters are
params.Schedule; its per-sample form is codegen/loops/scheduled.py, its C
templates/loops/scheduled.c.j2. `det` is the Detector (detector.py) these are methods of.
"""

from __future__ import annotations

import numpy as np

from .kalman import as_columns

__all__ = ["judged_batch", "load_context_parts"]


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
