"""`idtool check`: a system description validated against its DBC and logs, and what each
stage will be able to do with them, before any stage runs."""

from __future__ import annotations

from pathlib import Path

from .detectors.artifact import read_artifact
from .detectors.kalman import MAX_BOOT
from .ident.mode import loop_mode
from .logs import read_log
from .schema import Fields
from .sim.scenarios import SCENARIO_NAMES, scenarios_ruled_out
from .system import SystemDescription
from .timing import TimingCalibration

__all__ = ["check_system", "timing_lines", "warmup_lines"]


def check_system(system: SystemDescription, logs: list[str | Path], channel: str | None = None) -> list[str]:
    """Read the logs as the stages will, and say what each stage can do with them.

    The description itself is validated when it is loaded (load_system: every key, the DBC's
    messages and signals); a log the stages would refuse raises InputError here the same way.

    Returns
    -------
    list of str
        The report's lines: the description, each log (its samples, its signals, its loop mode),
        then per stage what it will run and what it cannot, and why.
    """
    read = [read_log(p, system, require=[], channel=channel) for p in logs]
    roles = system.roles
    dbc = f"DBC {system.dbc_path.name}" if system.dbc_path is not None else "no DBC (CSV logs)"
    lines = [f"system {system.name}: {len(system.signals)} signals, sample time {system.sample_time:g} s, {dbc}; "
             f"loops: " + ", ".join(f"{name} ({loop.kind}: {', '.join(loop.inputs)} -> {', '.join(loop.outputs)})"
                                    for name, loop in system.loops.items())]
    lines.append("logs:" if read else "logs: none given (the stages would read the description's [datasets])")
    for log in read:
        present = [s for s in system.signals if s in log.samples.columns]
        absent = [s for s in system.signals if s not in log.samples.columns]
        mode = loop_mode(system, log)
        lines.append(f"  {log.source}: {len(log.samples)} samples; signals {', '.join(present) or 'none'}"
                     + (f"; absent {', '.join(absent)}" if absent else "")
                     + f"; {'closed' if mode.closed else 'open'} loop ({mode.why})")
    lines.append("stages:")
    for name, loop in system.loops.items():
        needs = set(loop.inputs) | set(loop.outputs)
        having = [str(log.source) for log in read if needs <= set(log.samples.columns)]
        if read and not having:
            lines.append(f"  identify {name}: cannot: no log has all of {', '.join(sorted(needs))}")
        else:
            lines.append(f"  identify {name}: from " + (", ".join(having) if having else "the [datasets] identify logs"))
    if roles.context:
        lines.append(f"  calibrate: context-aware detectors on {roles.context[0]} (give load logs with --load to "
                     "score them under load)")
    else:
        lines.append("  calibrate: fixed thresholds only (no context signal: no load awareness)")
    lines.append("  localize: " + (f"the physics testbed ({system.testbed})" if system.testbed is not None
                                   else "the model-based testbed (no physics testbed simulates this system)"))
    # loads need a context signal and load logs, which calibrate is given later: said, not judged, here
    no_context = "no context signal: the model-based testbed replays a load from load logs through one"
    attacks = [name for name in SCENARIO_NAMES if name not in ("nominal", "openloop")]
    ruled_out = scenarios_ruled_out(system, attacks, no_context if not roles.context and system.testbed is None else None)
    for scen, why in ruled_out.items():
        lines.append(f"    {scen} not run: {why}")
    if system.dbc_path is not None:
        lines.append("  codegen: the IDS in C, fed samples (ids_step) or raw frames (ids_on_frame); detect and "
                     "monitor read CAN logs and buses")
    else:
        lines.append("  codegen: the IDS in C, fed samples (ids_step; no DBC, no frames); detect reads CSV logs")
    return lines


def timing_lines(calibration: str | Path, data: dict) -> list[str]:
    """What a calibration's frame timing residuals catch, per monitored message, in numbers, and
    where each is weak (calibrate.timing's lines, from calibration.json)."""
    if not isinstance(data.get("timing"), dict):
        return [f"frame timing ({calibration}): not judged (calibrated without frames: no CAN logs, no testbed)"]
    return TimingCalibration.from_json(data["timing"], float(data.get("pfa", 0.0))).lines()


def warmup_lines(system: SystemDescription, calibration: str | Path) -> list[str]:
    """How a calibration's detectors start (kalman.time_varying_start): each one's warm-up, the
    samples its filter runs time-varying from an unknown state, in samples and seconds. No
    detector is muted meanwhile: its residuals are on the chi-square scale from the first sample."""
    data = read_artifact(calibration, system, "calibration", "run `idtool calibrate --pfa P` first")
    lines = [f"start ({calibration}): no blind window; each filter starts from an unknown state and is judged "
             "from the first sample"]
    detectors = data.get("detectors")
    for name in system.loops:
        if not isinstance(detectors, dict) or not isinstance(detectors.get(name), dict):
            raise Fields(calibration, data).fail("detectors", f"no detector for loop {name!r}: calibrate again")
        n = Fields(calibration, detectors[name], f"detectors.{name}").integer("warmup_samples", 0, MAX_BOOT)
        lines.append(f"  {name}: warm-up {n} samples ({n * system.sample_time:.2f} s) of time-varying filter, "
                     "then the steady one")
    return lines
