"""How far a stealthy attacker gets against each detector option (toolchain.assess.worst_bound):
what calibrate prints beside each option's false alarms and delays, the comparison of the
paper's detectors with idtool's at the same false-alarm target, and `--choose-by impact`.

A plant loop's option is judged inside the whole IDS: the other loops keep their detectors, so
the bound is what the attacker reaches with that option in place. The bound is taken at one
horizon (IMPACT_HORIZON by default), noise-free, at the largest context the load logs show.
"""

from __future__ import annotations

import numpy as np

from ..assess import cusum_threshold, worst_bound
from ..detectors.detector import Detector, baseline_detector
from ..system import SystemDescription

__all__ = ["IMPACT_HORIZON", "IMPACT_TIE", "PAPER_OPTIONS", "comparison", "impact_choice", "option_bounds"]

IMPACT_TIE = 1e-3  # relative: bounds closer than this are the solver's rounding of one bound
IMPACT_HORIZON = 10.0  # s: the DC motor's bounds level off within it (docs/assess.md)
# the paper's context-aware methods, as (estimation, threshold) options of a plant loop
PAPER_OPTIONS = {("adaptive", "fixed"): "the paper's adaptive estimation",
                 ("fixed", "adaptive"): "the paper's adaptive thresholding"}


def _bound(system, monitoring, detectors, samples, context, cusum_h=None) -> dict:
    return worst_bound(system, monitoring, detectors, samples, 0.0, context, cusum_h)


def option_bounds(system: SystemDescription, detectors: dict[str, Detector], options: dict[str, list],
                  samples: int, context: float | None) -> None:
    """Adds to each scored option of a loop with a choice (`options`: loop -> [(detector,
    score)]) its "stealthy_bound": the worst bound over the attack points, the other loops at
    their chosen detectors (the CUSUM on top is in the comparison: twice the solve time for
    every option)."""
    for name, evaluated in options.items():
        if len(evaluated) < 2:
            continue
        for det, score in evaluated:
            worst = _bound(system, {**detectors, name: det}, detectors, samples, context)
            score["stealthy_bound"] = {"bound": worst["bound"], "point": worst["point"], "signal": worst["signal"],
                                       "horizon_s": samples * system.sample_time}


def comparison(system: SystemDescription, detectors: dict[str, Detector], options: dict[str, list], pfa: float,
               samples: int, context: float | None) -> dict:
    """The bound, at the same false-alarm target, of the paper's plant-only fixed-threshold
    baseline, of the paper's full method (adaptive estimation, adaptive thresholding: the plant
    loop's option, with every other loop as chosen, the untrusted controller monitored), and of
    idtool's chosen detectors, each without and with the CUSUM on the plant residuals."""
    plant = system.loops_by_kind()["plant"]
    h = cusum_threshold(pfa)
    sets = [("the paper's baseline: the plant residual alone, fixed B, chi-square threshold",
             {plant: baseline_detector(detectors[plant], pfa)})]
    for det, score in options.get(plant, []):
        label = PAPER_OPTIONS.get((score["estimation"], score["threshold"]))
        if label is not None:
            sets.append((f"{label} ({plant} loop), with the controller and the other loops monitored",
                         {**detectors, plant: det}))
    sets.append(("idtool's chosen detectors", detectors))
    rows = []
    for label, monitoring in sets:
        plain = _bound(system, monitoring, detectors, samples, context)
        stacked = _bound(system, monitoring, detectors, samples, context, h)
        rows.append({"detectors": label, "bound": plain["bound"], "with_cusum": stacked["bound"],
                     "point": plain["point"], "signal": plain["signal"]})
    return {"output": system.roles.plant_outputs[0], "horizon_s": samples * system.sample_time,
            "margin": 0.0, "worst_context": context, "cusum_h": h, "rows": rows}


def impact_choice(evaluated: list, pfa: float, current=None):
    """`--choose-by impact`: among a loop's options that detect the simulated S2 and S3 and
    raise no more false alarms under load than the target, the one with the smallest stealthy
    bound; bounds within IMPACT_TIE of the smallest are a tie, which the `current` choice (the
    default's detector) wins, else the first in order (None: no option qualifies)."""
    def meets(score):
        return (all(score.get(f"{k}_detected", True) for k in ("S2", "S3"))
                and score.get("load_false_alarm_rate", 0.0) <= pfa and "stealthy_bound" in score)

    def bound(e):
        value = e[1]["stealthy_bound"]["bound"]
        return np.inf if value is None else value

    eligible = [e for e in evaluated if meets(e[1])]
    if not eligible:
        return None
    least = min(bound(e) for e in eligible)
    tied = [e for e in eligible if bound(e) <= least * (1 + IMPACT_TIE) + 1e-12]
    return next((e for e in tied if e[0] is current), tied[0])
