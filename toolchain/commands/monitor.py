"""`idtool monitor`: the calibrated IDS on a live CAN bus, printing alarms as they happen."""

from __future__ import annotations

import argparse
import json
import sys

from ..live import monitor, open_bus
from ..runtime import event_json
from . import count, real
from .detect import add_ids_arguments, runtime_of

__all__ = ["add_bus_arguments", "add_parser", "run"]


def add_bus_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--interface", required=True, help="python-can interface: socketcan, virtual, pcan, vector, ...")
    p.add_argument("--channel", required=True, help="the interface's channel, e.g. can0")
    p.add_argument("--bitrate", type=count(1, 10_000_000), default=None)


def add_parser(sub: argparse._SubParsersAction, summary: str) -> None:
    p = sub.add_parser("monitor", help=summary,
                       description="Receive frames from a bus, sample them as the ECU does and print each alarm "
                                   "with the residuals that exceeded and the localized target and class. Stops on "
                                   "Ctrl-C, after --duration, or when no frame comes for --idle-timeout.")
    add_bus_arguments(p)
    add_ids_arguments(p)
    p.add_argument("--duration", type=real(0, above=True), default=None, metavar="S")
    p.add_argument("--idle-timeout", type=real(0, above=True), default=None, metavar="S")
    p.set_defaults(run=run)


def run(args: argparse.Namespace, stop=None) -> int:
    system, ids = runtime_of(args)
    bus = open_bus(args.interface, args.channel, args.bitrate)
    sampler = ids.sampler()
    error = None
    try:
        on_event = (lambda e: print(event_json(e), flush=True)) if args.json else (lambda e: print(e.line(), flush=True))
        frames, error = monitor(bus, ids, sampler, on_event, args.duration, args.idle_timeout, stop)
    except KeyboardInterrupt:
        frames = None
    finally:
        bus.shutdown()
    if error is not None:
        print(f"idtool: error: --interface {args.interface} channel {args.channel!r}: the bus failed: {error}",
              file=sys.stderr, flush=True)
    print(json.dumps(ids.summary(sampler)) if args.json else
          ids.summary_line(sampler) + (f" ({frames} frames)" if frames is not None else ""), flush=True)
    return 1 if error is not None else 0
