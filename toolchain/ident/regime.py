"""A plant loop identified without a regime's samples.

A regime (detectors/regime.py) is where a loop's relation does not hold as elsewhere: a wheel
sensor's dead zone at a crawl, a motor in its static friction. Fitted over them, a linear model
bends towards their structured error and fits the rest worse, and the noise calibrate then
measures is the bend's. So identify looks for one first: the model fitted on every sample is
simulated over the logs, and a place where a signal the loop reads sits (its floor, its ceiling,
a value it reads far more often than others: regime.regime_places) is a regime to leave out when
its samples' mean squared error is REGIME_ERROR_RATIO times the others'. The loop is then fitted
again on the stretches outside it (each at least MIN_PIECE samples; the HOLD samples after each
visit go too, the model's transient). model.json's report says which, with the error and fit
on either side; calibrate finds the regime again on its residuals and gives it its threshold.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from ..detectors.regime import Regime, regime_places
from ..logs import SampledLog
from ..system import Loop
from .lti import StateSpaceModel

__all__ = ["MIN_PIECE", "REGIME_ERROR_RATIO", "outside_pieces", "regime_to_exclude"]

REGIME_ERROR_RATIO = 10.0  # a place whose samples' mean squared error is this many times the others'
MIN_PIECE = 50  # samples of a stretch outside the regime that a refit takes (shorter ones are left out)
SETTLE = 0.01  # the samples after a visit that go too: until the model's slowest mode decays to this share
MAX_HOLD = 50


def _hold(model: StateSpaceModel) -> int:
    radius = float(np.max(np.abs(model.poles()))) if model.n_states else 0.0
    if not 0 < radius < 1:
        return MAX_HOLD
    return int(min(MAX_HOLD, np.ceil(np.log(SETTLE) / np.log(radius))))


def _errors(loop: Loop, model: StateSpaceModel, log: SampledLog) -> np.ndarray:
    """Per sample, the model's simulated output error over the log, each output over its own
    spread (the first hold samples, the zero state's transient, are NaN)."""
    t = log.samples
    u = t[list(model.inputs)].to_numpy(float)
    y = t[list(loop.outputs)].to_numpy(float)
    with np.errstate(all="ignore"):
        yhat = model.simulate(u)
        e = (y - yhat) / np.maximum(np.std(y, axis=0), 1e-12)
        out = np.sum(e ** 2, axis=1)
    out[:_hold(model)] = np.nan
    return out


def regime_to_exclude(loop: Loop, model: StateSpaceModel, logs: list[SampledLog]) -> dict | None:
    """The regime to leave out of the loop's fit, or None: among the places of the signals the
    loop reads, the one whose samples (with the hold after) hold the largest share of the model's
    squared error, where their mean squared error is at least REGIME_ERROR_RATIO times the
    others'. Returns its signal, low, high, hold, share and the two mean squared errors."""
    if loop.kind != "plant" or model.input_transform != "identity":
        return None
    e = np.concatenate([_errors(loop, model, log) for log in logs])
    judged = np.isfinite(e)  # (NaN: each log's first samples, or a model that diverged)
    if not judged.any():
        return None
    hold = _hold(model)
    best = None
    for name in list(loop.outputs) + list(loop.inputs):
        values = np.concatenate([log.samples[name].to_numpy(float) for log in logs])
        for low, high in regime_places(values):
            place = Regime(name, low, high, hold, 1.0)
            inside = np.concatenate([place.mask(log.samples[name].to_numpy(float)) for log in logs])
            if not (inside & judged).any() or not (~inside & judged).any():
                continue
            mse_in, mse_out = float(np.mean(e[inside & judged])), float(np.mean(e[~inside & judged]))
            share_of_error = float(np.sum(e[inside & judged]) / np.sum(e[judged]))
            if mse_in >= REGIME_ERROR_RATIO * mse_out and (best is None or share_of_error > best["share_of_error"]):
                best = {"signal": name, "low": low, "high": high, "hold": hold, "share": float(inside.mean()),
                        "mse_inside": mse_in, "mse_outside": mse_out, "share_of_error": share_of_error}
    return best


def outside_pieces(logs: list[SampledLog], regime: dict) -> list[SampledLog]:
    """The stretches of the logs outside the regime (and its hold), each of at least MIN_PIECE
    samples, as logs of their own (sources named by their sample range)."""
    pieces = []
    for log in logs:
        place = Regime(regime["signal"], regime["low"], regime["high"], regime["hold"], 1.0)
        keep = ~place.mask(log.samples[regime["signal"]].to_numpy(float))
        edges = np.flatnonzero(np.diff(np.concatenate([[0], keep.astype(np.int8), [0]])))
        for start, stop in zip(edges[::2], edges[1::2]):
            if stop - start >= MIN_PIECE:
                pieces.append(replace(log, source=Path(f"{log.source}[samples {start}-{stop - 1}]"),
                                      samples=log.samples.iloc[start:stop], frames=None,
                                      missing=None if log.missing is None else log.missing.iloc[start:stop]))
    return pieces
