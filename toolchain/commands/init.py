"""`idtool init --dbc FILE.dbc [LOG]`: draft a commented system TOML for a new system."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..artifacts import AtomicOutputs
from ..draft import draft
from ..errors import InputError

__all__ = ["add_parser", "run"]


def add_parser(sub: argparse._SubParsersAction, summary: str) -> None:
    p = sub.add_parser("init", help=summary,
                       description="Draft a commented system description: the DBC's signals, ids, units and "
                                   "ECUs; with a CAN log, which messages the bus carries, their periods, the "
                                   "sample time and the sample anchor. The roles and loops are left for you to "
                                   "fill in, with the choices explained.")
    p.add_argument("log", nargs="?", help="a CAN log of the bus (any format idtool reads)")
    p.add_argument("--dbc", required=True, metavar="FILE.dbc", help="the DBC of the monitored messages (or the whole bus)")
    p.add_argument("--name", help="the system's name (default: the DBC's file name)")
    p.add_argument("--channel", help="the system's bus in a CAN log of several channels")
    p.add_argument("-o", "--output", default="system.toml", metavar="FILE.toml",
                   help="where to write the draft (default system.toml; an existing file is not overwritten)")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    target = Path(args.output)
    if target.suffix.lower() != ".toml":
        raise InputError(target, "the system description must be a .toml file")
    if target.exists():
        raise InputError(target, "exists already: name another file with -o (a draft never overwrites a description)")
    text = draft(Path(args.dbc), Path(args.log) if args.log else None, args.name, target.parent, args.channel)
    with AtomicOutputs() as out:
        out.write_bytes(target, text.encode())
    sample = next(line for line in text.splitlines() if line.startswith("sample_time"))
    signals = sum(1 for line in text.splitlines() if line.startswith("[signals."))
    print(f"wrote {target}: {signals} signals, {sample.split('#')[0].strip()}")
    print("  next: fill in [roles] and [loops] (and each ECU's role), then check it with "
          f"`idtool check --system {target} LOG`")
    return 0
