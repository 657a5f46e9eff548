"""The localization campaign: the artifact (localization.json) assembled from the Monte Carlo
runs, and its Markdown and CSV."""

from __future__ import annotations

from dataclasses import asdict, replace

import numpy as np

from ..artifacts import artifact_bytes, display_path
from ..detectors.artifact import load_detectors, load_model, read_artifact
from ..errors import InputError
from ..paper import PAPER_COLUMNS
from ..schema import check_made_from, sha256_of
from ..sim.model_testbed import model_testbed, scenarios_not_run
from ..system import SystemDescription, with_platform
from ..timing import messages_of
from .montecarlo import AFTERMATH, RUN_DURATION, Campaign, LocalizeOptions, RunSpec, plan, run_all
from .sensitivity import sensitivity
from .sensitivity_report import sensitivity_lines
from .table import PATTERN_WINDOW, compare_with_paper, derive, paper_claims, quality
from .timing import TIMING_RUNS, row_timing, timing_signatures

__all__ = ["localize", "to_csv", "to_json_bytes", "to_markdown"]


def localize(system: SystemDescription, system_arg: str, calibration: str, model: str, options: LocalizeOptions,
             progress=None, how=None) -> dict:
    """The localization artifact from Monte Carlo runs, by `options`. `how` (a Counter), if given,
    counts how the runs were simulated (montecarlo.run_all). The scenarios a testbed cannot run
    on the system's topology are left out, and the result says why; the table is built at
    magnitudes the IDS detects, and a scenario it detects at none is left out, with why."""
    runs, seed, jobs, scenarios, duration = options.runs, options.seed, options.jobs, options.scenarios, options.duration
    platform, clocks, testbed, sensitivity_runs = options.platform, options.clocks, options.testbed, options.sensitivity_runs
    if runs < 2:
        raise InputError("--runs", f"need at least 2 runs per scenario (one builds the table, one is held out), got {runs}")
    load_detectors(calibration, system, load_model(model, system))  # bad input fails here, before any run
    check_made_from(calibration, read_artifact(calibration, system, "calibration", "run `idtool calibrate` first"),
                    "model_sha256", model, "model.json", "calibrate")
    testbed = testbed or ("physics" if system.testbed is not None else "model")
    if testbed == "physics" and system.testbed is None:
        raise InputError("--testbed", f"no physics testbed simulates {system.name!r}: use --testbed model")
    if testbed == "model" and clocks is not None:
        raise InputError("--clocks", "clock profiles are the physics testbed's; the model-based testbed has no bus timing")
    not_run = {}
    if testbed == "model":
        model_testbed(system, calibration, model)  # bad input fails here, not in a worker
        not_run = scenarios_not_run(system, calibration, scenarios)
    scenarios = tuple(s for s in scenarios if s not in not_run)
    duration = RUN_DURATION if duration is None else duration
    campaign = Campaign(system_arg, calibration, model, tuple(platform), clocks, testbed)
    sens_runs = runs if sensitivity_runs is None else sensitivity_runs
    found = {}
    if sens_runs:
        spreads = nominal_spreads(system, campaign, duration, seed)
        found = sensitivity(with_platform(system, list(platform)), campaign,
                            replace(options, scenarios=scenarios, duration=duration, sensitivity_runs=sens_runs), spreads)
    undetected = {n: e["why"] for n, e in found.items() if e["table_magnitude"] is None}
    scenarios = tuple(s for s in scenarios if s not in undetected)
    specs = plan(runs, seed, scenarios, duration, system,
                 {n: e["table_magnitude"] for n, e in found.items() if e["table_magnitude"] is not None})
    system = with_platform(system, list(platform))
    records = run_all(specs, campaign, jobs, progress, how)
    table = derive(records, system)
    messages = messages_of(read_artifact(calibration, system, "calibration", "run `idtool calibrate` first"))
    timing = None
    if testbed == "physics" and messages:  # the model-based testbed has no bus
        evaluator = campaign.evaluator()
        timing = {"runs_per_scenario": TIMING_RUNS, "form": "per scenario, the runs in which each '<signal> <kind>' "
                  "timing flag was raised during its attack (toolchain/localize/timing.py)",
                  "scenarios": timing_signatures(evaluator.system, messages, specs, evaluator.scenario_of, AFTERMATH)}
    return {"system": system.name, **table, "pattern_window_samples": PATTERN_WINDOW,
            "quality": quality(records, table, system), "paper_table_ii": compare_with_paper(table, system),
            "paper_claims": paper_claims(records, system),
            "testbed": testbed, "scenarios_run": list(scenarios), "scenarios_not_run": not_run,
            "sensitivity": found if sens_runs else None, "scenarios_undetected": undetected,
            "platform": asdict(system.platform), "platform_changes": list(platform),
            **({"clocks": clocks} if clocks is not None else {}),
            **({"timing": timing} if timing is not None else {}),
            "source": {"calibration": display_path(calibration),
                       "calibration_sha256": sha256_of(calibration),
                       "model_sha256": sha256_of(model),
                       "runs_per_scenario": runs, "seed": seed, "run_duration_s": specs[0].duration}}


def nominal_spreads(system: SystemDescription, campaign: Campaign, duration: float, seed: int) -> dict[str, float]:
    """Each signal's spread (max - min) in one nominal run of the testbed: the scale the
    sensitivity's "share of range" is measured on."""
    log = campaign.evaluator().simulated(
        RunSpec("nominal", seed, duration, 0.0, (0.0, 0.0), (0.0, 0.0, 0.0), True))
    return {n: float(np.nanmax(v) - np.nanmin(v)) for n in system.signals if n in log.samples
            for v in [log.values(n)]}


def to_json_bytes(result: dict) -> bytes:
    """localization.json's bytes (stable formatting: byte-identical for the same inputs)."""
    return artifact_bytes(result)


def _bits(pattern) -> str:
    return " | ".join("x" if b else ("?" if b is None else " ") for b in pattern)


def to_markdown(result: dict) -> str:
    """localization.md: the pattern table and the held-out figures, for people."""
    sig = result["signals"]
    timing = result.get("timing")
    lines = [f"# Attack characterization: {result['system']}", "",
             f"Derived from {result['source']['runs_per_scenario']} Monte Carlo runs per scenario (half build the "
             f"table, half are held out), seed {result['source']['seed']}; pattern over {result['pattern_window_samples']} "
             f"samples from the first alarm; context band (nominal runs' 99.9 % quantile) "
             f"{result['context_band']:.4g}." if result["context_band"] is not None else "", "",
             "| " + " | ".join(sig) + " | attack | load | scenarios (runs) |" + (" timing (runs) |" if timing else ""),
             "|" + "---|" * (len(sig) + 3 + bool(timing))]
    for row in result["rows"]:
        runs = ", ".join(f"{s} ({n})" for s, n in row["runs"].items())
        load = "/".join("with load" if x else "no load" for x in row["load"])
        lines.append(f"| {_bits(row['pattern'])} | {row['attack']}{' (ambiguous)' if row['ambiguous'] else ''} | "
                     f"{load} | {runs} |" + (f" {row_timing(row, timing['scenarios'])} |" if timing else ""))
    if timing:
        lines += ["", f"Timing: the frame-timing alarms (toolchain/timing.py) each row's scenarios raised during their "
                      f"attack, in {timing['runs_per_scenario']} event-testbed runs per scenario; false timing alarms "
                      "outside the attacks: " + (", ".join(f"{k} {v['false_alarm_samples']} of {v['samples']} samples"
                                                         for k, v in timing["scenarios"].items()
                                                         if v["false_alarm_samples"]) or "none") + "."]
    lines += ["", "## What the IDS detects", ""] + [f"    {line}" for line in sensitivity_lines(result.get("sensitivity"))]
    if result.get("scenarios_undetected"):
        lines += ["", "Not in the table (no magnitude the signal allows is detected): "
                  + "; ".join(f"{k}: {v}" for k, v in result["scenarios_undetected"].items())]
    lines += ["", "## Notes", ""] + [f"- {n}" for n in result["notes"] or ["none"]]
    if result.get("testbed"):
        lines += ["", f"Runs on the {result['testbed']} testbed."]
    if result.get("scenarios_not_run"):
        lines += ["", "## Scenarios not run", ""] + [f"- {k}: {v}" for k, v in result["scenarios_not_run"].items()]
    if result.get("fallback_rows"):
        lines += ["", "## Patterns no run showed, one bit from rows that runs did", "",
                  "The IDS reports the union of the neighbouring rows' attacks (a residual just under its threshold, "
                  "or one more just over it).", "",
                  "| " + " | ".join(sig) + " | reported | nearest rows |", "|" + "---|" * (len(sig) + 2)]
        for row in result["fallback_rows"]:
            near = "; ".join(f"[{_bits(p)}]" for p in row["nearest"])
            lines.append(f"| {_bits(row['pattern'])} | {row['attack']} | {near} |")
    lines += ["", "## Beside the paper's Table II", "",
              "| paper: " + " | ".join(PAPER_COLUMNS) + " | attack | load | ours | agrees |", "|" + "---|" * 8]
    for c in result["paper_table_ii"]:
        ours = "; ".join(f"[{_bits(o['pattern'])}] {', '.join(o['scenarios'])}" for o in c["ours"]) or "not observed"
        lines.append(f"| {_bits(c['paper_pattern'])} | {c['attack']} | {'yes' if c['load'] else 'no'} | {ours} | "
                     f"{'yes' if c['agrees'] else 'no'} |")
    lines += ["", "## The paper's claims (Figs. 6 and 7), on every run of the scenario", "",
              "| figure | claim | holds in |", "|---|---|---|"]
    for c in result.get("paper_claims", []):
        extra = f"; median excursion {c['median_excursion']:.3g}" if "median_excursion" in c else ""
        lines.append(f"| {c['figure']} | {c['claim']} | {c['holds']} of {c['runs']} runs ({c['share']:.0%}){extra} |")
    q = result["quality"]
    lines += ["", f"## Held-out runs ({q['held_out_runs']})", "",
              "| scenario | runs | detected | delay median | delay p95 | localized | false alarms/h | baseline detected "
              "| baseline FA/h |",
              "|" + "---|" * 9]
    for s, e in q["scenarios"].items():
        def f(key, fmt="{:.2f}"):
            return "-" if e.get(key) is None else fmt.format(e[key])
        lines.append(f"| {s} | {e['runs']} | {f('detection_rate', '{:.0%}')} | {f('delay_median', '{:.0f}')} | "
                     f"{f('delay_p95', '{:.1f}')} | {f('localization_accuracy', '{:.0%}')} | "
                     f"{e['false_alarms_per_hour']:.1f} | {f('baseline_detection_rate', '{:.0%}')} | "
                     f"{e['baseline_false_alarms_per_hour']:.1f} |")
    lines += ["", "Baseline: the plant residual alone, fixed B, fixed chi-square threshold, controller trusted.", "",
              "## Confusion (true -> reported)", ""]
    for t, c in q["confusion"].items():
        lines.append(f"- {t}: " + ", ".join(f"{k} {v}" for k, v in c.items()))
    return "\n".join(lines) + "\n"


def to_csv(result: dict) -> str:
    """localization.csv: one row per pattern, for spreadsheets."""
    head = ",".join(result["signals"] + ["attack", "ambiguous", "load", "scenarios"])
    rows = [",".join([str(b) for b in row["pattern"]] + [f"\"{row['attack']}\"", str(row["ambiguous"]).lower(),
                                                         "/".join(str(x).lower() for x in row["load"]),
                                                         " ".join(row["scenarios"])])
            for row in result["rows"]]
    return "\n".join([head] + rows) + "\n"
