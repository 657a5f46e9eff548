"""What the timing residuals (toolchain.timing) show for each scenario: the localization table's
timing column.

The campaign's runs are simulated in batches that form samples, not frames, so the timing
signature of each scenario comes from TIMING_RUNS runs of its own on the event testbed (the first
runs of the campaign's plan: the same seeds, magnitudes, windows and loads), whose frames go
through the IDS's FrameSampler: the (signal, kind) flags raised between the attack's start and
AFTERMATH samples after its end, and the samples flagged outside it (false timing alarms).
"""

from __future__ import annotations

from ..sampler import FrameSampler
from ..sim import simulate
from ..system import SystemDescription
from ..timing import KINDS, MessageTiming, flag_bit

__all__ = ["TIMING_RUNS", "row_timing", "timing_signatures"]

TIMING_RUNS = 2  # event-testbed runs per scenario


def _flags_of(system: SystemDescription, messages: list[MessageTiming], frames, period: float):
    """Per sample stepped: (its instant, the timing flags that went with it)."""
    samples = FrameSampler(system, messages).run((f.can_id, f.data, f.t_us * 1e-6) for f in frames)
    return [(s.timing_t if s.timing else s.t, s.timing) for s in samples]


def timing_signatures(system: SystemDescription, messages: list[MessageTiming], specs, scenario_of,
                      aftermath: int) -> dict:
    """{scenario: {"runs", "signature": {"<signal> <kind>": runs showing it}, "false_alarm_samples",
    "samples"}} over the first TIMING_RUNS specs of each scenario (scenario_of: a spec's testbed
    scenario, montecarlo.Evaluator's)."""
    period = system.sample_time
    out: dict[str, dict] = {}
    for spec in specs:
        entry = out.setdefault(spec.scenario, {"runs": 0, "signature": {}, "false_alarm_samples": 0, "samples": 0})
        if entry["runs"] >= TIMING_RUNS:
            continue
        scen = scenario_of(spec)
        run = simulate(system, scen, spec.duration, spec.seed)
        windows = [(a.start, a.stop + aftermath * period) for a in scen.attacks]
        seen = set()
        for t, flags in _flags_of(system, messages, run.frames, period):
            entry["samples"] += 1
            if not flags:
                continue
            if any(lo <= t < hi for lo, hi in windows):
                seen |= {f"{m.signals[0]} {KINDS[k]}" for j, m in enumerate(messages) for k in range(len(KINDS))
                         if flags & flag_bit(j, k)}
            else:
                entry["false_alarm_samples"] += 1
        entry["runs"] += 1
        for name in seen:
            entry["signature"][name] = entry["signature"].get(name, 0) + 1
    for entry in out.values():
        entry["signature"] = dict(sorted(entry["signature"].items()))
    return out


def row_timing(row: dict, signatures: dict) -> str:
    """A table row's timing column: what its scenarios' runs raised, with the runs showing it."""
    parts = []
    for name in row["runs"]:
        s = signatures.get(name)
        if s and s["signature"]:
            parts.append(f"{name}: " + ", ".join(f"{k} {v}/{s['runs']}" for k, v in s["signature"].items()))
    return "; ".join(parts) or "-"
