"""Files of a simulation run: the sampled CSV and the raw CAN log (with its DBC beside it)."""

from __future__ import annotations

from pathlib import Path

from ..artifacts import AtomicOutputs
from ..canlog import WRITE_SUFFIXES, write_frames
from ..errors import InputError
from ..logs import samples_to_csv
from .testbed import SimulationResult, sampled

__all__ = ["OUTPUT_SUFFIXES", "check_output_paths", "write_outputs"]

OUTPUT_SUFFIXES = (".csv",) + WRITE_SUFFIXES


def check_output_paths(paths: list[str | Path]) -> list[Path]:
    """Refuse an unknown suffix before any work is done."""
    out = [Path(p) for p in paths]
    for p in out:
        if p.suffix.lower() not in OUTPUT_SUFFIXES:
            raise InputError(p, f"unknown output format {p.suffix or '(no suffix)'!r} "
                                f"(the suffix chooses: {', '.join(OUTPUT_SUFFIXES)})")
    return out


def write_outputs(result: SimulationResult, paths: list[str | Path]) -> list[Path]:
    """Write every requested file atomically: all of them appear, or none does."""
    targets = check_output_paths(paths)
    written: list[Path] = []
    with AtomicOutputs() as out:
        csv_bytes = None
        for target in targets:
            if target.suffix.lower() == ".csv":
                if csv_bytes is None:
                    csv_bytes = samples_to_csv(sampled(result), result.system)
                out.write_bytes(target, csv_bytes)
            else:
                frames = [(f.t_us, f.can_id, f.data) for f in result.frames]
                out.write_with(target, lambda tmp, s=target.suffix: write_frames(frames, tmp, s))
                dbc_target = target.parent / result.system.dbc_path.name
                dbc_bytes = result.system.dbc_path.read_bytes()
                if dbc_target not in written and not (dbc_target.is_file() and dbc_target.read_bytes() == dbc_bytes):
                    out.write_bytes(dbc_target, dbc_bytes)
                    written.append(dbc_target)
            written.append(target)
    return written
