"""What the IDS's fixed limits are sized on, measured once from the calibration's logs.

calibrate calls `measure_ranges` on the detectors it just made and stores the result in
calibration.json's `ids_ranges` (config.IdsRanges), so that detect, monitor, replay and codegen
build the IDS from the artifacts alone: a gateway does not carry the training logs.
"""

from __future__ import annotations

import numpy as np

from ..detectors.detector import Detector
from ..logs import SampledLog
from ..system import SystemDescription
from .config import IdsRanges, assemble_config
from .reference import ReferenceIds

__all__ = ["measure_ranges"]


def _signal_ranges(system: SystemDescription, logs: list[SampledLog],
                   complete: list[np.ndarray]) -> dict[str, tuple[float, float | None]]:
    """Each signal's largest magnitude over `complete` (the logs that hold every signal, as
    arrays), and, for a measured signal (plant output, context), its largest step over every
    log that holds it."""
    names = list(system.signals)
    measured = set(system.roles.plant_outputs) | set(system.roles.context)
    out = {}
    for i, name in enumerate(names):
        seen = [float(np.nanmax(np.abs(s[:, i]))) for s in complete if np.isfinite(s[:, i]).any()]
        largest = max(seen + [0.0])
        step = None
        if name in measured:
            diffs = [np.abs(np.diff(log.samples[name].to_numpy(float))) for log in logs if name in log.samples]
            steps = [float(np.nanmax(d)) for d in diffs if np.isfinite(d).any()]
            step = max(steps) if steps else None
        out[name] = (largest, step)
    return out


def measure_ranges(system: SystemDescription, model_data: dict, detectors: dict[str, Detector], cal: dict,
                   logs: list[SampledLog]) -> IdsRanges:
    """The ranges of `logs` (the calibration's nominal and load logs) for the IDS that `cal`
    (calibration.json as a dict, without its ids_ranges) describes: the signals' first, then the
    states' from a float32 run of the reference IDS, whose jump limits come from the former."""
    names = list(system.signals)
    complete = [log.samples[names].to_numpy(float) for log in logs if all(n in log.samples for n in names)]
    signals = IdsRanges(_signal_ranges(system, logs, complete))
    if not complete:
        return signals
    cfg = assemble_config(system, model_data, detectors, cal, None, signals)
    xc = np.zeros(cfg.context.A.shape[0] if cfg.context else 0)
    xs = [np.zeros(lp.n) for lp in cfg.loops]
    vs = [0.0 for _ in cfg.loops]
    for samples in complete:
        ref = ReferenceIds(cfg, "float")
        for row in samples:
            ref.step(row)
            if len(xc):
                xc = np.maximum(xc, np.abs(np.asarray(ref.xc, float)))
            for i, st in enumerate(ref.loops):
                xs[i] = np.maximum(xs[i], np.abs(np.asarray(st.x, float)))
                vs[i] = max([vs[i]] + [abs(float(v)) for v in st.v_prev])
                for copy in (st, ref.confirms[i]):
                    if copy is not None and copy.x0:
                        xs[i] = np.maximum(xs[i], np.abs(np.asarray(copy.x0, float)))
                if ref.confirms[i] is not None:
                    xs[i] = np.maximum(xs[i], np.abs(np.asarray(ref.confirms[i].x, float)))
    return IdsRanges(signals.signals, tuple(float(v) for v in xc),
                     {lp.name: tuple(float(v) for v in x) for lp, x in zip(cfg.loops, xs)},
                     {lp.name: float(v) for lp, v in zip(cfg.loops, vs)})
