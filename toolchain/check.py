"""`idtool check`: a system description validated against its DBC and logs, and what each
stage will be able to do with them, before any stage runs."""

from __future__ import annotations

from pathlib import Path

from .detectors.artifact import read_artifact
from .detectors.startup import Startup
from .ident.mode import loop_mode
from .logs import read_log
from .schema import Fields
from .sim.scenarios import SCENARIO_NAMES, scenarios_ruled_out
from .system import SystemDescription

__all__ = ["check_system", "startup_lines"]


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


def startup_lines(system: SystemDescription, calibration: str | Path) -> list[str]:
    """What a calibration's detectors do after the IDS starts (detectors.startup): each one's
    warm-up, in samples and seconds, and its allowance at the first sample over its threshold.
    No detector is muted: a residual beyond the allowance alarms from the first sample."""
    data = read_artifact(calibration, system, "calibration", "run `idtool calibrate --pfa P` first")
    lines = [f"start-up ({calibration}): no blind window; each threshold carries what the filter's initial "
             "error can add, halving to none at the warm-up's end"]
    detectors = data.get("detectors")
    for name in system.loops:
        if not isinstance(detectors, dict) or not isinstance(detectors.get(name), dict):
            raise Fields(calibration, data).fail("detectors", f"no detector for loop {name!r}: calibrate again")
        spec = Fields(calibration, detectors[name], f"detectors.{name}")
        su = Startup.from_fields(spec)
        g = spec.obj("threshold")
        base = g.number("g") if g.text("kind") == "fixed" else g.number("a") * max(g.number("c0"), 0.0) + g.number("b")
        how = (f"allowance {su.excess / base:.3g} x its threshold at the first sample, halved every {su.halve_every} "
               f"samples" if su.excess else "no allowance (starts as after a saturation: a time-varying filter "
                                           "from an unknown state, its residuals scaled to stay chi-square)")
        lines.append(f"  {name}: warm-up {su.samples} samples ({su.samples * system.sample_time:.2f} s); {how}")
    return lines
