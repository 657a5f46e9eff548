"""`idtool replay LOG`: play a CAN log onto a bus, in real time or faster."""

from __future__ import annotations

import argparse

from ..canlog import read_frames
from ..errors import InputError
from ..live import open_bus, replay
from . import real
from .monitor import add_bus_arguments

__all__ = ["add_parser", "run"]


def add_parser(sub: argparse._SubParsersAction, summary: str) -> None:
    p = sub.add_parser("replay", help=summary,
                       description="Send a log's frames with their recorded timing (scaled by --speed; 0 sends "
                                   "them back to back). Each frame carries its log time as timestamp, which a "
                                   "virtual bus preserves.")
    p.add_argument("log", help="CAN log (.log .asc .blf .trc .mf4, each optionally .gz .bz2 .xz)")
    p.add_argument("--log-channel", help="the channel to play from a log of several (as the log names it)")
    add_bus_arguments(p)
    p.add_argument("--speed", type=real(0), default=1.0, help="1 real time, 10 ten times faster, 0 as fast as possible")
    p.set_defaults(run=run)


def run(args: argparse.Namespace, stop=None) -> int:
    if args.speed < 0:
        raise InputError("--speed", f"must be 0 or positive, got {args.speed}")
    frames = read_frames(args.log, args.log_channel)
    options = {"preserve_timestamps": True} if args.interface == "virtual" else {}
    bus = open_bus(args.interface, args.channel, args.bitrate, **options)
    try:
        sent = replay(frames, bus, args.speed, stop)
    except KeyboardInterrupt:
        sent = None
    finally:
        bus.shutdown()
    print(f"sent {sent} frames of {args.log}" if sent is not None else "interrupted")
    return 0
