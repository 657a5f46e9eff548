"""The worst attack scenario of a localization's held-out quality, for the benchmark tables."""

from __future__ import annotations


def worst(quality: dict) -> dict:
    """Per figure (detection_rate, localization_accuracy): (scenario, value) of the worst attack
    scenario; false_alarms_per_hour: the most of any attack run; delays: (min, max) median delay."""
    attacks = {k: v for k, v in quality["scenarios"].items() if k not in ("nominal", "S1")}
    out = {}
    for key in ("detection_rate", "localization_accuracy"):
        name = min(attacks, key=lambda s: attacks[s][key] or 0)
        out[key] = (name, attacks[name][key] or 0)
    out["false_alarms_per_hour"] = max(v["false_alarms_per_hour"] for v in attacks.values())
    delays = [v["delay_median"] for v in attacks.values() if v["delay_median"] is not None]
    out["delays"] = (min(delays), max(delays))
    return out
