"""`idtool decode`: a CSV or CAN log -> the sampled-signal table every stage works on."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from ..artifacts import AtomicOutputs
from ..can_codec import key_text
from ..canlog import is_can_log
from ..errors import InputError
from ..logs import crowded_samples, read_log, samples_to_csv, stream_can_log
from ..system import load_system

__all__ = ["add_parser", "run"]


def add_parser(sub: argparse._SubParsersAction, summary: str) -> None:
    p = sub.add_parser("decode", help=summary,
                       description="Read a CSV or CAN log (.log, .asc, .blf, .trc, .mf4, candump text), "
                                   "decode it with the system's DBC, align it to the sample grid and write "
                                   "the sampled signals as CSV; optionally every frame too. A CAN log is "
                                   "read in memory bounded by a block of frames, whatever its length "
                                   "(with --frames: the frame table is held).")
    p.add_argument("log", help="the log file")
    p.add_argument("--system", default="dc_motor", help="built-in system name or path to a system TOML")
    p.add_argument("--require", nargs="+", metavar="SIGNAL",
                   help="signals that must be present (default: every signal of the system)")
    p.add_argument("--strict", action="store_true",
                   help="refuse a CAN log with frames whose id the DBC does not describe (default: skip and count them)")
    p.add_argument("--ignore-unknown-ids", action="store_true", help=argparse.SUPPRESS)  # the default now
    p.add_argument("--channel", help="the system's bus in a CAN log of several channels (as the log names it)")
    p.add_argument("-o", "--output", metavar="FILE.csv", help="sampled signals (default: print a summary only)")
    p.add_argument("--frames", metavar="FILE.csv", help="also write the frame table (CAN logs)")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    for target in (args.output, args.frames):
        if target and Path(target).suffix.lower() != ".csv":
            raise InputError(target, "output must be a .csv file")
    system = load_system(args.system)
    if is_can_log(args.log) and not args.frames:
        return _stream(args, system)
    log = read_log(args.log, system, require=args.require, strict=args.strict, channel=args.channel,
                   keep_frames=bool(args.frames))
    with AtomicOutputs() as out:
        if args.output:
            out.write_bytes(args.output, samples_to_csv(log, system))
        if args.frames:
            if log.frames is None:
                raise InputError(args.log, "a CSV log has no frames: --frames needs a CAN log")
            table = log.frames.drop(columns=["place"]).assign(data=log.frames["data"].map(bytes.hex))
            out.write_bytes(args.frames, table.to_csv(index=False, lineterminator="\n").encode())
    n = len(log.samples)
    histogram = {}
    if log.frame_counts is not None:
        counts = log.frames_per_sample()
        histogram = {name: np.bincount(counts[name].to_numpy()) for name in counts.columns}
    _summary(args, system, n, log.signals, log.described_frames, histogram, log.skipped, log.unknown_ids)
    return 0


def _stream(args: argparse.Namespace, system) -> int:
    """A CAN log's samples written as they are formed: bounded memory for a log of any length."""
    with AtomicOutputs() as out:
        fh = open(out.temp_path(args.output), "wb") if args.output else None
        try:
            def write(samples):
                if fh is not None:
                    fh.write(samples_to_csv(samples, system, header=fh.tell() == 0))

            got = stream_can_log(args.log, system, write, require=args.require, strict=args.strict,
                                 channel=args.channel)
        finally:
            if fh is not None:
                fh.close()
    _summary(args, system, got.samples, got.signals, got.frames, got.frames_per_sample, got.skipped, got.unknown_ids)
    return 0


def _summary(args, system, n: int, signals: list[str], frames: int | None, histogram: dict[str, np.ndarray],
             skipped: dict[str, int], unknown_ids: list[int]) -> None:
    print(f"{args.log}: {n} samples of {', '.join(signals)} at {system.sample_time:g} s"
          + (f", {frames} frames" if frames is not None else ""))
    if skipped:
        ids = ", ".join(key_text(k) for k in unknown_ids[:5]) + (", ..." if len(unknown_ids) > 5 else "")
        which = {reason: f": {len(unknown_ids)} ids, {ids}" if reason == "unknown id" else "" for reason in skipped}
        print("  skipped: " + "; ".join(f"{k} frames ({reason}{which[reason]})" for reason, k in skipped.items()))
    for name, (usual, extra) in crowded_samples(histogram).items():
        more = "more than one frame" if usual == 1 else f"more than its usual {usual} frames"
        print(f"  {name}: {more} in {extra} of {n} samples (duplicates, e.g. a masquerade)")
    for target in (args.output, args.frames):
        if target:
            print(f"  wrote {target}")
