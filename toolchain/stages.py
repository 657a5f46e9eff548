"""The pipeline's stages as library calls: each reads its inputs, writes its artifacts
atomically and returns the text it reports. The `idtool` subcommands are these with their
arguments parsed; `idtool pipeline` runs them in order (toolchain.pipeline)."""

from __future__ import annotations

import json
import time
from collections import Counter
from pathlib import Path

from .artifacts import AtomicOutputs, artifact_bytes, holds_output_folder
from .assess import ATTACKS_FOLDER, assess, attack_files, bound_lines, deviation_text, margin_text
from .calibrate.search import CalibrateOptions, calibrate
from .codegen import build_config, render
from .errors import InputError
from .ident.identify import IdentifyOptions, identify
from .ident.report import text_report, write_plots
from .localize import LocalizeOptions, localize, to_csv, to_json_bytes, to_markdown
from .progress import Progress
from .report import build
from .sim.reference import compare_with_simulator
from .system import SystemDescription

__all__ = ["identify_stage", "calibrate_stage", "localize_stage", "codegen_stage", "report_stage", "assess_stage"]


def _json_output(path: str | Path, what: str) -> Path:
    if Path(path).suffix.lower() != ".json":
        raise InputError(path, f"the {what} artifact must be a .json file")
    return Path(path)


@holds_output_folder("output")
def identify_stage(system: SystemDescription, logs: list, output: str | Path, options: IdentifyOptions = IdentifyOptions(),
                   plot: str | Path | None = None, as_json: bool = False) -> str:
    """Identify every loop from `logs` by `options` and write model.json (and the fit plots to `plot`).

    Returns
    -------
    str
        The validation report (text, or JSON with `as_json`) and the files written.
    """
    output = _json_output(output, "model")
    result = identify(system, logs, options, progress=Progress("identify: logs and loops"))
    compare_with_simulator(result)
    plots = []
    with AtomicOutputs() as out:
        out.write_bytes(output, result.to_json_bytes())
        if plot:
            series = {name: res.series for name, res in result.loops.items() if res.series is not None}
            plots = write_plots(result, Path(plot), series, out)
    lines = ([json.dumps(json.loads(result.to_json_bytes()), indent=1)] if as_json
             else [text_report(result), f"\nwrote {output}"])
    return "\n".join(lines + [f"wrote {path}" for path in plots])


@holds_output_folder("output")
def calibrate_stage(system: SystemDescription, model: str | Path, nominal: list, load: list, output: str | Path,
                    options: CalibrateOptions) -> str:
    """Calibrate one detector per loop to the false-alarm target `options.pfa` and write
    calibration.json.

    Returns
    -------
    str
        Per loop: the noise, the filter, the threshold, its false alarms, the consistency check
        and why the option was chosen.

    Raises
    ------
    NumericalError
        With `require_consistent`, when a loop's tuning is not accepted (nothing is written).
    """
    output = _json_output(output, "calibration")
    result = calibrate(system, model, nominal, load, options, progress=Progress("calibrate: attack checks and loops"))
    with AtomicOutputs() as out:
        out.write_bytes(output, result.to_json_bytes())
    lines = []
    for name, det in result.detectors.items():
        rep = result.reports[name]
        thr, noise = rep["threshold"], rep["noise"]
        g = det.threshold
        kind = f"g = {g.g:.4g}" if g.kind == "fixed" else f"g = {g.a:.4g} * c + {g.g:.4g}"
        if det.window_weights:
            kind += f" on a matched window of {det.window} (weights {', '.join(f'{w:.3f}' for w in det.window_weights)})"
        elif det.window > 1:
            kind += f" on the sum of {det.window} powers"
        if det.replica is not None and det.replica.rounding_deadband:
            kind += f" on the residual beyond the command's rounding ({det.replica.rounding_deadband:g})"
        consistency = rep["consistency"]
        unit = system.signals[system.roles.plant_outputs[0]].unit
        option_lines = [f"  option {o['estimation']}/{o['threshold']}: {o.get('false_alarms_under_load', '-')} false alarms "
                        f"under load, S2 delay {o.get('S2_delay_samples')}, stealthy bound "
                        f"{deviation_text(o['stealthy_bound']['bound'], unit)}" for o in rep["options"] if "stealthy_bound" in o]
        lines += [f"{name}: Q = {noise['Q'].tolist()}, R = {noise['R'].tolist()} (ML: R = {noise['mle']['R'].tolist()}); "
                  f"paper hand-set {noise['paper_hand_set']}",
                  f"  K = {det.filt.K.ravel().round(6).tolist()}, Sigma = {det.filt.Sigma.ravel().round(6).tolist()}, "
                  f"{det.estimation} estimation, {det.threshold.kind} threshold {kind} ({thr['basis']})",
                  f"  false alarms: {thr['alarms_on_calibration_data']} in {thr['samples_used']} nominal samples, rate "
                  f"<= {thr['pfa_upper_95']:.2g} at 95 %; {thr.get('claim', '')}",
                  f"  consistency: mean NIS {consistency['mean_nis']:.3f} in "
                  f"{[round(v, 3) for v in consistency['nis_interval_99']]}, Ljung-Box p = {consistency['ljung_box_p']:.2g}",
                  f"  chosen: {rep['chosen']['why']}", *option_lines]
        if rep.get("regime", {}).get("adopted"):
            lines += [f"  regime: {rep['regime']['rule']}", f"    {rep['regime']['why']}"]
        if not consistency["accepted"]:
            lines.append(f"  warning: tuning not accepted ({noise.get('used', 'als')} kept, the closest): "
                         f"{consistency['verdict']}")
    if result.impact is not None:
        lines += impact_lines(system, result.impact)
    lines += (result.timing.lines() if result.timing is not None
              else ["timing residuals: none (no frames in the logs, and no testbed to simulate them on)"]
              if system.dbc_path is not None else [])
    return "\n".join(lines + [f"wrote {output}"])


def impact_lines(system: SystemDescription, impact: dict) -> list[str]:
    """calibration.json's comparison of detectors as idtool prints it: each set's stealthy bound."""
    unit = system.signals[impact["output"]].unit
    lines = [f"stealthy bound on {impact['output']} over {impact['horizon_s']:g} s at the same P, noise-free "
             "(worst attack point):"]
    for row in impact["rows"]:
        lines.append(f"  {deviation_text(row['bound'], unit):>12s} ({deviation_text(row['with_cusum'], unit)} with CUSUM), "
                     f"{row['point'] or '-'} {row['signal'] or ''}: {row['detectors']}")
    return lines


@holds_output_folder("output")
def localize_stage(system: SystemDescription, system_arg: str, calibration: str | Path, model: str | Path,
                   output: str | Path, options: LocalizeOptions) -> str:
    """Derive the localization table from Monte Carlo runs and write it as .json, .md and .csv.

    `system_arg` is the description as the user named it (a built-in name or a path): the
    worker processes load it again from that.

    Returns
    -------
    str
        The table in Markdown, the runs' throughput and the files written.
    """
    out_path = _json_output(output, "localization")
    if options.jobs < 1:
        raise InputError("--jobs", f"must be at least 1, got {options.jobs}")
    started, how = time.perf_counter(), Counter()
    result = localize(system, system_arg, str(calibration), str(model), options,
                      progress=Progress("localize: Monte Carlo runs"), how=how)
    if options.sensitivity_runs is not None and options.sensitivity_runs < 0:
        raise InputError("--sensitivity-runs", f"must be 0 or more, got {options.sensitivity_runs}")
    wall = time.perf_counter() - started
    markdown = to_markdown(result)
    with AtomicOutputs() as out:
        out.write_bytes(out_path, to_json_bytes(result))
        out.write_bytes(out_path.with_suffix(".md"), markdown.encode())
        out.write_bytes(out_path.with_suffix(".csv"), to_csv(result).encode())
    total = sum(how.values())
    ways = "; ".join(way if n == total else f"{n} {way}" for way, n in sorted(how.items()))
    return "\n".join([markdown,
                      f"{total} runs in {wall:.1f} s ({total / wall:.1f} runs/s on {options.jobs} "
                      f"process{'es' if options.jobs > 1 else ''}, {ways})",
                      f"wrote {out_path}, {out_path.with_suffix('.md')}, {out_path.with_suffix('.csv')}"])


@holds_output_folder("out_dir", folder=True)
def codegen_stage(system: SystemDescription, calibration: str | Path, model: str | Path,
                  localization: Path | None, target: str, numeric: str, out_dir: str | Path) -> str:
    """Render the IDS ECU's C (ids_config.h, ids.h, ids.c) into `out_dir`.

    Returns
    -------
    str
        The loops, the localization rows (or "detection only"), the decision latency and the
        files written.
    """
    try:
        cfg = build_config(system, calibration, model, localization)
        files = render(cfg, target, numeric)
    except ValueError as exc:
        raise InputError(calibration, str(exc)) from None
    out_dir = Path(out_dir)
    with AtomicOutputs() as out:
        for name, content in files.items():
            out.write_bytes(out_dir / name, content)
    return "\n".join([f"{len(cfg.loops)} loops ({', '.join(f'{lp.name}: {lp.kind}' for lp in cfg.loops)}), "
                      + (f"{len(cfg.patterns)} localization rows" if cfg.localized else "no localization (detection only)")
                      + f", decision latency {cfg.lead} samples",
                      f"wrote {', '.join(str(out_dir / n) for n in files)}"])


@holds_output_folder("out_dir", folder=True)
def report_stage(system: SystemDescription, calibration: str | Path, model: str | Path, localization: Path | None,
                 code: list[Path], out_dir: str | Path, assessment: Path | None = None) -> str:
    """Write the self-contained HTML report and its PNGs into `out_dir`.

    Returns
    -------
    str
        What was written.
    """
    try:
        page, pngs = build(system, calibration, model, localization, code, assessment)
    except ValueError as exc:
        raise InputError(calibration, str(exc)) from None
    out_dir = Path(out_dir)
    with AtomicOutputs() as out:
        out.write_bytes(out_dir / "report.html", page.encode())
        for name, png in pngs.items():
            out.write_bytes(out_dir / name, png)
    return f"wrote {out_dir / 'report.html'} and {len(pngs)} figures"


@holds_output_folder("output")
def assess_stage(system: SystemDescription, calibration: str | Path, model: str | Path, output: str | Path,
                 horizon_s: float = 60.0, points: tuple[str, ...] | None = None, margin: float | str = 0.0,
                 context: str = "worst") -> str:
    """Bound what a stealthy attacker reaches at each attack point and write assessment.json.

    Returns
    -------
    str
        One line per attack point, signal and plant output: the bound at the horizon.
    """
    out_path = _json_output(output, "assessment")
    started = time.perf_counter()
    result = assess(system, calibration, model, horizon_s, **({"points": points} if points else {}), margin=margin,
                    context=context)
    wall = time.perf_counter() - started
    attacks = attack_files(result, out_path.parent)
    with AtomicOutputs() as out:
        out.write_bytes(out_path, artifact_bytes(result))
        for path, text in attacks.items():
            out.write_bytes(path, text.encode())
    lines = [f"largest deviation a stealthy attacker reaches in {horizon_s:g} s (noise margin {margin_text(margin)}), "
             "every residual below its threshold:", *bound_lines(system, result)]
    lines.append(f"{len(result['entries'])} bounds in {wall:.1f} s; wrote {out_path} and {len(attacks)} worst attacks "
                 f"in {out_path.parent / ATTACKS_FOLDER} (for simulate --attack-file)")
    return "\n".join(lines)
