"""The attack characterization table (the paper's Table II), derived from Monte Carlo records,
and the quality of localizing with it on held-out runs.

A pattern is one bit per monitored residual (it exceeded its threshold within PATTERN_WINDOW
samples of the first alarm) plus one for the context (the context indicator above the band
nominal runs stay in: load present). Each observed pattern becomes a row naming the scenarios
that produced it and their (target, class) pairs; a row with more than one pair is an
ambiguity the IDS cannot resolve, stated as such. A pattern one bit from observed rows and seen
in no table-building run gets a fallback row, the union of its neighbours (nearest_rows).
"""

from __future__ import annotations

import math
from collections import Counter, defaultdict

import numpy as np

from ..paper import PAPER_TABLE_II
from ..system import SystemDescription, scenario_defaults

__all__ = ["MIN_PATTERN_RUNS", "MIN_PATTERN_SHARE", "PATTERN_WINDOW",
           "compare_with_paper", "context_band", "derive", "label", "lookup_pattern", "nearest_rows", "paper_claims",
           "pattern_of", "quality", "reported_attack", "signal_names"]

PATTERN_WINDOW = 10  # samples after the first alarm over which the pattern is collected


def signal_names(system: SystemDescription) -> list[str]:
    """The pattern's signals in table order: one residual per loop, then the context bit."""
    names = [f"r_{loop}" for loop in system.loops]
    if system.roles.context:
        names.append(f"{system.roles.context[0]}_context")
    return names


def context_band(records: list[dict]) -> float | None:
    """Upper edge of the context indicator in nominal runs: the largest 99.9 % quantile seen."""
    values = [r["context_q999"] for r in records if r["target"] is None and not r["load"] and "context_q999" in r]
    return max(values) if values else None


def pattern_of(record: dict, system: SystemDescription, band: float | None) -> tuple[int, ...] | None:
    """A run's alarm pattern as bits in table order (the context bit against `band`), or None
    without an alarm.
    """
    if record["pattern"] is None:
        return None
    bits = [int(record["pattern"][loop]) for loop in system.loops]
    if system.roles.context:
        c = record["context_in_window"]
        bits.append(int(c is not None and band is not None and c > band))
    return tuple(bits)


def label(pairs) -> str:
    """A row's attack label, e.g. 'sensor/external or sensor/internal' ('-' for none)."""
    return " or ".join(f"{t}/{k}" for t, k in sorted(pairs)) if pairs else "-"


MIN_PATTERN_RUNS = 1  # a scenario's pattern becomes (part of) a row only when it recurs ...
# ... in at least this share of the scenario's table-building runs: one outlier in 100 runs makes
# no row, but a pattern a scenario shows in 2 of 100 is part of what it does (at 5 %, S9's 2-3 %
# of S5's pattern were hidden, and 5 % of held-out S9 runs read "sensor/external")
MIN_PATTERN_SHARE = 0.02


def derive(records: list[dict], system: SystemDescription) -> dict:
    """Rows from the table-building runs, plus per-scenario detection on those runs. A pattern a
    scenario shows in fewer than max(MIN_PATTERN_RUNS, MIN_PATTERN_SHARE x runs) runs is not
    put in the table (it would make its row ambiguous on one outlier); it is reported instead,
    and the IDS reports it as a pattern not in the table."""
    building = [r for r in records if not r["spec"]["held_out"]]
    band = context_band(building)
    groups: dict[tuple, dict] = defaultdict(lambda: {"scenarios": Counter(), "pairs": set(), "load": set()})
    runs_per_scenario = Counter(r["spec"]["scenario"] for r in building)
    detected = Counter()
    seen = Counter((r["spec"]["scenario"], pattern_of(r, system, band)) for r in building
                   if r["target"] is not None and r["pattern"] is not None)
    rare = {}
    for (scen, p), count in seen.items():
        needed = max(MIN_PATTERN_RUNS, math.ceil(MIN_PATTERN_SHARE * runs_per_scenario[scen]))
        if count < needed:
            rare[(scen, p)] = (count, needed)
    for r in building:
        if r["target"] is None:
            continue
        p = pattern_of(r, system, band)
        if p is None:
            continue
        detected[r["spec"]["scenario"]] += 1
        if (r["spec"]["scenario"], p) in rare:
            continue
        g = groups[p]
        g["scenarios"][r["spec"]["scenario"]] += 1
        g["pairs"].add((r["target"], r["class"]))
        g["load"].add(r["load"])
    rows = []
    for p, g in groups.items():
        rows.append({"pattern": list(p), "scenarios": sorted(g["scenarios"], key=_scenario_key),
                     "runs": {s: g["scenarios"][s] for s in sorted(g["scenarios"], key=_scenario_key)},
                     "target": sorted({t for t, _ in g["pairs"]}), "class": sorted({k for _, k in g["pairs"]}),
                     "pairs": [list(x) for x in sorted(g["pairs"])], "load": sorted(g["load"]),
                     "ambiguous": len(g["pairs"]) > 1, "attack": label(g["pairs"])})
    rows.sort(key=lambda row: (min(_scenario_key(s) for s in row["scenarios"]), row["pattern"]))
    detection = {s: {"runs": runs_per_scenario[s], "detected": detected[s],
                     "rate": detected[s] / runs_per_scenario[s] if runs_per_scenario[s] else None}
                 for s in sorted(runs_per_scenario, key=_scenario_key) if s not in ("nominal", "S1")}
    rare_notes = [f"{scen} showed pattern {list(p)} in {count} of {runs_per_scenario[scen]} table-building runs: "
                  f"too rare for a row (at least {needed})" for (scen, p), (count, needed) in
                  sorted(rare.items(), key=lambda kv: (_scenario_key(kv[0][0]), kv[0][1]))]
    fallback = nearest_rows(rows, len(signal_names(system)), len(system.loops))
    return {"signals": signal_names(system), "context_band": band, "rows": rows, "fallback_rows": fallback,
            "detection": detection, "notes": _notes(rows, detection) + rare_notes}


def nearest_rows(rows: list[dict], bits: int, alarm_bits: int) -> list[dict]:
    """What the IDS reports for a pattern no run built a row for but one bit away from rows that
    were: the union of their attacks (a residual that stays just under its threshold, or one
    more that just crosses it, must not leave an attack unlocalized). Patterns without any
    residual bit, or two or more bits from every row, stay unknown."""
    observed = {tuple(r["pattern"]) for r in rows}
    out = []
    for code in range(2 ** bits):
        pattern = tuple((code >> (bits - 1 - i)) & 1 for i in range(bits))
        if pattern in observed or not any(pattern[:alarm_bits]):
            continue
        near = [r for r in rows if sum(a != b for a, b in zip(r["pattern"], pattern)) == 1]
        if not near:
            continue
        pairs = sorted({tuple(p) for r in near for p in r["pairs"]})
        out.append({"pattern": list(pattern), "nearest": [r["pattern"] for r in near],
                    "scenarios": sorted({s for r in near for s in r["scenarios"]}, key=_scenario_key),
                    "target": sorted({t for t, _ in pairs}), "class": sorted({k for _, k in pairs}),
                    "pairs": [list(x) for x in pairs], "load": sorted({v for r in near for v in r["load"]}),
                    "ambiguous": len(pairs) > 1, "attack": label(pairs)})
    return out


def _scenario_key(name: str) -> int:
    return int(name[1:]) if name[1:].isdigit() else -1


def _notes(rows: list[dict], detection: dict) -> list[str]:
    notes = []
    for row in rows:
        if row["ambiguous"]:
            notes.append(f"pattern {row['pattern']} is produced by {label([tuple(p) for p in row['pairs']])} "
                         f"({', '.join(row['scenarios'])}): the IDS cannot tell these apart")
    scen_rows = Counter(s for row in rows for s in row["scenarios"])
    for s, n in scen_rows.items():
        if n > 1:
            notes.append(f"{s} produces {n} different patterns across runs: localization of it is not stable")
    for s, d in detection.items():
        if d["rate"] is not None and d["rate"] < 1.0:
            notes.append(f"{s} detected in {d['detected']} of {d['runs']} runs ({100 * d['rate']:.0f} %)")
    return notes


def reported_attack(row: dict) -> str:
    """What the IDS says for a row: its attack, marked where it is a fallback row (nearest_rows)."""
    return row["attack"] + (" (nearest rows)" if "nearest" in row else "")


def lookup_pattern(pattern: tuple[int, ...] | None, rows: list[dict]) -> tuple[str, set]:
    """What the IDS reports for an observed pattern: the row's attack, or why not."""
    if pattern is None:
        return "not detected", set()
    for row in rows:
        if tuple(row["pattern"]) == pattern:
            return reported_attack(row), {tuple(p) for p in row["pairs"]}
    return "unknown pattern", set()


def quality(records: list[dict], table: dict, system: SystemDescription) -> dict:
    """Detection, false alarms, delay and localization on the held-out runs."""
    held = [r for r in records if r["spec"]["held_out"]]
    band, rows = table["context_band"], table["rows"] + table["fallback_rows"]
    ts = system.sample_time
    per: dict[str, dict] = {}
    confusion: dict[str, Counter] = defaultdict(Counter)
    for name in sorted({r["spec"]["scenario"] for r in held}, key=_scenario_key):
        runs = [r for r in held if r["spec"]["scenario"] == name]
        hours = sum(r["monitored_samples"] for r in runs) * ts / 3600.0
        entry = {"runs": len(runs), "false_alarms_per_hour": sum(r["false_alarm_events"] for r in runs) / hours,
                 "false_alarm_events": sum(r["false_alarm_events"] for r in runs), "hours": hours,
                 "baseline_false_alarms_per_hour": sum(r["baseline"]["false_alarm_events"] for r in runs)
                 / (sum(r["baseline"]["monitored_samples"] for r in runs) * ts / 3600.0)}
        if runs[0]["target"] is not None:
            delays = [r["delay"] for r in runs if r["delay"] is not None]
            correct = 0
            for r in runs:
                reported, pairs = lookup_pattern(pattern_of(r, system, band), rows)
                confusion[label([(r["target"], r["class"])])][reported] += 1
                correct += (r["target"], r["class"]) in pairs
            base = [r["baseline"]["delay"] for r in runs if r["baseline"]["delay"] is not None]
            entry.update({
                "detection_rate": len(delays) / len(runs),
                "delay_median": float(np.median(delays)) if delays else None,
                "delay_p95": float(np.percentile(delays, 95)) if delays else None,
                "localization_accuracy": correct / len(runs),
                "baseline_detection_rate": len(base) / len(runs),
                "baseline_delay_median": float(np.median(base)) if base else None})
        per[name] = entry
    attacks = [e for e in per.values() if "detection_rate" in e]
    summary = {
        "min_detection_rate": min(e["detection_rate"] for e in attacks) if attacks else None,
        "min_localization_accuracy": min(e["localization_accuracy"] for e in attacks) if attacks else None,
        "false_alarms_nominal_and_S1": sum(per[s]["false_alarm_events"] for s in ("nominal", "S1") if s in per),
        "baseline_missed": sorted((s for s, e in per.items() if e.get("baseline_detection_rate", 1.0) < 0.5),
                                  key=_scenario_key)}
    return {"held_out_runs": len(held), "scenarios": per, "summary": summary,
            "confusion": {t: dict(sorted(c.items())) for t, c in sorted(confusion.items())}}


def paper_claims(records: list[dict], system: SystemDescription) -> list[dict]:
    """The paper's two observations (Figs. 6 and 7, made on lane keeping; they hold for any
    loop by Section IV's reasoning), checked on every run of the scenario: an internal sensor
    attack (S2) is flagged by the plant residual; an external controller attack (S8) leaves the
    plant residual quiet -- the plant obeys its physics, fed the attacker's commands -- and is
    flagged by the controller residual, while (where the system names a safe band) it drives
    the plant output out of it."""
    kinds = system.loops_by_kind()
    plant, controller = kinds.get("plant"), kinds.get("controller")
    band = scenario_defaults(system).safe_band
    out = []

    def runs_of(name):
        return [r for r in records if r["spec"]["scenario"] == name]

    s2 = runs_of("S2")
    if s2 and plant:
        held = [r for r in s2 if r["pattern"] is not None and r["pattern"][plant]]
        out.append({"figure": "Fig. 6", "claim": "an internal sensor attack (S2) is flagged by the plant residual",
                    "runs": len(s2), "holds": len(held), "share": len(held) / len(s2)})
    s8 = runs_of("S8")
    if s8 and plant and controller:
        held = [r for r in s8 if r["pattern"] is not None and not r["pattern"][plant] and r["pattern"][controller]]
        out.append({"figure": "Fig. 7", "claim": "an external controller attack (S8) leaves the plant residual quiet "
                                                 "and is flagged by the controller residual",
                    "runs": len(s8), "holds": len(held), "share": len(held) / len(s8)})
        if band is not None and all("excursion" in r for r in s8):
            left = [r for r in s8 if r["excursion"] > band]
            out.append({"figure": "Fig. 7", "claim": f"... and drives {system.roles.plant_outputs[0]} beyond its safe "
                                                     f"band of {band:g} (out of the lane)",
                        "runs": len(s8), "holds": len(left), "share": len(left) / len(s8),
                        "median_excursion": float(np.median([r["excursion"] for r in s8]))})
    return out


def compare_with_paper(table: dict, system: SystemDescription) -> list[dict]:
    """Each row of the paper's Table II beside the pattern(s) we observe for the same attack
    target/class and load. The column order is mapped by loop kind: plant (the loop of the
    plant's outputs: the paper's r_speed, not the armature loop, which it does not have),
    controller, context signal, context loop."""
    kinds = {kind: f"r_{name}" for kind, name in system.loops_by_kind().items()}
    if "plant" not in kinds or "controller" not in kinds:
        return []  # the paper's table is of a plant and its controller: nothing to set beside it
    sig = table["signals"]
    index = [sig.index(kinds["plant"]), sig.index(kinds["controller"]),
             len(sig) - 1 if system.roles.context else None, sig.index(kinds["context"]) if "context" in kinds else None]
    out = []
    for pattern, pairs, load in PAPER_TABLE_II:
        ours = []
        for row in table["rows"]:
            if load in row["load"] and {tuple(p) for p in row["pairs"]} & set(pairs):
                ours.append({"pattern": [None if i is None else row["pattern"][i] for i in index],
                             "scenarios": row["scenarios"], "attack": row["attack"]})
        same = [o for o in ours if o["pattern"] == list(pattern)]
        out.append({"paper_pattern": list(pattern), "attack": label(pairs), "load": load, "ours": ours,
                    "agrees": bool(same) and len(same) == len(ours)})
    return out
